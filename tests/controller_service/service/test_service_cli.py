"""``controller-service run`` as a process: signals exit 0, config errors exit 2 before the bus opens.

A virtual bus in a subprocess is alone, so what is checked here is the exit code and the log
lines (the zero-torque frame on a shared bus is checked by the vcan suite and test_service_loop).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = str(Path(sys.executable).with_name("controller-service"))
EXAMPLE = Path(__file__).resolve().parents[3] / "packaging" / "service.toml"


def events(stderr: str) -> list[dict]:
    return [json.loads(line) for line in stderr.splitlines() if line.startswith("{")]


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_commands_zero_torque_and_exits_0(signum: signal.Signals) -> None:
    # The example file says socketcan/can0: -i/-c must override it (this host has no CAN at all).
    proc = subprocess.Popen(
        [SCRIPT, "run", "--config", str(EXAMPLE), "-i", "virtual", "-c", "cli-test", "--log-format", "json"],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stderr is not None
        first = json.loads(proc.stderr.readline())
        assert first["event"] == "started" and first["state"] == "INIT"
        proc.send_signal(signum)
        _, rest = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0
    log = {e["event"]: e for e in events(rest)}
    assert log["signal"]["signal"] == signum.name
    assert log["stopped"]["state"] == "SAFE_STOP" and log["stopped"]["reason"] == "OPERATOR"
    assert log["stopped"]["tx"]["TorqueCommand"] == 1  # the zero-torque frame of the shutdown
    assert log["exit"]["code"] == 0


@pytest.mark.parametrize(
    ("toml", "extra", "key"),
    [
        ("[control]\nperiod_s = -1.0\n", [], "control.period_s"),
        ("[safety]\nfeedback_timeout = 0.1\n", [], "safety.feedback_timeout"),
        ("[controller.gains]\nk2 = 0.0\n", [], "controller.gains.k2"),
        ("", ["--frame-log", "frames.pcap"], "logging.frame_log"),
        ("", ["-b", "0"], "bus.bitrate"),
    ],
)
def test_config_error_exits_2_before_touching_the_bus(tmp_path: Path, toml: str, extra: list[str], key: str) -> None:
    config = tmp_path / "service.toml"
    # A bus that cannot open here: reaching it would exit 1 with bus_open_failed instead.
    config.write_text('[bus]\ninterface = "socketcan"\nchannel = "can-missing"\n' + toml)
    done = subprocess.run([SCRIPT, "run", "--config", str(config), *extra], capture_output=True, text=True, timeout=30)
    assert done.returncode == 2, done.stderr
    assert f"config error: {key} = " in done.stderr
    assert "bus_open_failed" not in done.stderr


def test_bus_that_cannot_open_exits_1(tmp_path: Path) -> None:
    config = tmp_path / "service.toml"
    config.write_text('[bus]\ninterface = "no-such-interface"\nchannel = "x"\n')
    done = subprocess.run(
        [SCRIPT, "run", "--config", str(config), "--log-format", "json"], capture_output=True, text=True, timeout=30
    )
    assert done.returncode == 1
    assert [e["event"] for e in events(done.stderr)] == ["bus_open_failed"]
