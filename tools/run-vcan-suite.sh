#!/usr/bin/env bash
# The vcan suite: every test marked `vcan`, over a real SocketCAN vcan0, natively where the host has one,
# else inside ONE virtme-ng VM for the whole suite (tools/vcan-exec.sh). Called by `make test-vcan`.
#
#   tools/run-vcan-suite.sh [PYTEST_ARGS...]    default: tests/vcan/   (e.g. tests/vcan/test_socketcan_bus.py -k filter)
#
# The vcan tests are the tests under tests/vcan (its conftest marks them), so the default collects only
# those: collecting the whole tree imports every layer's test modules, which in a software-emulated VM
# costs tens of seconds.
#
# Fails (non-zero) when the suite could not run: apt failed, the VM did not boot, pytest failed or errored,
# or no test passed (pytest's "no tests collected", exit 5, is a failure here). The only way to skip it is
# the explicit opt-out ROBOT_VCAN_OPTOUT=1, which CI never sets. The closing line counts the results.
# Other variables: see tools/vcan-exec.sh and docs/vcan.md.
set -euo pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$REPO"

if [ "${ROBOT_VCAN_OPTOUT:-0}" = 1 ]; then
  echo "######################################################################"
  echo "# vcan suite SKIPPED by opt-out (ROBOT_VCAN_OPTOUT=1): the vcan tests #"
  echo "# did NOT run. Unset ROBOT_VCAN_OPTOUT to run them.                   #"
  echo "######################################################################"
  exit 0
fi

RUN_DIR=$(mktemp -d "${TMPDIR:-/tmp}/robot-vcan-suite.XXXXXX")  # kept when the suite fails, for its logs
JUNIT="$RUN_DIR/junit.xml"
[ $# -gt 0 ] || set -- tests/vcan/

t0=$(date +%s)
set +e
ROBOT_VCAN_RUN_DIR="$RUN_DIR" tools/vcan-exec.sh "$REPO/.venv/bin/python" -m pytest -m vcan -p no:cacheprovider \
  --junitxml="$JUNIT" --basetemp="$RUN_DIR/pytest" "$@"
rc=$?
set -e
elapsed=$(( $(date +%s) - t0 ))

if [ ! -f "$JUNIT" ]; then
  echo "vcan-suite: FAILED to run (exit status $rc, no test report; see the output above and $RUN_DIR)"
  exit $(( rc == 0 ? 1 : rc ))
fi
read -r passed failed skipped < <("$REPO/.venv/bin/python" - "$JUNIT" <<'EOF'
import sys
import xml.etree.ElementTree as ET

root = ET.parse(sys.argv[1]).getroot()
suites = [root] if root.tag == "testsuite" else root.findall("testsuite")
total, failed, skipped = (sum(int(s.get(k, 0)) for s in suites) for k in ("tests", "failures", "skipped"))
failed += sum(int(s.get("errors", 0)) for s in suites)
print(total - failed - skipped, failed, skipped)
EOF
)
if [ "$rc" -eq 0 ] && [ "$passed" -gt 0 ]; then
  rm -rf "$RUN_DIR"
  echo "vcan-suite: whole run ${elapsed} s"
else
  [ "$rc" -eq 5 ] && echo "vcan-suite: FAILED: pytest collected no vcan test"
  [ "$rc" -eq 0 ] && echo "vcan-suite: FAILED: no vcan test passed" && rc=1
  echo "vcan-suite: whole run ${elapsed} s; report, pytest tmp dirs and guest logs kept in $RUN_DIR"
fi
echo "vcan-suite: ${passed} passed, ${failed} failed, ${skipped} skipped"
exit "$rc"
