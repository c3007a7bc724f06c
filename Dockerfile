# Osprey in an image: a CI runner or a cluster node runs `osprey` without a Rust toolchain.
#
#   docker build -t osprey .
#   docker run --rm -v "$PWD/out:/out" osprey \
#       sitl --fast --suite sitl/suites/builtin.toml --seeds 1..100 --log-dir /out --junit /out/suite.xml
#
# Two stages: `build` compiles the release binary and provisions the arm policy's ONNX
# Runtime library (the pinned wheel, its sha256 checked: src/arm/ort_runtime.rs); `runtime`
# is a slim Debian with the binary, the library in place (ORT_DYLIB_PATH) and the files a
# run reads (built-in suites, vehicle config, policy model). docs/ci/ has the recipes that
# use it (GitHub Actions, GitLab, Slurm, Kubernetes).
#
# docs/ci/check-image.sh builds these same stages without a Docker engine (the build stage
# on the host's toolchain, the runtime stage in a Debian root made by mmdebstrap) and runs
# the image's entrypoint there; keep the instructions below in the forms it reads (RUN in
# shell form, COPY --from=build SRC DST, ENV K=V, WORKDIR, ENTRYPOINT/CMD in JSON form).

FROM rust:1-slim-bookworm AS build
# python3 + pip: `osprey arm runtime` downloads the pinned onnxruntime wheel with pip.
RUN apt-get update && apt-get install -y --no-install-recommends python3 python3-pip ca-certificates && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin osprey
# Provision the library into a cache inside the stage, then lay it out for the runtime stage
# under a version-free name.
RUN rm -rf dist && mkdir -p dist/lib && XDG_CACHE_HOME="$PWD/dist/cache" target/release/osprey arm runtime && cp -L dist/cache/osprey/onnxruntime-*/libonnxruntime.so.* dist/lib/libonnxruntime.so && rm -rf dist/cache

FROM debian:bookworm-slim AS runtime
# libstdc++6 and libgcc-s1: ONNX Runtime's own dependencies (the osprey binary needs only libc).
RUN apt-get update && apt-get install -y --no-install-recommends ca-certificates libstdc++6 libgcc-s1 && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/target/release/osprey /usr/local/bin/osprey
COPY --from=build /src/dist/lib/libonnxruntime.so /usr/local/lib/osprey/libonnxruntime.so
COPY --from=build /src/sitl/suites /opt/osprey/sitl/suites
COPY --from=build /src/hw /opt/osprey/hw
COPY --from=build /src/models /opt/osprey/models
ENV ORT_DYLIB_PATH=/usr/local/lib/osprey/libonnxruntime.so
WORKDIR /opt/osprey
ENTRYPOINT ["osprey"]
CMD ["sitl", "--fast"]
