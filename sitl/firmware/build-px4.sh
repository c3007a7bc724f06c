#!/usr/bin/env bash
# Build PX4 SITL (px4_sitl_default) from a PX4-Autopilot checkout you provide.
#
#   sitl/firmware/build-px4.sh SRC
#
# SRC: a PX4-Autopilot git checkout (upstream main / v1.15+; Osprey was
# validated against main @ 752ecd3, 2025-07-24). With a normal
# `git clone --recursive` and network access nothing in SRC is modified.
#
# Environment:
#   OSPREY_FW_SPARSE_WORKAROUNDS=1  Only for incomplete copies of the sources
#       (e.g. mirrors with missing blobs and no network, as on the machine this
#       script was written on). It:
#         * sets CONFIG_MODULES_GYRO_FFT=n (its CMSIS arm_common_tables.c may be
#           the missing blob) and CONFIG_MODULES_UXRCE_DDS_CLIENT=n (its build
#           downloads Micro-CDR from GitHub) in boards/px4/sitl/default.px4board;
#         * exports GIT_SUBMODULES_ARE_EVIL=1 so the build does not try to
#           `git submodule update` (submodules must already be checked out);
#         * creates a local tag (OSPREY_PX4_TAG, default v1.16.0) if SRC has no
#           v* tag, because PX4's version scripts need `git describe --tags`.
#       Neither module is used by Osprey. Undo with
#       `git -C SRC checkout boards/px4/sitl/default.px4board`.
#   OSPREY_PX4_TAG      tag to create when SRC has no tags (see above).
#   OSPREY_FW_PIP_ARGS  extra arguments for `pip install` (e.g.
#       "--user --break-system-packages" on a PEP-668 system Python; a venv is
#       the cleaner choice).
#   OSPREY_FW_JOBS      parallel jobs (default: nproc).
set -euo pipefail

usage() { echo "usage: $0 SRC   (SRC = PX4-Autopilot checkout)" >&2; exit 2; }
[ $# -eq 1 ] || usage
SRC=$(cd "$1" && pwd) || usage
if [ ! -f "$SRC/Makefile" ] || [ ! -f "$SRC/boards/px4/sitl/default.px4board" ]; then
	echo "error: $SRC does not look like a PX4-Autopilot checkout" >&2
	exit 2
fi

SPARSE=${OSPREY_FW_SPARSE_WORKAROUNDS:-0}
JOBS=${OSPREY_FW_JOBS:-$(nproc)}

# ------------------------------------------------------------ prerequisites
# shellcheck source=sitl/firmware/prereqs.sh
. "$(dirname "${BASH_SOURCE[0]}")/prereqs.sh"
need_tools git:git make:make cmake:cmake ninja:ninja-build g++:g++ gcc:gcc python3:python3
need_python "empy<4:em" jinja2:jinja2 pyyaml:yaml jsonschema:jsonschema kconfiglib:kconfiglib \
	pyros-genmsg:genmsg packaging:packaging toml:toml numpy:numpy pyserial:serial \
	psutil:psutil pymavlink:pymavlink

# ------------------------------------------------------ optional workarounds
set_kconfig() { # file key value  (idempotent)
	local f=$1 k=$2 v=$3
	if grep -q "^${k}=" "$f"; then
		sed -i "s|^${k}=.*|${k}=${v}|" "$f"
	elif grep -q "^# ${k} is not set" "$f"; then
		sed -i "s|^# ${k} is not set|${k}=${v}|" "$f"
	else
		printf '%s=%s\n' "$k" "$v" >>"$f"
	fi
}

if [ "$SPARSE" = 1 ]; then
	echo ">> OSPREY_FW_SPARSE_WORKAROUNDS=1: applying workarounds for incomplete sources"
	board="$SRC/boards/px4/sitl/default.px4board"
	set_kconfig "$board" CONFIG_MODULES_GYRO_FFT n
	set_kconfig "$board" CONFIG_MODULES_UXRCE_DDS_CLIENT n
	export GIT_SUBMODULES_ARE_EVIL=1
	if ! git -C "$SRC" describe --exclude 'ext/*' --tags --match 'v[0-9]*' >/dev/null 2>&1; then
		tag=${OSPREY_PX4_TAG:-v1.16.0}
		echo ">> no v* tag in $SRC: creating local tag $tag"
		git -C "$SRC" tag "$tag"
	fi
else
	if ! git -C "$SRC" describe --exclude 'ext/*' --tags --match 'v[0-9]*' >/dev/null 2>&1; then
		echo "error: $SRC has no v* git tag (shallow clone?). Run" >&2
		echo "  git -C $SRC fetch --tags   (or re-run with OSPREY_FW_SPARSE_WORKAROUNDS=1" >&2
		echo "  to create a local tag)" >&2
		exit 1
	fi
fi

# ----------------------------------------------------------------------- build
echo ">> building px4_sitl_default in $SRC (jobs=$JOBS)"
start=$(date +%s)
# j= is how PX4's Makefile passes the job count to ninja
nice -n 10 make -C "$SRC" px4_sitl_default j="$JOBS"
end=$(date +%s)

BIN="$SRC/build/px4_sitl_default/bin/px4"
[ -x "$BIN" ] || { echo "error: build finished but $BIN is missing" >&2; exit 1; }
echo
echo "PX4 SITL built in $((end - start)) s: $BIN"
echo "export OSPREY_PX4_BIN=$BIN"
