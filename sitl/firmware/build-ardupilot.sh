#!/usr/bin/env bash
# Build ArduPilot Copter SITL (build/sitl/bin/arducopter) from an ArduPilot
# checkout you provide.
#
#   sitl/firmware/build-ardupilot.sh SRC
#
# SRC: an ArduPilot git checkout (Copter 4.5+ / master; Osprey was validated
# against master @ 90700977c5, 2025-07-21, "ArduCopter V4.7.0-dev").
# With a normal clone and network access nothing in SRC is modified; waf
# initialises/updates the submodules it needs by itself.
#
# Environment:
#   OSPREY_FW_SPARSE_WORKAROUNDS=1  Only for incomplete copies of the sources
#       (mirrors without network, as on the machine this script was written
#       on): configures with --no-submodule-update, so the submodules
#       (modules/waf, modules/mavlink + pymavlink, modules/DroneCAN/{DSDL,
#       libcanard,pydronecan,dronecan_dsdlc}, ...) must already be checked out.
#   OSPREY_FW_PIP_ARGS  extra arguments for `pip install` (e.g.
#       "--user --break-system-packages" on a PEP-668 system Python).
#   OSPREY_FW_JOBS      parallel jobs (default: nproc).
set -euo pipefail

usage() { echo "usage: $0 SRC   (SRC = ArduPilot checkout)" >&2; exit 2; }
[ $# -eq 1 ] || usage
SRC=$(cd "$1" && pwd) || usage
if [ ! -f "$SRC/waf" ] || [ ! -d "$SRC/ArduCopter" ]; then
	echo "error: $SRC does not look like an ArduPilot checkout" >&2
	exit 2
fi

SPARSE=${OSPREY_FW_SPARSE_WORKAROUNDS:-0}
JOBS=${OSPREY_FW_JOBS:-$(nproc)}

# ------------------------------------------------------------ prerequisites
# shellcheck source=sitl/firmware/prereqs.sh
. "$(dirname "${BASH_SOURCE[0]}")/prereqs.sh"
need_tools git:git g++:g++ gcc:gcc python3:python3
# ArduPilot's generators need empy 3.x (3.3.4 is what its install-prereqs pins).
need_python empy==3.3.4:em future:future lxml:lxml pexpect:pexpect dronecan:dronecan \
	pymavlink:pymavlink

# ----------------------------------------------------------------------- build
configure_args=(--board sitl)
if [ "$SPARSE" = 1 ]; then
	echo ">> OSPREY_FW_SPARSE_WORKAROUNDS=1: not updating git submodules"
	configure_args+=(--no-submodule-update)
fi

cd "$SRC"
echo ">> ./waf configure ${configure_args[*]}"
start=$(date +%s)
nice -n 10 ./waf configure "${configure_args[@]}"
echo ">> ./waf copter -j$JOBS"
nice -n 10 ./waf copter -j"$JOBS"
end=$(date +%s)

BIN="$SRC/build/sitl/bin/arducopter"
[ -x "$BIN" ] || { echo "error: build finished but $BIN is missing" >&2; exit 1; }
echo
echo "ArduCopter SITL built in $((end - start)) s: $BIN"
echo "export OSPREY_ARDUPILOT_BIN=$BIN"
