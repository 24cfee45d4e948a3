"""robot_sim.entry: the lab's console scripts name the missing extra instead of a traceback."""

from __future__ import annotations

import importlib
import tomllib
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from robot_sim import entry

PYPROJECT = Path(__file__).resolve().parents[2] / "pyproject.toml"


def test_every_lab_script_starts_through_the_entry_and_each_entry_is_a_script() -> None:
    scripts = tomllib.loads(PYPROJECT.read_text())["project"]["scripts"]
    lab = {name: target for name, target in scripts.items() if name.startswith("robot-")}
    assert lab == {name: f"robot_sim.entry:{name.replace('-', '_')}" for name in entry.COMMANDS}
    for name in entry.COMMANDS:
        assert callable(getattr(entry, name.replace("-", "_")))


@pytest.mark.parametrize("command", sorted(entry.COMMANDS))
def test_with_its_extra_installed_the_command_runs_its_main(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        entry.run(command, ["--help"])
    assert done.value.code == 0 and capsys.readouterr().out.startswith(f"usage: {command}")


@pytest.mark.parametrize(("command", "extra"), [(c, extra) for c, (_, extra) in sorted(entry.COMMANDS.items())])
def test_without_its_extra_the_command_names_it_and_exits_1(
    command: str, extra: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def missing_numpy(name: str, *args: Any) -> Any:
        raise ModuleNotFoundError("No module named 'numpy'", name="numpy")

    monkeypatch.setattr(importlib, "import_module", missing_numpy)
    assert entry.run(command, ["--help"]) == entry.EXIT_MISSING_EXTRA
    err = capsys.readouterr().err
    assert (
        err == f"{command}: needs the [{extra}] extra (numpy is not installed): pip install 'robot-adaptive-tracking[{extra}]'\n"
    )


def test_a_subcommand_that_imports_what_only_it_needs_names_the_extra_too(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def main(argv: object) -> int:
        raise ModuleNotFoundError("No module named 'dask'", name="dask")  # e.g. robot-sweep run, at its start

    monkeypatch.setattr(importlib, "import_module", lambda name: SimpleNamespace(main=main))
    assert entry.run("robot-sweep", ["run"]) == entry.EXIT_MISSING_EXTRA
    assert "needs the [sweep] extra (dask is not installed)" in capsys.readouterr().err


@pytest.mark.parametrize("missing", ["robot_hil.no_such_module", "controller_service.gone", None])
def test_a_module_of_the_project_missing_is_raised_as_it_is(missing: str | None, monkeypatch: pytest.MonkeyPatch) -> None:
    """Not a missing extra: a broken install or a bug, whose traceback is what to see."""

    def broken(name: str, *args: Any) -> Any:
        raise ModuleNotFoundError(f"No module named {missing!r}", name=missing)

    monkeypatch.setattr(importlib, "import_module", broken)
    with pytest.raises(ModuleNotFoundError):
        entry.run("robot-hil", ["--help"])
