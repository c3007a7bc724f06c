#!/usr/bin/env bash
# Build the fuzz targets with libFuzzer on the machine's stable toolchain, write the seed
# corpora, and run each target for SECONDS (default 20). Any crash fails the script; the
# input is left in fuzz/artifacts/<target>/.
#
#   fuzz/run.sh [SECONDS] [TARGET...]     e.g. fuzz/run.sh 600 natnet mavlink
#   FUZZ_JOBS=2 fuzz/run.sh 15            two targets at a time (CI)
#
# The flags are cargo-fuzz's (`cargo fuzz build --sanitizer none`): SanitizerCoverage with
# inline 8-bit counters, PC table and comparison tracing, plus `--cfg fuzzing`. They are all
# stable rustc options, so neither nightly nor cargo-fuzz is needed (with both installed,
# `cargo +nightly fuzz run <target>` works on the same crate). No AddressSanitizer: that
# needs nightly, and the code under test is safe Rust — the findings are panics, overflow
# and debug-assertion failures, out-of-memory and timeouts.
set -euo pipefail
cd "$(dirname "$0")"

secs=${1:-20}
shift || true
all=(natnet mavlink dynamixel_status config_toml mcap_reader)
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=("${all[@]}")

export RUSTFLAGS="--cfg fuzzing -Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares"
# An explicit --target keeps RUSTFLAGS off build scripts and proc macros (they must not be
# instrumented: nothing links libFuzzer into them).
triple=$(rustc -vV | sed -n 's/^host: //p')
start=$(date +%s)
cargo build --release --locked --target "$triple" --bins
echo "fuzz: build $(( $(date +%s) - start )) s"
bin="${CARGO_TARGET_DIR:-target}/$triple/release"
OSPREY_FUZZ_ROOT=.. OSPREY_FUZZ_CORPUS=corpus "$bin/seeds" -runs=0 2>/dev/null | grep '^seeds:' 

# FUZZ_JOBS targets at once (default 1): each libFuzzer run is one process on one core.
jobs=${FUZZ_JOBS:-1}
run_one() {
  local t=$1 log result execs done_line cov
  mkdir -p "corpus/$t" "artifacts/$t"
  log="artifacts/$t/last-run.log"
  # FUZZ_SEED: a fixed libFuzzer seed (CI), so a short run explores the same inputs each time.
  if "$bin/$t" -max_total_time="$secs" -print_final_stats=1 -rss_limit_mb=2048 -timeout=10 \
      ${FUZZ_SEED:+-seed="$FUZZ_SEED"} \
      -artifact_prefix="artifacts/$t/" "corpus/$t" >"$log" 2>&1; then
    result=ok
  else
    result=FAILED
    tail -n 40 "$log"
  fi
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  done_line=$(grep -E '^#[0-9]+[[:space:]]+DONE' "$log" | tail -1 || true)
  cov=$(sed -n 's/.* cov: \([0-9]*\) ft: \([0-9]*\) .*/cov \1 ft \2/p' <<<"$done_line")
  echo "fuzz: $t: $result, ${secs} s, ${execs:-?} executions, ${cov:-no final stats}"
  [ "$result" = ok ]
}

status=0
pids=()
outs=()
for t in "${targets[@]}"; do
  # At most $jobs at once: wait for the oldest before starting another.
  if [ ${#pids[@]} -ge "$jobs" ]; then
    wait "${pids[0]}" || status=1
    cat "${outs[0]}"; rm -f "${outs[0]}"
    pids=("${pids[@]:1}"); outs=("${outs[@]:1}")
  fi
  out=$(mktemp)
  run_one "$t" >"$out" 2>&1 &
  pids+=($!); outs+=("$out")
done
for i in "${!pids[@]}"; do
  wait "${pids[$i]}" || status=1
  cat "${outs[$i]}"; rm -f "${outs[$i]}"
done
exit $status
