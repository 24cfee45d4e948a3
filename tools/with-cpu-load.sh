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

# The loader ends what it started: on TERM it kills its jobs (the sleep, a burst's busy loops) and
# exits. Its sleeps are waited for with `wait`, which a trapped signal interrupts (a foreground sleep
# would hold the trap back for up to PERIOD_S).
load() {
    trap 'kill $(jobs -p) 2>/dev/null; exit 0' TERM
    sleep "$START_S" & wait $!
    while :; do
        # Named after this script's pid ($0 of the busy loop), so they can be told from another load's;
        # --foreground keeps them in this process group (timeout makes a group of its own otherwise).
        for _ in $(seq "$BURNERS"); do timeout --foreground "$BURST_S" sh -c 'while :; do :; done' "with-cpu-load-$$" & done
        sleep "$PERIOD_S" & wait $!
    done
}

load 2>/dev/null &  # its stderr: the shell's notices of the jobs it kills
loader=$!
trap 'kill $loader 2>/dev/null; wait $loader 2>/dev/null' EXIT
set +e
"$@"
exit $?
