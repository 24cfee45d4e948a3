"""``fmu-plant build``: a missing build tool is named, with how to install it, before anything is built."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path
from typing import Any

import pytest

from fmu_plant.cli import main
from fmu_plant.embedded import EmbeddedPython


def _without(missing: str, monkeypatch: pytest.MonkeyPatch) -> None:
    if missing == "pythonfmu":
        find_spec = importlib.util.find_spec
        monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "pythonfmu" else find_spec(name, *a))
    elif missing == "gcc":
        monkeypatch.setattr(shutil, "which", lambda name, *a: None)
    else:  # Debian's python3.X-dev: a version no machine has
        find: Any = EmbeddedPython.find.__func__  # type: ignore[attr-defined]
        monkeypatch.setattr(EmbeddedPython, "find", classmethod(lambda cls: find(cls, "3.99")))


@pytest.mark.parametrize(
    ("missing", "hint"),
    [
        ("pythonfmu", "pip install 'robot-adaptive-tracking[fmu]'"),
        ("gcc", "apt-get install gcc"),
        ("python-dev", "apt-get install python3.99-dev"),
    ],
)
def test_build_names_a_missing_prerequisite_and_builds_nothing(
    missing: str, hint: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    _without(missing, monkeypatch)
    assert main(["build", "-o", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("fmu-plant: building the FMU") and hint in err and "Traceback" not in err, err
    assert not (tmp_path / "out").exists()
