"""The controller service's hardening where kernel behaviour matters (issue 10, items 1, 3, 4, 9), on vcan0.

The service runs as its own process (``controller-service run``) against a scripted drive in this
process that sends pose and encoder frames in real time and no DriveStatus at all. Rates are low
(20 Hz) and bounds generous, because Python in the VM is about 18x slower; what is checked is
which torque answered which feedback (from the service's own frame log: kernel receive times of
the feedback, send times of the torques), never how fast anything ran.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from can_protocol import (
    CanProtocol,
    ControllerHeartbeat,
    ControllerState,
    EncoderFeedback,
    PoseMeasurement,
    StopReason,
    TorqueCommand,
)
from controller_service.service.config import ServiceConfig
from controller_service.service.loop import ControlLoop
from controller_service.service.netlink import link_state

BusFactory = Callable[..., can.BusABC]
SCRIPT = str(Path(sys.executable).with_name("controller-service"))
T = 0.05
MAX_AGE_S = 1.0
STALL_S = 4.0
PROTOCOL = CanProtocol()
TORQUE_ID = PROTOCOL.frame_id(TorqueCommand)
ENCODER_ID = PROTOCOL.frame_id(EncoderFeedback)
STEP_TIMEOUT_S = 300.0


def service_toml(tmp_path: Path, channel: str, name: str = "service") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(
        f"""
[bus]
interface = "socketcan"
channel = "{channel}"
[control]
period_s = {T}
check_period = false   # real-time frames from a test process in a slow VM: jitter is not the subject
reference = "slow-circle"
[safety]
feedback_timeout_s = 2.0
max_feedback_age_s = {MAX_AGE_S}
recovery_sets = 5
[supervisor]
enabled = false   # the scripted drive does not move as commanded: the growing-error latch is not the subject
[logging]
format = "json"
status_interval_s = 0
"""
    )
    return path


class ScriptedDrive:
    """Pose + encoder frames every T in a thread of this process (no DriveStatus); keeps what it receives."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.sender = PROTOCOL.sender()
        self.received: list[can.Message] = []
        self.sent_encoders = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> ScriptedDrive:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        k = 0
        next_s = time.monotonic()
        while not self._stop.is_set():
            self.bus.send(self.sender.encode(PoseMeasurement(0.05, -0.04, 0.1 + 0.0005 * k)))
            self.bus.send(self.sender.encode(EncoderFeedback(3.0, 3.3)))
            self.sent_encoders += 1
            k += 1
            next_s += T
            while (left := next_s - time.monotonic()) > 0.0:
                msg = self.bus.recv(left)
                if msg is not None:
                    self.received.append(msg)

    def torques(self) -> list[TorqueCommand]:
        receiver = PROTOCOL.receiver()
        return [
            d.value for m in list(self.received) if (d := receiver.decode(m)) is not None and isinstance(d.value, TorqueCommand)
        ]

    def heartbeats(self) -> list[ControllerHeartbeat]:
        """Every heartbeat with a correct CRC, whoever sent it: each frame is checked by a receiver of
        its own, since two services' alive counters interleaved on one id are out of sequence for one
        receiver (every frame WRONGSEQUENCE when their offset exceeds max_delta_counter)."""
        out = []
        for m in list(self.received):
            d = PROTOCOL.receiver().decode(m)
            if d is not None and d.message_type is ControllerHeartbeat and d.value is not None:
                out.append(d.value)
        return out


