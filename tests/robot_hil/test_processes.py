"""The multi-process rig's frame pump (robot_hil.processes.ProcessRig.pump), without a bus."""

from __future__ import annotations

import subprocess
import sys
import time

import can

from robot_hil.processes import ProcessRig


class BusyListener:
    """A bus that has a frame every millisecond, always within the pump's receive timeout (a service
    sending its CiA 402 heartbeats and more)."""

    def recv(self, timeout: float) -> can.Message:
        time.sleep(0.001)
        return can.Message(arbitration_id=0x77F, data=b"\x05", is_extended_id=False)


def test_a_busy_bus_does_not_hide_that_the_drive_exited() -> None:
    """The drive process has ended while frames keep coming: ``pump`` returns at its next look
    (after a handful of frames), not at its timeout, as it did when it looked only in a quiet moment."""
    rig = object.__new__(ProcessRig)
    drive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(0.5)"])
    service = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        recorded: list[can.Message] = []
        rig.drive, rig.service, rig.listener, rig.recorder = drive, service, BusyListener(), recorded.append
        assert rig.pump(timeout_s=30.0) is False
        assert drive.poll() == 0
        assert len(recorded) < 10_000  # till the timeout: about 30,000 frames
    finally:
        service.kill()
        service.wait()
