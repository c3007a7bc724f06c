#!/usr/bin/env bash
# Builds the stages of the project's Dockerfile without a Docker engine, and runs the
# image's entrypoint in the result — for machines where `docker build` cannot run.
#
#   bash docs/ci/check-image.sh [WORKDIR]      (as root; WORKDIR default /tmp/osprey-image)
#
# It reads the Dockerfile itself, so what it checks is the recipe as written:
# - the `build` stage runs on this machine's Rust toolchain (in place of the rust image):
#   its WORKDIR is a fresh copy of the source tree (git's tracked and untracked, unignored
#   files: the build context), its RUN lines run there in bash;
# - the `runtime` stage is a Debian bookworm root made by mmdebstrap (minbase, as the slim
#   image is), its RUN lines run in a chroot, COPY --from=build copies out of the build
#   stage, ENV / WORKDIR / ENTRYPOINT / CMD are taken as docker would;
# - then, in the chroot, with only the image's environment (no toolchain, no cache, no
#   HOME): the entrypoint with its default CMD, `arm runtime` (the library must come from
#   ORT_DYLIB_PATH), a built-in suite, and the policy model evaluated on ONNX Runtime.
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
work="${1:-/tmp/osprey-image}"
dockerfile="$repo/Dockerfile"
[ "$(id -u)" -eq 0 ] || { echo "check-image: needs root (mmdebstrap, chroot)"; exit 2; }
command -v mmdebstrap >/dev/null || DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mmdebstrap >/dev/null \
  || { apt-get update -qq; DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mmdebstrap >/dev/null; }

# The Dockerfile as logical lines (continuations joined, comments dropped).
mapfile -t lines < <(sed -e 's/^[[:space:]]*#.*$//' "$dockerfile" | awk '
  /\\$/ { sub(/\\$/, ""); buf = buf $0 " "; next }
  { print buf $0; buf = "" }' | grep -v '^[[:space:]]*$')

rm -rf "$work"; mkdir -p "$work"
stage=""; build_dir=""; root=""; cwd=""; envs=(); entry=""; cmd=""
t0=$(date +%s)
for line in "${lines[@]}"; do
  op="${line%% *}"; rest="${line#* }"
  case "$op" in
    FROM)
      stage="${rest##* AS }"
      echo "== stage $stage (FROM ${rest%% AS *})"
      if [ "$stage" = build ]; then
        build_dir="$work/build"; mkdir -p "$build_dir"
      else
        root="$work/rootfs"
        mmdebstrap --quiet --variant=minbase bookworm "$root"
        envs=(); cwd="/"
      fi ;;
    WORKDIR)
      if [ "$stage" = build ]; then cwd="$build_dir$rest"; mkdir -p "$cwd"; else cwd="$rest"; mkdir -p "$root$rest"; fi ;;
    COPY)
      if [[ "$rest" == --from=build* ]]; then
        set -- ${rest#--from=build }
        src="$build_dir$1"; dst="$root$2"
        mkdir -p "$(dirname "$dst")"
        if [ -d "$src" ]; then mkdir -p "$dst"; cp -a "$src/." "$dst/"; else cp -a "$src" "$dst"; fi
        echo "COPY $1 -> $2"
      elif [ "$rest" = ". ." ]; then
        (cd "$repo" && git ls-files -z --cached --others --exclude-standard) \
          | (cd "$repo" && tar --null -T - -cf -) | tar -xf - -C "$cwd"
        echo "COPY . . ($(find "$cwd" -type f | wc -l) files)"
      else
        echo "check-image: cannot read COPY $rest"; exit 2
      fi ;;
    RUN)
      echo "RUN $rest"
      if [ "$stage" = build ]; then
        (cd "$cwd" && bash -euo pipefail -c "$rest")
      else
        chroot "$root" /usr/bin/env -i PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
          "${envs[@]}" /bin/sh -ec "cd $cwd && $rest"
      fi ;;
    ENV) [ "$stage" = build ] || envs+=("$rest") ;;
    ENTRYPOINT) entry="$(python3 -c 'import json,sys,shlex; print(shlex.join(json.loads(sys.argv[1])))' "$rest")" ;;
    CMD) cmd="$(python3 -c 'import json,sys,shlex; print(shlex.join(json.loads(sys.argv[1])))' "$rest")" ;;
    *) echo "check-image: cannot read $op"; exit 2 ;;
  esac
done
echo "== stages built in $(( $(date +%s) - t0 )) s; image root $(du -sh "$root" | cut -f1)"

# Run as `docker run IMAGE [ARGS]` would: the image's environment only, from its WORKDIR,
# with /proc mounted (ONNX Runtime reads the CPU's features there).
mount -t proc proc "$root/proc"
trap 'umount "$root/proc" 2>/dev/null || true' EXIT
in_image() {
  chroot "$root" /usr/bin/env -i PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    "${envs[@]}" /bin/sh -ec "cd $cwd && exec $entry $*"
}
echo "== no toolchain in the image"
if chroot "$root" /bin/sh -c 'command -v cargo || command -v rustc'; then echo "check-image: a Rust toolchain is in the image"; exit 1; fi
echo "== default CMD: $entry $cmd"
in_image "$cmd" | tail -4
echo "== arm runtime"
out="$(in_image arm runtime)"; echo "$out"
case "$out" in *"(EnvVar)"*) ;; *) echo "check-image: ONNX Runtime did not come from ORT_DYLIB_PATH"; exit 1 ;; esac
echo "== a suite, with its JUnit file"
in_image sitl --fast --suite sitl/suites/builtin.toml --seeds 1..3 --log-dir /tmp/out --junit /tmp/out/suite.xml | tail -2
test -s "$root/tmp/out/suite.json" && test -s "$root/tmp/out/suite.xml"
echo "== the arm policy on ONNX Runtime"
in_image train --eval models/arm_policy.onnx | tail -3
echo "check-image: ok"
