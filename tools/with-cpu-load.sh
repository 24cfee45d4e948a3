#!/usr/bin/env bash
# Run a command under a repeatable CPU load: BURNERS busy loops for BURST_S seconds every PERIOD_S
# seconds, the first after START_S. What a shared, loaded onboard computer does to a real-time run,
# on demand instead of by chance (`make soak-load` runs the soak so; docs/adaptation.md).
#
#   tools/with-cpu-load.sh COMMAND [ARGS...]
#
# Variables: START_S (70), PERIOD_S (60), BURST_S (10), BURNERS (3: one more than this machine's two
# cores, so the loop's threads compete for a core). The command's exit status is the script's; the
# busy loops end with it (their command line: sh -c 'while :; do :; done' with-cpu-load-PID).
set -euo pipefail

START_S=${START_S:-70} PERIOD_S=${PERIOD_S:-60} BURST_S=${BURST_S:-10} BURNERS=${BURNERS:-3}
for name in START_S PERIOD_S BURST_S BURNERS; do
    if ! [[ ${!name} =~ ^[0-9]+$ ]]; then
        echo "with-cpu-load.sh: $name = '${!name}' must be a whole number of seconds (BURNERS: a count)" >&2
        exit 2
    fi
done
if [ "$BURST_S" -ge "$PERIOD_S" ]; then
    echo "with-cpu-load.sh: BURST_S = $BURST_S must be shorter than PERIOD_S = $PERIOD_S" >&2
    exit 2
fi
[ $# -gt 0 ] || { echo "usage: tools/with-cpu-load.sh COMMAND [ARGS...]" >&2; exit 2; }

load() {
    sleep "$START_S"
    while :; do
        # Named after this script's pid ($0 of the busy loop), so they can be told from another load's;
        # --foreground keeps them in this process group (timeout makes a group of its own otherwise).
        for _ in $(seq "$BURNERS"); do timeout --foreground "$BURST_S" sh -c 'while :; do :; done' "with-cpu-load-$$" & done
        sleep "$PERIOD_S"
    done
}

load 2>/dev/null &  # its stderr: the shell's "Terminated" notice for the sleep the trap ends
loader=$!
# The burners first (once the loader is gone they belong to init and pkill -P no longer finds them).
trap 'pkill -P $loader 2>/dev/null; kill $loader 2>/dev/null; pkill -P $loader 2>/dev/null; wait 2>/dev/null' EXIT
set +e
"$@"
exit $?
