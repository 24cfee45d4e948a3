#!/usr/bin/env bash
# Run one command where a SocketCAN `vcan0` exists, and exit with its exit status.
#
#   tools/vcan-exec.sh CMD [ARG...]      e.g. tools/vcan-exec.sh .venv/bin/python -m bench.vcan_echo
#
# Natively when the host has a usable vcan0 (interface up, AF_CAN sockets bind to it). Otherwise (a kernel
# without CAN) it boots Debian's stock kernel in qemu with virtme-ng, the host's filesystem shared read-only
# and the repo read-write, creates vcan0 in the guest and runs the command there (tools/vcan-guest.sh).
# Missing host packages are installed with apt when running as root. See docs/vcan.md.
#
# Environment (all optional):
#   ROBOT_VCAN_FORCE_VM=1      use the VM even where vcan0 exists natively
#   ROBOT_VCAN_KVM=1           let qemu use KVM (default off: software emulation; KVM hangs on these machines)
#   ROBOT_VCAN_VM_MEMORY=2G    guest memory
#   ROBOT_VCAN_VM_CPUS=N       guest cpus (default: all host cpus)
#   ROBOT_VCAN_VM_TIMEOUT=3600 seconds before the VM is killed
#   ROBOT_VCAN_IMAGES=0        VM only: read Python's standard library and the venv over 9p instead of from
#                              their disk images (slower; see "Python from disk images" in docs/vcan.md)
#   ROBOT_VCAN_RUN_DIR=DIR     VM only: where the run keeps argv, env, guest exit status and timings, shared
#                              read-write with the guest, whose TMPDIR and HOME are in it (default: a fresh
#                              $TMPDIR/robot-vcan.XXXXXX, removed at exit; outside the work tree so a `make clean`
#                              elsewhere cannot pull it away mid-run)
# Variables named ROBOT_* and PYTEST_ADDOPTS are passed into the guest, whose environment is otherwise fresh.
set -euo pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
PY="$REPO/.venv/bin/python"
APT_PACKAGES=(qemu-system-x86 linux-image-amd64 busybox-static file iproute2 kmod e2fsprogs)
IMAGE_DIR="$REPO/build/vcan-images"

say() { echo "vcan-exec: $*" >&2; }
die() { say "error: $*"; exit 2; }

