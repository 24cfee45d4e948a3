#!/usr/bin/env bash
# Make sure "$1" can create a virtual environment; on Debian, install python3-venv when root allows.
set -euo pipefail
py="${1:-python3}"
if [ -z "$py" ]; then echo "error: no python3 found; install python3 (3.11 or newer)" >&2; exit 1; fi
"$py" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' || {
  echo "error: $py is $("$py" --version 2>&1); Python 3.11 or newer is required" >&2; exit 1; }
if "$py" -c 'import ensurepip, venv' 2>/dev/null; then exit 0; fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  ver=$("$py" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "python${ver}-venv" || \
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv
else
  echo "error: $py has no venv module; install python3-venv (apt-get install python3-venv)" >&2; exit 1
fi
