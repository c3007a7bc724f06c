# A lab's CI gate, GitHub Actions (copy to .github/workflows/sitl.yml in your repository).
# On every push: build osprey once, fly the built-in suite × 100 seeds in 4 shards at once,
# merge them (the same suite.json an unsharded run writes), publish the JUnit file, and fly
# the paper's mission once in wire mode (the `osprey fly` code path) with its review report.
# Shards report and the merge judges: a shard whose checks fail (exit 1) still uploads, the
# merge exits 1 and fails the run; a crash or a usage error (exit 2) fails at once.
name: sitl
on: [push, pull_request]

jobs:
  build:
    runs-on: ubuntu-24.04
    steps:
      - uses: actions/checkout@v4
      - uses: actions/cache@v4
        with:
          path: |
            ~/.cargo/registry
            target
          key: osprey-${{ runner.os }}-${{ hashFiles('Cargo.lock') }}
      - run: cargo build --release --locked --bin osprey
      - uses: actions/upload-artifact@v4
        with:
          name: osprey
          path: target/release/osprey

  suite:
    needs: build
    runs-on: ubuntu-24.04
    strategy:
      fail-fast: false
      matrix:
        shard: [1, 2, 3, 4]
    steps:
      - uses: actions/checkout@v4
      - uses: actions/download-artifact@v4
        with:
          name: osprey
      - run: chmod +x osprey
      # The arm policy's ONNX Runtime (only needed when your config flies a policy).
      - run: ./osprey arm runtime
      - run: >
          ./osprey sitl --fast --suite sitl/suites/builtin.toml --seeds 1..100
          --shard ${{ matrix.shard }}/4 --log-dir out/shard-${{ matrix.shard }}
          || test $? -eq 1
      - uses: actions/upload-artifact@v4
        with:
          name: shard-${{ matrix.shard }}
          path: out/shard-${{ matrix.shard }}

  merge:
    needs: suite
    runs-on: ubuntu-24.04
    steps:
      - uses: actions/download-artifact@v4
        with:
          name: osprey
      - uses: actions/download-artifact@v4
        with:
          pattern: shard-*
          path: shards
      - run: chmod +x osprey
      - run: ./osprey sitl merge shards/shard-* --log-dir suite --junit suite/suite.xml
      - uses: actions/upload-artifact@v4
        if: ${{ !cancelled() }}
        with:
          name: suite
          path: suite
      # Any JUnit viewer works; this one puts the checks in the run's summary.
      - uses: mikepenz/action-junit-report@v5
        if: ${{ !cancelled() }}
        with:
          report_paths: suite/suite.xml

  wire:
    needs: build
    runs-on: ubuntu-24.04
    steps:
      - uses: actions/checkout@v4
      - uses: actions/download-artifact@v4
        with:
          name: osprey
      - run: chmod +x osprey
      - run: ./osprey sitl --scenario paper-lemniscate --log-dir flights --junit flights/wire.xml
      - run: for f in flights/*.mcap; do ./osprey review "$f" --out review; done
        if: ${{ !cancelled() }}
      - uses: actions/upload-artifact@v4
        if: ${{ !cancelled() }}
        with:
          name: wire-flight
          path: |
            flights
            review