[ $# -gt 0 ] || die "usage: tools/vcan-exec.sh CMD [ARG...]"
[ -x "$PY" ] || die "$PY is missing: run 'make setup' first"

# Why vcan0 is not usable natively (empty output: it is).
native_vcan_problem() {
  [ -e /sys/class/net/vcan0 ] || { echo "no /sys/class/net/vcan0"; return; }
  (( $(cat /sys/class/net/vcan0/flags) & 1 )) || { echo "vcan0 exists but is down"; return; }
  "$PY" -c '
import socket
s = socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
s.bind(("vcan0",))
s.close()' 2>&1 | tail -1
}

# The newest installed kernel that has both a vmlinuz and vcan.ko (the running host kernel has no modules).
find_vcan_kernel() {
  local dir ver
  for dir in /lib/modules/*/; do
    ver=$(basename "$dir")
    if [ -r "/boot/vmlinuz-$ver" ] && compgen -G "$dir/kernel/drivers/net/can/vcan.ko*" >/dev/null; then
      echo "$ver"
    fi
  done | sort -V | tail -1
}

missing_host_tools() {
  [ -x /usr/bin/qemu-system-x86_64 ] || echo qemu-system-x86
  [ -n "$(find_vcan_kernel)" ] || echo linux-image-amd64
  command -v file >/dev/null || echo file
  # virtme-ng's initramfs needs a static busybox and checks it with `file`
  file -L "$(command -v busybox || echo /nonexistent)" 2>/dev/null | grep -q 'static' || echo busybox-static
  [ -x /usr/sbin/ip ] && [ -x /usr/sbin/tc ] || echo iproute2
  [ -x /usr/sbin/modprobe ] || [ -x /sbin/modprobe ] || echo kmod
  command -v mke2fs >/dev/null || echo e2fsprogs
}

install_host_tools() {
  local missing
  missing=$(missing_host_tools | tr '\n' ' ')
  [ -z "$missing" ] && return
  [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null ||
    die "missing: $missing- install as root: apt-get install ${APT_PACKAGES[*]}"
  say "installing with apt: ${APT_PACKAGES[*]} (missing: $missing)"
  local log="$RUN_DIR/apt.log"
  if ! { apt-get -o DPkg::Lock::Timeout=300 update -qq &&
         DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=300 install -y -qq --no-install-recommends \
           -o Dpkg::Options::=--force-confold "${APT_PACKAGES[@]}"; } >"$log" 2>&1; then
    tail -20 "$log" >&2
    die "apt-get failed (full log: $log)"
  fi
  missing=$(missing_host_tools | tr '\n' ' ')
  [ -z "$missing" ] || die "still missing after apt-get: $missing"
}

problem=$(native_vcan_problem)
if [ -z "$problem" ] && [ "${ROBOT_VCAN_FORCE_VM:-0}" != 1 ]; then
  say "vcan0 is available natively: running on the host"
  exec "$@"
fi
if [ -n "$problem" ]; then say "no native vcan0 ($problem): running in a virtme-ng VM"; fi
if [ -z "$problem" ]; then say "ROBOT_VCAN_FORCE_VM=1: running in a virtme-ng VM"; fi

RUN_DIR=${ROBOT_VCAN_RUN_DIR:-}
if [ -z "$RUN_DIR" ]; then
  RUN_DIR=$(mktemp -d "${TMPDIR:-/tmp}/robot-vcan.XXXXXX")
  trap 'rm -rf "$RUN_DIR"' EXIT
fi
mkdir -p "$RUN_DIR"
RUN_DIR=$(cd "$RUN_DIR" && pwd)

install_host_tools
[ -x "$REPO/.venv/bin/vng" ] || {
  say "installing the test extras (virtme-ng) into .venv"
  "$PY" -m pip install --quiet -e "$REPO[test]"
}
KVER=$(find_vcan_kernel)

vng_args=(--memory "${ROBOT_VCAN_VM_MEMORY:-2G}" --cpus "${ROBOT_VCAN_VM_CPUS:-$(nproc)}" --rwdir "$REPO")
case "$RUN_DIR/" in "$REPO"/*) ;; *) vng_args+=(--rwdir "$RUN_DIR") ;; esac
if [ "${ROBOT_VCAN_KVM:-0}" = 1 ]; then
  [ -w /dev/kvm ] || die "ROBOT_VCAN_KVM=1 but /dev/kvm is not usable"
  kvm_note="KVM on"
else
  vng_args+=(--disable-kvm)
  kvm_note="KVM off (ROBOT_VCAN_KVM=1 enables it)"
fi

# Python from disk images: over the guest's 9p root every stat and open of an import is a round trip to the
# host (no cache), so a process spends tens of seconds importing python-can and the service. The standard
# library and the venv go to the guest instead as ext4 images on virtio-blk disks, mounted read-only over
# their own paths by tools/vcan-guest.sh (the guest's page cache keeps them). Built without mounting
# (`mke2fs -d`) into build/vcan-images, rebuilt when anything under the tree is newer than its image; the
# lock keeps a second VM from rebuilding them under this one (it reads over 9p instead).
image_of() {  # image_of DIR LABEL [SKIP]: the path of an up-to-date ext4 image of DIR, without DIR/SKIP's contents
  local dir=$1 img="$IMAGE_DIR/$2.img" skip=${3:-} tree kib files
  if [ ! -f "$img" ] || [ -n "$(find "$dir" -newer "$img" -print -quit)" ]; then
    tree=$dir
    if [ -n "$skip" ]; then  # mke2fs -d takes a directory as it is: stage a copy without SKIP (kept empty)
      tree="$IMAGE_DIR/$2.stage"
      rm -rf "$tree" && mkdir -p "$tree/$skip"
      tar -C "$dir" --exclude="./$skip" -cf - . | tar -C "$tree" -xf - || die "cannot stage $dir for its image"
    fi
    kib=$(du -sk "$tree" | cut -f1)
    files=$(find "$tree" | wc -l)
    say "building $img from $dir ($(( kib / 1024 )) MiB, $files files${skip:+, without $skip})"
    rm -f "$img" "$img.tmp"
    mke2fs -q -t ext4 -O ^has_journal -L "$2" -N "$(( files * 5 / 4 + 4096 ))" -d "$tree" \
      "$img.tmp" "$(( kib * 5 / 4 + 65536 ))k" >&2 ||
      die "mke2fs could not build an image of $dir"
    [ "$tree" = "$dir" ] || rm -rf "$tree"
    mv "$img.tmp" "$img"
  fi
  echo "$img"
}

rm -f "$RUN_DIR/disks"
if [ "${ROBOT_VCAN_IMAGES:-1}" = 1 ]; then
  mkdir -p "$IMAGE_DIR"
  exec 9>"$IMAGE_DIR/lock"
  if flock -n 9; then
    stdlib=$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["stdlib"])')
    stdlib=$(realpath "$stdlib")
    # The interpreter's own site-packages stays out: the venv does not read it (no system site packages).
    [ "$(sed -n 's/^include-system-site-packages *= *//p' "$REPO/.venv/pyvenv.cfg")" = false ] && skip=site-packages || skip=
    for mount in "python-stdlib $stdlib $skip" "venv $REPO/.venv"; do
      read -r label dir skip <<<"$mount"
      img=$(image_of "$dir" "$label" "$skip")
      vng_args+=(--disk "$img")
      echo "$label $dir" >>"$RUN_DIR/disks"
    done
  else
    say "another VM holds $IMAGE_DIR: this one reads Python over 9p (slower)"
  fi
fi

# The command and the variables to pass, NUL-separated: no quoting through the kernel command line.
rm -f "$RUN_DIR/guest-rc" "$RUN_DIR/guest-times"
printf '%s\0' "$@" >"$RUN_DIR/argv"
{ printf 'ROBOT_VCAN_CWD=%s\0' "$PWD"
  env -0 | grep -z -E '^(ROBOT_[A-Za-z0-9_]*|PYTEST_ADDOPTS)=' | grep -z -v -E '^ROBOT_VCAN_(CWD|RUN_DIR)=' || true
} >"$RUN_DIR/env"

say "booting Debian kernel $KVER in qemu, $kvm_note, ${vng_args[*]:0:4}; run dir $RUN_DIR"
t0=$(date +%s.%N)
# qemu reopens /proc/self/fd/1 and /proc/self/fd/2 with O_TRUNC: when they are files (a CI log) that would
# overwrite everything printed before. Through a pipe the guest's output is appended in order instead.
set +e
PATH="$REPO/.venv/bin:$PATH" timeout --kill-after=30 "${ROBOT_VCAN_VM_TIMEOUT:-3600}" \
  "$REPO/.venv/bin/vng" "${vng_args[@]}" --run "/boot/vmlinuz-$KVER" \
  --exec "/bin/bash '$REPO/tools/vcan-guest.sh' '$RUN_DIR'" </dev/null 2>&1 | cat
rc=${PIPESTATUS[0]}
set -e
t1=$(date +%s.%N)

if [ ! -f "$RUN_DIR/guest-rc" ]; then
  [ "$rc" = 124 ] && say "the VM timed out after ${ROBOT_VCAN_VM_TIMEOUT:-3600} s"
  die "the VM did not run the command (vng exit status $rc)"
fi
guest_rc=$(cat "$RUN_DIR/guest-rc")
read -r up_s cmd_s <"$RUN_DIR/guest-times"
awk -v t0="$t0" -v t1="$t1" -v up="$up_s" -v cmd="$cmd_s" 'BEGIN {
  printf "vcan-exec: VM total %.1f s = command %.1f s + boot and shutdown %.1f s (guest kernel up %.1f s when the command started)\n",
         t1 - t0, cmd, t1 - t0 - cmd, up }' >&2
[ "$rc" = "$guest_rc" ] || say "warning: vng exit status $rc differs from the guest command's $guest_rc"
exit "$guest_rc"
