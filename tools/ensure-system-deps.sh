#!/usr/bin/env bash
# System prerequisites of `make setup`: a Python >= 3.11 that can create a venv, a shared libpython
# (the FMU's binary links it), a C compiler (the test that loads the FMU from a plain C host) and
# systemd-analyze (the test that verifies the shipped systemd unit).
# On Debian as root, missing packages are installed with apt; elsewhere the missing piece is named.
set -euo pipefail
py="${1:-}"
[ -n "$py" ] || { echo "error: no python3 found; install Python 3.11 or newer" >&2; exit 1; }
"$py" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' || {
  echo "error: $py is $("$py" --version 2>&1); Python 3.11 or newer is required" >&2; exit 1; }
ver=$("$py" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')

missing=()
"$py" -c 'import ensurepip, venv' 2>/dev/null || missing+=("python${ver}-venv")
"$py" -c 'import ctypes.util, sys; sys.exit(0 if ctypes.util.find_library("python'"$ver"'") else 1)' \
  || ldconfig -p 2>/dev/null | grep -q "libpython${ver}.so.1.0" || missing+=("libpython${ver}")
command -v cc >/dev/null || missing+=("gcc")
command -v systemd-analyze >/dev/null || missing+=("systemd")
[ ${#missing[@]} -eq 0 ] && exit 0

if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "installing system packages: ${missing[*]}"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
else
  echo "error: missing system packages: ${missing[*]} (e.g. apt-get install ${missing[*]})" >&2; exit 1
fi
