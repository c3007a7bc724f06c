# shellcheck shell=bash
# Shared by build-px4.sh and build-ardupilot.sh: install what a firmware build needs,
# only what is missing. Sourced, not run.

# need_tools CMD:DEBIAN_PACKAGE ...  — apt-get the missing ones when root, else say what
# to install and exit 1.
need_tools() {
	local missing=() c
	for c in "$@"; do
		command -v "${c%%:*}" >/dev/null 2>&1 || missing+=("${c##*:}")
	done
	[ ${#missing[@]} -eq 0 ] && return 0
	if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
		echo ">> apt-get install -y ${missing[*]}"
		apt-get update
		DEBIAN_FRONTEND=noninteractive apt-get install -y "${missing[@]}"
	else
		echo "error: missing tools. Install them first, e.g.:" >&2
		echo "  sudo apt-get install -y ${missing[*]}" >&2
		exit 1
	fi
}

# need_python PIP_REQUIREMENT:IMPORT_NAME ...  — pip install the missing ones (empy must
# be 3.x: version 4 changed its API, and both firmwares' generators use the old one).
need_python() {
	local missing=() r req mod
	for r in "$@"; do
		req=${r%%:*}; mod=${r##*:}
		if [ "$mod" = em ]; then
			python3 -c 'import em, sys; sys.exit(0 if int(em.__version__.split(".")[0]) < 4 else 1)' \
				>/dev/null 2>&1 || missing+=("$req")
		else
			python3 -c "import $mod" >/dev/null 2>&1 || missing+=("$req")
		fi
	done
	[ ${#missing[@]} -eq 0 ] && return 0
	echo ">> pip install ${missing[*]}"
	# shellcheck disable=SC2086  # OSPREY_FW_PIP_ARGS is a list of words
	if ! python3 -m pip install ${OSPREY_FW_PIP_ARGS:-} "${missing[@]}"; then
		echo "error: pip install failed. Use a virtualenv, or set" >&2
		echo "  OSPREY_FW_PIP_ARGS='--user --break-system-packages'" >&2
		echo "then re-run. Needed: ${missing[*]}" >&2
		exit 1
	fi
}
