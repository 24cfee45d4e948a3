"""Shared by the drive profiles' tests: the service run as an operator runs it."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

RunService = Callable[[str], "subprocess.CompletedProcess[str]"]


@pytest.fixture
def run_service(tmp_path: Path) -> RunService:
    """``run(toml)``: ``controller-service run --config`` on the config text ``toml``, to its exit."""

    def run(toml: str) -> subprocess.CompletedProcess[str]:
        config = tmp_path / "service.toml"
        config.write_text(toml)
        return subprocess.run(
            [sys.executable, "-m", "controller_service.cli", "run", "--config", str(config)],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )

    return run
