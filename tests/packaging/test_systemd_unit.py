"""The shipped systemd unit parses cleanly and keeps the properties deployment relies on."""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[2] / "packaging" / "controller-service.service"
INSTALLED_EXEC = "/opt/controller-service/.venv/bin/controller-service"


def _service_section() -> configparser.SectionProxy:
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str  # systemd keys are case-sensitive
    parser.read(UNIT)
    return parser["Service"]


def test_unit_verifies_without_warnings(tmp_path: Path) -> None:
    analyze = shutil.which("systemd-analyze")
    assert analyze, "systemd-analyze is needed to verify the unit (apt-get install systemd)"
    venv_exec = Path(sys.executable).with_name("controller-service")
    assert venv_exec.exists(), f"{venv_exec} missing: install the project (make setup)"
    unit = tmp_path / UNIT.name
    unit.write_text(UNIT.read_text().replace(INSTALLED_EXEC, str(venv_exec)))
    result = subprocess.run([analyze, "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    # verify exits 0 on unknown keys and bad values, reporting them on stderr only.
    assert result.stderr.strip() == "", result.stderr


def test_exec_start_is_the_installed_console_script() -> None:
    assert _service_section()["ExecStart"].split()[:2] == [INSTALLED_EXEC, "run"]


@pytest.mark.parametrize(
    ("key", "expected"),
    [
        ("Type", "notify"),
        ("WatchdogSec", "2"),
        ("TimeoutStartSec", "90"),
        ("DynamicUser", "yes"),
        ("Restart", "on-failure"),
        ("RestartPreventExitStatus", "2"),
        ("KillSignal", "SIGTERM"),
        ("NoNewPrivileges", "yes"),
        ("CapabilityBoundingSet", ""),
    ],
)
def test_unit_runs_unprivileged_restarts_on_failure(key: str, expected: str) -> None:
    assert _service_section()[key] == expected


def test_hardening_still_allows_af_can() -> None:
    assert {"AF_CAN", "AF_NETLINK"} <= set(_service_section()["RestrictAddressFamilies"].split())
