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

# ---------------------------------------------------------------- Debian tools
need_cmds=(git g++ gcc python3)
declare -A pkg_of=([git]=git [g++]=g++ [gcc]=gcc [python3]=python3)
missing_pkgs=()
for c in "${need_cmds[@]}"; do
	command -v "$c" >/dev/null 2>&1 || missing_pkgs+=("${pkg_of[$c]}")
done
if [ ${#missing_pkgs[@]} -gt 0 ]; then
	if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
		echo ">> apt-get install -y ${missing_pkgs[*]}"
		apt-get update
		DEBIAN_FRONTEND=noninteractive apt-get install -y "${missing_pkgs[@]}"
	else
		echo "error: missing tools. Install them first, e.g.:" >&2
		echo "  sudo apt-get install -y ${missing_pkgs[*]}" >&2
		exit 1
	fi
fi

# ------------------------------------------------------------- Python modules
# pip requirement -> import name. ArduPilot's generators need empy 3.x
# (3.3.4 is what ArduPilot's install-prereqs pins).
py_reqs=("empy==3.3.4:em" "future:future" "lxml:lxml" "pexpect:pexpect"
	"dronecan:dronecan" "pymavlink:pymavlink")
missing_py=()
for r in "${py_reqs[@]}"; do
	req=${r%%:*}; mod=${r##*:}
	if [ "$mod" = em ]; then
		python3 -c 'import em, sys; sys.exit(0 if int(em.__version__.split(".")[0]) < 4 else 1)' \
			>/dev/null 2>&1 || missing_py+=("$req")
	else
		python3 -c "import $mod" >/dev/null 2>&1 || missing_py+=("$req")
	fi
done
if [ ${#missing_py[@]} -gt 0 ]; then
	echo ">> pip install ${missing_py[*]}"
	# shellcheck disable=SC2086  # OSPREY_FW_PIP_ARGS is a list of words
	if ! python3 -m pip install ${OSPREY_FW_PIP_ARGS:-} "${missing_py[@]}"; then
		echo "error: pip install failed. Use a virtualenv, or set" >&2
		echo "  OSPREY_FW_PIP_ARGS='--user --break-system-packages'" >&2
		echo "then re-run. Needed: ${missing_py[*]}" >&2
		exit 1
	fi
fi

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
