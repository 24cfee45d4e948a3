"""``controller-service run`` as a process: signals exit 0, config errors exit 2 before the bus opens.

A virtual bus in a subprocess is alone, so what is checked here is the exit code and the log
lines (the zero-torque frame on a shared bus is checked by the vcan suite and test_service_loop).
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from can_protocol import CanProtocol, ControllerHeartbeat
from controller_service.cli import main
from controller_service.service.cli import _signal_name
from controller_service.service.config import ServiceConfig

SCRIPT = str(Path(sys.executable).with_name("controller-service"))
EXAMPLE = Path(__file__).resolve().parents[3] / "packaging" / "service.toml"


def events(stderr: str) -> list[dict]:
    return [json.loads(line) for line in stderr.splitlines() if line.startswith("{")]


# Every catchable signal whose default would end the process (issue 10, item 6): a sample of each kind.
EXIT_SIGNALS = [
    signal.SIGTERM,
    signal.SIGINT,
    signal.SIGHUP,
    signal.SIGUSR1,
    signal.SIGUSR2,
    signal.SIGALRM,
    signal.SIGQUIT,
    signal.SIGVTALRM,
    signal.SIGPWR,
    signal.SIGRTMIN + 3,
]


def test_every_catchable_terminating_signal_is_handled() -> None:
    # In a fresh interpreter: pytest itself handles some signals (SIGALRM for its timeouts).
    code = "from controller_service.service.cli import _signal_name, terminating_signals as t; print(*map(_signal_name, t()))"
    names = set(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split())
    assert {_signal_name(s) for s in EXIT_SIGNALS} <= names
    assert names.isdisjoint({"SIGKILL", "SIGSTOP", "SIGCONT", "SIGCHLD", "SIGSEGV", "SIGPIPE", "SIGWINCH"})


def start_service(*extra: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    """The service alone on a private virtual bus, its JSON log on stderr; returns once it has started."""
    # The example file says socketcan/can0: -i/-c must override it (this host has no CAN at all).
    proc = subprocess.Popen(
        [SCRIPT, "run", "--config", str(EXAMPLE), "-i", "virtual", "-c", "cli-test", "--log-format", "json", *extra],
        stderr=subprocess.PIPE,
        text=True,
        env=None if env is None else {**os.environ, **env},
    )
    assert proc.stderr is not None
    settled = json.loads(proc.stderr.readline())
    # Its heap settled before the loop starts: the imports' objects are out of the collector's scans.
    assert settled["event"] == "heap_settled" and settled["frozen_objects"] > 10_000
    first = json.loads(proc.stderr.readline())
    assert first["event"] == "started" and first["state"] == "INIT"
    return proc


@pytest.mark.parametrize("signum", EXIT_SIGNALS, ids=_signal_name)
def test_signal_commands_zero_torque_and_exits_0(signum: int) -> None:
    proc = start_service()
    try:
        proc.send_signal(signum)
        _, rest = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0
    log = {e["event"]: e for e in events(rest)}
    assert log["signal"]["signal"] == _signal_name(signum)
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


SO_TIMESTAMP = getattr(socket, "SO_TIMESTAMP", 29)
"""Linux's SO_TIMESTAMP (and SCM_TIMESTAMP): the kernel's arrival time of each datagram, wall clock."""


def test_under_systemd_it_is_ready_pings_the_watchdog_while_it_turns_and_says_stopping(tmp_path: Path) -> None:
    """Type=notify with WatchdogSec=: READY=1 once the loop runs, WATCHDOG=1 at half the watchdog's
    time while the loop turns (none while the process is stopped), STOPPING=1 as soon as SIGTERM
    comes, before the zero-torque shutdown (so systemd disarms the watchdog for it)."""

    def received(sock: socket.socket, wait_s: float) -> list[tuple[float, bytes]]:
        """What arrives within the next ``wait_s`` [s]: (the kernel's arrival time [s], the line)."""
        out, deadline = [], time.monotonic() + wait_s
        while (left := deadline - time.monotonic()) > 0.0:
            sock.settimeout(left)
            with contextlib.suppress(TimeoutError):
                data, ancillary, _, _ = sock.recvmsg(64, socket.CMSG_SPACE(16))
                seconds, micros = struct.unpack("qq", ancillary[0][2])
                out.append((seconds + micros * 1e-6, data))
        return out

    def lines(arrivals: list[tuple[float, bytes]]) -> list[bytes]:
        return [line for _, line in arrivals]

    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(tmp_path / "notify"))
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMP, 1)
        proc = start_service(env={"NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "200000"})
        try:
            first = lines(received(sock, 1.0))
            assert first[0] == b"READY=1" and first[1:] and set(first[1:]) == {b"WATCHDOG=1"}, first
            proc.send_signal(signal.SIGSTOP)
            received(sock, 0.2)  # a ping on its way when it stopped
            assert received(sock, 0.6) == []  # a stopped loop pings no one: systemd's watchdog would fire
            proc.send_signal(signal.SIGCONT)
            assert b"WATCHDOG=1" in lines(received(sock, 1.0))
            proc.send_signal(signal.SIGTERM)
            _, log = proc.communicate(timeout=20)
            stopping = [t for t, line in received(sock, 1.0) if line == b"STOPPING=1"]
        finally:
            proc.kill()
    assert proc.returncode == 0
    shutdown = next(e for e in events(log) if e["event"] == "state" and e["reason"] == "OPERATOR")
    assert len(stopping) == 1 and stopping[0] <= shutdown["ts"], (stopping, shutdown)


# ------------------------------------------------------------------------------------------------
# Hostile configurations (issue 10, item 8): each exits 2 naming the key or the file, before the bus opens.

HOSTILE = Path(__file__).resolve().parent / "hostile_configs"
"""One file per hostile configuration; its first line says ``# expect: <key>`` (``--config``: the file itself)."""


def expected_key(path: Path) -> str:
    first = path.read_bytes().split(b"\n", 1)[0].decode("ascii")
    assert first.startswith("# expect: "), f"{path.name}: first line must say '# expect: <key>'"
    return first.removeprefix("# expect: ")


def run_in_process(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], argv: list[str]) -> tuple[int, str]:
    """``controller-service ARGV`` in this process, failing the test if it opens a bus."""

    def no_bus(*args: object, **kwargs: object) -> None:
        raise AssertionError("the bus was opened despite a bad configuration")

    monkeypatch.setattr(can, "Bus", no_bus)
    code = main(argv)
    return code, capsys.readouterr().err


@pytest.mark.parametrize("command", ["run", "check"])
@pytest.mark.parametrize("path", sorted(HOSTILE.glob("*.toml")), ids=lambda p: p.stem)
def test_hostile_config_exits_2_naming_the_key_before_the_bus_opens(
    path: Path, command: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    code, err = run_in_process(monkeypatch, capsys, [command, "--config", str(path)])
    assert code == 2, err
    assert f"config error: {expected_key(path)} = " in err
    assert len(err) < 1000 and "Traceback" not in err


@pytest.mark.parametrize("command", ["run", "check"])
def test_an_eds_only_canopen_refuses_exits_2_before_the_bus_opens(
    command: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The config's own reading of the EDS passes (INI, every object there); canopen's does not
    (a manufacturer object without a name). It used to surface after the bus opened, as a traceback."""
    from controller_service.service.drives.cia402 import shipped_eds

    eds = tmp_path / "unnamed-object.eds"
    eds.write_text(Path(shipped_eds()).read_text() + "\n[2000]\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\n")
    config = tmp_path / "service.toml"
    config.write_text(f'[bus]\ninterface = "virtual"\n[drive]\nprofile = "cia402"\n[drive.cia402]\neds = "{eds}"\n')
    code, err = run_in_process(monkeypatch, capsys, [command, "--config", str(config)])
    assert code == 2, err
    assert "config error: drive.cia402.eds = " in err and "canopen" in err and "Traceback" not in err


def test_check_says_a_good_config_is_valid_and_opens_nothing(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(can, "Bus", lambda *args, **kwargs: pytest.fail("check opened a bus"))
    assert main(["check", "--config", str(EXAMPLE), "-c", "can1"]) == 0
    out = capsys.readouterr().out
    assert f"{EXAMPLE}: valid" in out and "channel=can1" in out and "native drives" in out


def test_check_print_writes_the_effective_config_as_a_config_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The file, the overrides and every default, as TOML that ``run`` reads as the same config."""
    assert main(["check", "--config", str(EXAMPLE), "-b", "500000", "--log-format", "json", "--print"]) == 0
    effective = tmp_path / "effective.toml"
    effective.write_text(capsys.readouterr().out)
    expected = ServiceConfig.from_toml(EXAMPLE)
    expected = dataclasses.replace(
        expected,
        bus=dataclasses.replace(expected.bus, bitrate=500_000),
        logging=dataclasses.replace(expected.logging, format="json"),
    )
    assert ServiceConfig.from_toml(effective) == expected
    assert "timeout_s" in effective.read_text()  # the defaults are written out, not left implicit
    assert main(["check", "--config", str(effective)]) == 0


@pytest.mark.parametrize(
    "make",
    [
        pytest.param(lambda tmp: tmp / "missing.toml", id="missing"),
        pytest.param(lambda tmp: tmp, id="directory"),
        pytest.param(lambda tmp: Path("/dev/zero"), id="dev-zero"),
        pytest.param(lambda tmp: Path("/dev/null"), id="dev-null"),
        pytest.param(lambda tmp: _fifo(tmp), id="fifo-without-writer"),
        pytest.param(lambda tmp: _big(tmp), id="two-mebibytes"),
    ],
)
def test_a_config_path_that_is_no_small_regular_file_exits_2_at_once(
    make: Callable[[Path], Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    code, err = run_in_process(monkeypatch, capsys, ["run", "--config", str(make(tmp_path))])
    assert code == 2 and "config error: --config = " in err, err


def _fifo(tmp: Path) -> Path:
    path = tmp / "fifo.toml"
    os.mkfifo(path)
    return path


def _big(tmp: Path) -> Path:
    path = tmp / "big.toml"
    path.write_text("# padding\n" * 210_000)
    return path


@pytest.mark.parametrize("command", ["run", "check"])
@pytest.mark.parametrize(
    ("option", "key"), [("-c", "bus.channel"), ("-i", "bus.interface"), ("--frame-log", "logging.frame_log")]
)
def test_an_override_that_is_not_utf8_exits_2_naming_the_key(
    command: str, option: str, key: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Bytes that are not UTF-8 on the command line (a legal Linux path): no TOML, no UTF-8 log carries them."""
    value = os.fsdecode(b"/tmp/\xff.log" if option == "--frame-log" else b"can\xff")
    code, err = run_in_process(monkeypatch, capsys, [command, "--config", str(EXAMPLE), option, value])
    assert code == 2 and f"config error: {key} = " in err and "valid UTF-8" in err, err


@pytest.mark.parametrize("value", ["1" + "0" * 400, "-1", "0"])
def test_a_hostile_bitrate_on_the_command_line_exits_2(
    value: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    code, err = run_in_process(monkeypatch, capsys, ["run", "--config", str(EXAMPLE), "-b", value])
    assert code == 2 and "config error: bus.bitrate = " in err, err


# ------------------------------------------------------------------------------------------------
# The frame log (issue 10, item 7): control outlives its log; a kill loses at most the flush interval.


def logged_heartbeat_stamps(path: Path) -> list[float]:
    """The timestamps [s] of the ControllerHeartbeat frames in the frame log at ``path``."""
    heartbeat_id = CanProtocol().frame_id(ControllerHeartbeat)
    return [msg.timestamp for msg in can.LogReader(str(path)) if msg.arbitration_id == heartbeat_id]


def test_a_frame_log_on_a_full_disk_is_reported_and_control_goes_on(tmp_path: Path) -> None:
    full = tmp_path / "frames.log"
    full.symlink_to("/dev/full")  # every write-out fails with ENOSPC, like a full disk
    proc = start_service("--frame-log", str(full))
    try:
        assert proc.stderr is not None
        failed = json.loads(proc.stderr.readline())  # the first flush (heartbeats at 10 Hz) fails
        assert failed["event"] == "frame_log_failed", failed
        time.sleep(0.3)
        assert proc.poll() is None, "the service died of its frame log"
        proc.send_signal(signal.SIGTERM)
        _, rest = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0 and "Traceback" not in rest
    log = {e["event"]: e for e in [failed, *events(rest)]}
    assert "ENOSPC" in log["frame_log_failed"]["error"] or "No space" in log["frame_log_failed"]["error"]
    assert log["stopped"]["frame_log_failures"] >= 1
    assert log["stopped"]["tx"]["TorqueCommand"] == 1  # the zero-torque exit still went out


def test_the_frame_log_names_the_bus_channel_on_every_line(tmp_path: Path) -> None:
    """A candump log for canplayer: the frames the service sent name its channel too (python-can's
    writer named them vcan0 whatever the bus)."""
    path = tmp_path / "frames.log"
    proc = start_service("--frame-log", str(path))
    try:
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
    finally:
        proc.kill()
    channels = {line.split()[1] for line in path.read_text().splitlines()}
    assert channels == {"cli-test"}, channels


def test_sigkill_loses_at_most_the_flush_interval_of_the_frame_log(tmp_path: Path) -> None:
    """The log on disk after a SIGKILL: every heartbeat from the first, none missing between, and
    the last one at most a flush interval and a heartbeat period (and some scheduling) before the kill."""
    logs = ServiceConfig.from_toml(EXAMPLE)
    flush_s, period_s = logs.logging.frame_log_flush_interval_s, logs.control.heartbeat_period_s
    path = tmp_path / "frames.log"
    proc = start_service("--frame-log", str(path))
    try:
        time.sleep(1.5)
        killed_s = time.time()  # the virtual bus stamps frames with time.time()
        proc.kill()
        proc.wait(timeout=20)
    finally:
        proc.kill()
    stamps = logged_heartbeat_stamps(path)
    assert len(stamps) >= 8, stamps
    # None lost before the last flush: a lost write would leave a hole of at least a flush interval's
    # frames; a loaded machine delays a heartbeat by tens of ms, not by two periods.
    assert max(b - a for a, b in itertools.pairwise(stamps)) < 3 * period_s
    assert killed_s - stamps[-1] < flush_s + period_s + 0.3, (killed_s, stamps[-1])
