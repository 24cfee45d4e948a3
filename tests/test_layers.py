"""The layers, as the import contracts in pyproject.toml declare them (README "Architecture").

``lint-imports`` (import-linter) checks the contracts on the tree; these tests run it, show that a
contract fails on a deliberately wrong import (in a copy of the tree), and check the two layers
that must need nothing but the standard library by reading their imports directly.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("can_protocol", "controller_service", "fmu_plant", "robot_hil", "robot_sim", "robot_cosim")
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _contracts() -> list[dict[str, object]]:
    with (REPO / "pyproject.toml").open("rb") as f:
        return list(tomllib.load(f)["tool"]["importlinter"]["contracts"])


def _lint_imports(root: Path) -> subprocess.CompletedProcess[str]:
    # Run from ``root`` with only ``root`` on the path, so that the copy (not the installed tree) is analysed.
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-logo", "--no-cache", str(root / "pyproject.toml")],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def _tree_copy(dst: Path) -> Path:
    for name in PACKAGES:
        shutil.copytree(REPO / name, dst / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", dst / "pyproject.toml")
    return dst


def test_every_contract_is_kept() -> None:
    result = _lint_imports(REPO)
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"Contracts: {len(_contracts())} kept, 0 broken." in result.stdout


@pytest.mark.parametrize(
    ("module", "bad_import", "contract"),
    [
        ("controller_service/law/adaptive.py", "import can", "The law is pure"),
        ("controller_service/law/reference.py", "import numpy", "The law is pure"),
        ("can_protocol/codec.py", "import controller_service.law", "The protocol knows no law"),
        ("controller_service/service/loop.py", "import fmu_plant.model", "The service imports the law and the protocol only"),
        ("controller_service/service/cli.py", "import robot_sim.paper", "Deployable layers never import the lab"),
        ("fmu_plant/model.py", "import numpy", "The plant model is standard library only"),
        ("fmu_plant/build.py", "import robot_hil.fmu", "Deployable layers never import the lab"),
        ("controller_service/law/params.py", "import robot_cosim.ssp", "The law is pure"),
        ("robot_cosim/robot_controller_slave.py", "import numpy", "The controller FMU ships"),
        ("robot_cosim/controller_interface.py", "import robot_sim.scenario", "The controller FMU ships"),
    ],
)
def test_a_wrong_import_breaks_its_contract(tmp_path: Path, module: str, bad_import: str, contract: str) -> None:
    root = _tree_copy(tmp_path)
    path = root / module
    source = path.read_text()
    future = "from __future__ import annotations\n"
    path.write_text(source.replace(future, f"{future}\n{bad_import}\n", 1))
    result = _lint_imports(root)
    assert result.returncode != 0, result.stdout
    broken = [line for line in result.stdout.splitlines() if line.endswith("BROKEN")]
    assert any(line.startswith(contract) for line in broken), result.stdout


def _imported_top_levels(package_dir: Path) -> dict[str, set[str]]:
    """Top-level module names imported by each file under ``package_dir`` (absolute imports only)."""
    found: dict[str, set[str]] = {}
    for path in package_dir.rglob("*.py") if package_dir.is_dir() else [package_dir]:
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name.partition(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.partition(".")[0])
        found[str(path.relative_to(REPO))] = names
    return found


@pytest.mark.parametrize(
    ("layer", "own"),
    [("controller_service/law", "controller_service"), ("fmu_plant/model.py", "fmu_plant")],
)
def test_layer_imports_the_standard_library_and_itself_only(layer: str, own: str) -> None:
    """Stronger than a forbidden list: any third-party import at all (even lazily, in a function) fails."""
    allowed = set(sys.stdlib_module_names) | {"__future__", own}
    offenders = {f: sorted(n - allowed) for f, n in _imported_top_levels(REPO / layer).items() if n - allowed}
    assert not offenders
    if own == "controller_service":  # the law's own imports stay inside the law
        for path in (REPO / layer).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("controller_service"):
                    assert node.module.startswith("controller_service.law"), (path.name, node.module)
