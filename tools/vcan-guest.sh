#!/bin/bash
# Runs INSIDE the virtme-ng guest started by tools/vcan-exec.sh: creates vcan0, then runs the command stored in
# RUN_DIR/argv with a fresh, explicit environment, and leaves its exit status and timings in RUN_DIR.
# PATH is not carried into the guest and the host's root filesystem is read-only here, so every program is
# named by absolute path and HOME/TMPDIR point into RUN_DIR (inside a --rwdir).
set -uo pipefail
RUN_DIR=$1
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
read -r up_s _ </proc/uptime

fail() { echo "vcan-guest: $*" >&2; echo 3 >"$RUN_DIR/guest-rc"; echo "$up_s 0" >"$RUN_DIR/guest-times"; exit 3; }

/usr/sbin/modprobe vcan || fail "modprobe vcan failed"
/usr/sbin/ip link add dev vcan0 type vcan || fail "ip link add vcan0 failed"
/usr/sbin/ip link set up vcan0 || fail "ip link set up vcan0 failed"

# The disk images of tools/vcan-exec.sh ("LABEL PATH" per line, in the order of the disks: /dev/vda, vdb, ...),
# each mounted read-only over its path.
if [ -s "$RUN_DIR/disks" ]; then
  /usr/sbin/modprobe ext4 || fail "modprobe ext4 failed"
  letters=(a b c d e f g h)
  i=0
  while read -r label target; do
    dev=/dev/vd${letters[i]}
    i=$((i + 1))
    found=$(/usr/sbin/e2label "$dev" 2>&1) || fail "no image on $dev ($found)"
    [ "$found" = "$label" ] || fail "$dev holds image '$found', expected '$label'"
    /usr/bin/mount -t ext4 -o ro,noatime "$dev" "$target" || fail "cannot mount $dev ($label) on $target"
  done <"$RUN_DIR/disks"
fi

[ -s "$RUN_DIR/argv" ] || fail "no command in $RUN_DIR/argv"
mkdir -p "$RUN_DIR/tmp" "$RUN_DIR/home"
mapfile -d '' -t argv <"$RUN_DIR/argv"
mapfile -d '' -t passed_env <"$RUN_DIR/env"

env_vars=(
  "PATH=$REPO/.venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
  "VIRTUAL_ENV=$REPO/.venv"
  "HOME=$RUN_DIR/home"
  "TMPDIR=$RUN_DIR/tmp"
  "MPLCONFIGDIR=$RUN_DIR/home/.matplotlib"
  "XDG_CACHE_HOME=$RUN_DIR/home/.cache"
  "LANG=C.UTF-8"
  "PYTHONDONTWRITEBYTECODE=1"
  "PYTHONUNBUFFERED=1"
  "MPLBACKEND=Agg"
  "ROBOT_VCAN_GUEST=1"
  "ROBOT_VCAN_RUN_DIR=$RUN_DIR"
  "${passed_env[@]}"
)
cwd=$REPO
for kv in "${passed_env[@]}"; do
  case "$kv" in ROBOT_VCAN_CWD=*) cwd=${kv#ROBOT_VCAN_CWD=} ;; esac
done
cd "$cwd" || fail "cannot cd to $cwd"

t0=$(/usr/bin/date +%s.%N)
/usr/bin/env -i "${env_vars[@]}" "${argv[@]}"
rc=$?
t1=$(/usr/bin/date +%s.%N)
echo "$up_s $(/usr/bin/awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.3f", b - a }')" >"$RUN_DIR/guest-times"
echo "$rc" >"$RUN_DIR/guest-rc"
exit "$rc"
