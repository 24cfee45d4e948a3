#!/usr/bin/env bash
# System prerequisites of `make setup`: a Python >= 3.11 that can create a venv; Debian's
# python3.X-dev (the static, position-independent libpython3.X-pic.a and headers that the FMU's own
# binary embeds, plus the shared libpython that pythonfmu's binary needs in the tests that show its
# defects); the static zlib and expat the binary links; gcc (the binary and the C-host tests);
# valgrind (the clean-exit test); util-linux's unshare (the no-Python mount-namespace test); binutils'
# objdump (what the binary needs); and systemd-analyze (the test that verifies the shipped systemd unit).
# On Debian as root, missing packages are installed with apt; elsewhere the missing piece is named.
set -euo pipefail
py="${1:-}"
[ -n "$py" ] || { echo "error: no python3 found; install Python 3.11 or newer" >&2; exit 1; }
"$py" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' || {
  echo "error: $py is $("$py" --version 2>&1); Python 3.11 or newer is required" >&2; exit 1; }
ver=$("$py" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')

missing=()
"$py" -c 'import ensurepip, venv' 2>/dev/null || missing+=("python${ver}-venv")
ls /usr/lib/python${ver}/config-${ver}-*/libpython${ver}-pic.a >/dev/null 2>&1 \
  && [ -f "/usr/include/python${ver}/Python.h" ] && [ -f "/usr/lib/x86_64-linux-gnu/libpython${ver}.so.1.0" ] \
  || missing+=("python${ver}-dev")
[ -f /usr/lib/x86_64-linux-gnu/libz.a ] || missing+=("zlib1g-dev")
[ -f /usr/lib/x86_64-linux-gnu/libexpat.a ] || missing+=("libexpat1-dev")
command -v gcc >/dev/null || missing+=("gcc")
command -v objdump >/dev/null || missing+=("binutils")
command -v valgrind >/dev/null || missing+=("valgrind")
command -v unshare >/dev/null || missing+=("util-linux")
command -v systemd-analyze >/dev/null || missing+=("systemd")
[ ${#missing[@]} -eq 0 ] && exit 0

if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "installing system packages: ${missing[*]}"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
else
  echo "error: missing system packages: ${missing[*]} (e.g. apt-get install ${missing[*]})" >&2; exit 1
fi
