"""A drive pair that cannot be brought up stops the service with exit code 1 and the reason logged."""

from __future__ import annotations

import subprocess
import sys
import uuid
from pathlib import Path


def test_no_cia402_drive_answering_exits_1_naming_the_bring_up(tmp_path: Path) -> None:
    config = tmp_path / "service.toml"
    config.write_text(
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
    done = subprocess.run(
        [sys.executable, "-m", "controller_service.cli", "run", "--config", str(config)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 1, done.stderr
    out = done.stdout + done.stderr
    assert '"event":"failed"' in out and "cia402 bring-up" in out and "Traceback" not in out
