"""A drive pair that cannot be brought up stops the service with exit code 1 and the reason logged."""

from __future__ import annotations

import uuid


def test_no_cia402_drive_answering_exits_1_naming_the_bring_up(run_service) -> None:
    done = run_service(
        f"""
[bus]
interface = "virtual"
channel = "nobody-{uuid.uuid4().hex}"

[logging]
format = "json"

[drive]
profile = "cia402"

[drive.cia402]
sdo_timeout_s = 0.2
boot_timeout_s = 0.5
"""
    )
    assert done.returncode == 1, done.stderr
    out = done.stdout + done.stderr
    assert '"event":"failed"' in out and "cia402 bring-up" in out and "Traceback" not in out
