"""The bare install (`pip install <project>`, no extras) is the onboard service and nothing else.

A fresh venv gets the project without extras; its interpreter runs ``controller-service run`` on a
virtual bus for a few hundred cycles against a scripted drive (bare_service_run.py) and reports
which modules were loaded. The installed distributions and the venv's size are checked too.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPT = Path(__file__).with_name("bare_service_run.py")
SOURCES = (
    "pyproject.toml",
    "README.md",
    "can_protocol",
    "controller_service",
    "fmu_plant",
    "robot_hil",
    "robot_sim",
    "robot_cosim",
    "robot_sweep",
)
LAB_DISTRIBUTIONS = {"numpy", "matplotlib", "fmpy", "pythonfmu", "patchelf", "tqdm", "tomli-w", "tomli_w", "pytest"}
CYCLES = 300
MAX_SITE_PACKAGES_MB = 15.0
"""The onboard install's bound (README: about 9 MB today, python-can and cantools with their dependencies)."""
VENV_SEED = ("pip", "setuptools", "_distutils_hack", "distutils-precedence")
CONFIG = """
[bus]
interface = "virtual"
channel = "bare-install"

[control]
period_s = 0.001
check_period = false
reference = "slow-circle"

[pose]
source = "frames"
max_propagation_s = 1.0

[safety]
feedback_timeout_s = 2.0

[logging]
status_interval_s = 0.0
"""


def _dir_size_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file() and not p.is_symlink())


@pytest.fixture(scope="module")
def bare_venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A venv with the project installed from a copy of its sources (so the build leaves the tree alone)."""
    root = tmp_path_factory.mktemp("bare")
    src = root / "src"
    src.mkdir()
    for name in SOURCES:
        (shutil.copytree if (REPO / name).is_dir() else shutil.copy)(REPO / name, src / name)
    venv = root / "venv"
    subprocess.run([sys._base_executable, "-m", "venv", str(venv)], check=True, timeout=300)
    subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", str(src)],
        check=True,
        timeout=900,
    )
    return venv


@pytest.mark.slow
def test_bare_install_holds_the_service_dependencies_only(bare_venv: Path) -> None:
    listing = subprocess.run(
        [str(bare_venv / "bin" / "python"), "-m", "pip", "list", "--format", "json", "--disable-pip-version-check"],
        check=True,
        capture_output=True,
        text=True,
    )
    installed = {d["name"].lower() for d in json.loads(listing.stdout)}
    assert {"python-can", "cantools", "robot-adaptive-tracking"} <= installed
    assert not installed & LAB_DISTRIBUTIONS, installed & LAB_DISTRIBUTIONS
    (site,) = (bare_venv / "lib").glob("python3*/site-packages")
    own = [p for p in site.iterdir() if not p.name.startswith(VENV_SEED)]
    size_mb = sum(_dir_size_bytes(p) if p.is_dir() else p.stat().st_size for p in own) / 1e6
    print(f"bare install: {sorted(installed - set(VENV_SEED))}, {size_mb:.1f} MB in site-packages (without pip/setuptools)")
    assert size_mb < MAX_SITE_PACKAGES_MB, f"the onboard install grew to {size_mb:.1f} MB"


@pytest.mark.slow
def test_controller_service_runs_from_the_bare_install_without_lab_modules(bare_venv: Path, tmp_path: Path) -> None:
    config = tmp_path / "service.toml"
    config.write_text(CONFIG)
    proc = subprocess.run(
        [str(bare_venv / "bin" / "python"), str(SCRIPT), str(config), str(CYCLES)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,  # not the repository: its packages must come from the venv
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert "error" not in result, result
    assert result["rc"] == 0
    assert result["answered"] == CYCLES
    assert result["nonzero"] > CYCLES // 2  # the law ran (RUNNING), not only zero-torque answers
    assert result["lab_modules_loaded"] == []


@pytest.mark.slow
@pytest.mark.parametrize(
    ("drive", "code", "says"),
    [
        ("", 0, "service.toml: valid"),
        ('[drive]\nprofile = "cia402"\n', 1, "pip install 'robot-adaptive-tracking[cia402]'"),
    ],
    ids=["native", "cia402-without-canopen"],
)
def test_check_from_the_bare_install_validates_or_names_the_missing_extra(
    bare_venv: Path, tmp_path: Path, drive: str, code: int, says: str
) -> None:
    config = tmp_path / "service.toml"
    config.write_text(CONFIG + drive)
    done = subprocess.run(
        [str(bare_venv / "bin" / "controller-service"), "check", "--config", str(config)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert done.returncode == code, done.stderr
    assert says in done.stdout + done.stderr and "Traceback" not in done.stderr


@pytest.mark.slow
@pytest.mark.parametrize(
    ("command", "args", "extra"),
    [
        ("robot-sim", ["--help"], "sim"),
        ("robot-hil", ["--help"], "hil"),
        ("robot-cosim", ["--help"], "cosim"),
        ("robot-sweep", ["run", str(REPO / "examples" / "sweep-small.toml"), "--out", "out"], "sweep"),  # imports dask to run
        ("fmu-plant", ["build", "-o", "out"], "fmu"),  # the FMU builder: pythonfmu
    ],
    ids=["robot-sim", "robot-hil", "robot-cosim", "robot-sweep", "fmu-plant"],
)
def test_a_lab_command_in_the_bare_install_names_its_extra(
    bare_venv: Path, tmp_path: Path, command: str, args: list[str], extra: str
) -> None:
    """The bare install has every console script; one that needs an extra says which (it was an
    ImportError or CalledProcessError traceback)."""
    done = subprocess.run([str(bare_venv / "bin" / command), *args], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert done.returncode == 1, done.stderr
    assert done.stderr.startswith(f"{command}: ") and f"pip install 'robot-adaptive-tracking[{extra}]'" in done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "out").exists()