def wait_for(condition: Callable[[], bool], timeout_s: float = STEP_TIMEOUT_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return False


@pytest.fixture
def start_service(tmp_path: Path) -> Iterator[Callable[..., subprocess.Popen[str]]]:
    procs: list[subprocess.Popen[str]] = []

    def start(config: Path, *extra: str) -> subprocess.Popen[str]:
        proc = subprocess.Popen([SCRIPT, "run", "--config", str(config), *extra], stderr=subprocess.PIPE, text=True)
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            proc.send_signal(signal.SIGTERM)
        try:
            proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


def events(stderr: str) -> list[dict]:
    return [json.loads(line) for line in stderr.splitlines() if line.startswith("{")]


def answers_with_age(frame_log: Path) -> list[tuple[TorqueCommand, float, int]]:
    """Each torque frame the service sent: its value, the age of the encoder frame it answered (its
    send time minus the kernel receive time of the last encoder frame before it in the log), and its
    place in the log (the service logs each frame it receives or sends, in order)."""
    receiver = PROTOCOL.receiver()
    out, last_encoder_s = [], None
    for place, msg in enumerate(can.LogReader(str(frame_log))):
        if msg.arbitration_id == ENCODER_ID:
            last_encoder_s = msg.timestamp
        elif msg.arbitration_id == TORQUE_ID and last_encoder_s is not None:
            d = receiver.decode(msg)
            if d is not None and isinstance(d.value, TorqueCommand):
                out.append((d.value, msg.timestamp - last_encoder_s, place))
    return out


def test_a_stalled_service_never_answers_old_feedback_with_torque(
    tmp_path: Path, vcan_channel: str, open_bus: BusFactory, start_service
) -> None:
    """SIGSTOP for 4 s with a drive that sends no status: the frames queued in the service's socket
    carry their kernel receive times and are answered with zero; recovery needs fresh sets. The
    signal may land between the service's last age check and its send: that one torque goes out
    late and is followed by zero at once (the next frame the service logs, before the heartbeat of
    the stop and before it handles another frame)."""
    log = tmp_path / "frames.log"
    proc = start_service(service_toml(tmp_path, vcan_channel), "--frame-log", str(log))
    zero = TorqueCommand(0.0, 0.0)
    with ScriptedDrive(
        open_bus(vcan_channel, can_filters=[{"can_id": TORQUE_ID, "can_mask": 0x7FF, "extended": False}])
    ) as drive:
        assert wait_for(lambda: sum(t != zero for t in drive.torques()) >= 20), "the service did not start running"
        os.kill(proc.pid, signal.SIGSTOP)
        time.sleep(STALL_S)  # about 80 feedback sets (160 frames) queue up in the service's socket
        os.kill(proc.pid, signal.SIGCONT)
        answered = len(drive.torques())
        assert wait_for(lambda: sum(t != zero for t in drive.torques()[answered:]) >= 20), "no recovery after the stall"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    stamped = answers_with_age(log)
    assert sum(age > MAX_AGE_S for _, age, _ in stamped) >= 30, "the stall left no backlog: the test shows nothing"
    late = [i for i, (t, age, _) in enumerate(stamped) if age > MAX_AGE_S and t != zero]
    assert len(late) <= 1, f"{len(late)} non-zero torques answered feedback older than {MAX_AGE_S} s"
    for i in late:  # the one in flight when the process was stopped
        assert stamped[i + 1][0] == zero and stamped[i + 1][2] == stamped[i][2] + 1, "a late torque was not taken back"
    stopped = {e["event"]: e for e in events(err)}["stopped"]
    assert stopped["rx"]["stale"] >= 30


def test_two_services_on_one_bus_latch_a_stop_of_their_own(
    tmp_path: Path, vcan_channel: str, open_bus: BusFactory, start_service
) -> None:
    procs = [start_service(service_toml(tmp_path, vcan_channel, f"service{i}")) for i in range(2)]
    with ScriptedDrive(open_bus(vcan_channel)) as drive:
        second = ControllerHeartbeat(ControllerState.SAFE_STOP, StopReason.SECOND_CONTROLLER)
        assert wait_for(lambda: drive.heartbeats().count(second) >= 2), "no SECOND_CONTROLLER heartbeat"
    for proc in procs:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        assert {e["event"]: e for e in events(err)}["stopped"]["reason"] == "SECOND_CONTROLLER"


def test_kernel_filters_keep_a_foreign_id_flood_out_of_the_loop(vcan_channel: str, open_bus: BusFactory) -> None:
    """The protocol's can_filters on a socketcan bus: 5000 foreign frames never reach Python, the
    protocol's frames and the error frames do."""
    bus = open_bus(vcan_channel, can_filters=PROTOCOL.can_filters())
    flood, drive = open_bus(vcan_channel), open_bus(vcan_channel)
    config = ServiceConfig.from_dict(
        {"control": {"check_period": False, "reference": "slow-circle"}, "logging": {"status_interval_s": 0}}
    )
    loop = ControlLoop.from_config(config, bus, protocol=PROTOCOL)
    sender = PROTOCOL.sender()
    for i in range(5000):
        flood.send(can.Message(arbitration_id=0x200 + i % 0x500, is_extended_id=False, data=bytes(8)))
        if i % 500 == 0:
            drive.send(sender.encode(EncoderFeedback(1.0, 1.0)))
    flood.send(can.Message(arbitration_id=0x100, is_extended_id=True, data=bytes(8)))  # our id, 29 bit: foreign
    drive.send(can.Message(arbitration_id=0x004, is_error_frame=True, dlc=8, data=bytes(8)))
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and loop.rx["EncoderFeedback"] + loop.rx["error_frame"] < 11:
        if (msg := bus.recv(1.0)) is not None:
            loop.handle(msg)
    assert loop.rx["EncoderFeedback"] == 10 and loop.rx["error_frame"] == 1
    assert loop.rx["other"] == 0


def test_netlink_reports_vcan_as_an_interface_without_can_state(vcan_channel: str, private_vcan: str) -> None:
    """vcan has no CAN controller: the kernel gives its kind and no IFLA_CAN_STATE, so a recovery
    that error frames announce cannot be confirmed there (the frames decide, docs/deployment.md)."""
    for name in (vcan_channel, private_vcan):
        state = link_state(name)
        assert state is not None and state.kind == "vcan" and state.can_state is None
    assert link_state("no-such-can9") is None


def test_forged_bus_off_stops_the_service_over_vcan(vcan_channel: str, open_bus: BusFactory) -> None:
    """Any raw socket can send a CAN_ERR_FLAG frame: a forged bus-off stops (the safe side)."""
    bus = open_bus(vcan_channel, can_filters=PROTOCOL.can_filters())
    forger = open_bus(vcan_channel)
    config = ServiceConfig.from_dict(
        {"control": {"check_period": False, "reference": "slow-circle"}, "logging": {"status_interval_s": 0}}
    )
    loop = ControlLoop.from_config(config, bus, protocol=PROTOCOL, link_state=lambda: link_state(vcan_channel))
    forger.send(can.Message(arbitration_id=0x040, is_error_frame=True, dlc=8, data=bytes(8)))
    msg = bus.recv(10.0)
    assert msg is not None and msg.is_error_frame
    loop.handle(msg)
    assert loop.bus_health.fault(time.monotonic()) == "bus-off"
