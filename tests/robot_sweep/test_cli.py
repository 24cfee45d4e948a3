"""``robot-sweep``: a bad spec or argument exits 2 naming the key, before any output, cluster or search."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import tomli_w

from robot_sweep import cli, engine, tune

TUNE = {"plants": 1, "generations": 1, "population": 2, "bounds": {"gains.k1": [1.0, 2.0]}}


@pytest.fixture
def no_work(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Records (and fails) any start of a cluster or of the search."""
    started: list[str] = []

    def refuse(name: str) -> Callable[..., Any]:
        def f(*args: Any, **kwargs: Any) -> Any:
            started.append(name)
            raise AssertionError(f"{name} started")

        return f

    monkeypatch.setattr(engine, "dask_client", refuse("cluster"))
    monkeypatch.setattr(tune, "tune", refuse("search"))
    return started


def _write(tmp_path: Path, doc: dict[str, Any]) -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(tomli_w.dumps(doc))
    return path


def _doc(make_doc: Callable[..., dict[str, Any]], **changes: Any) -> dict[str, Any]:
    doc = make_doc()
    doc["tune"] = dict(TUNE)
    for dotted, value in changes.items():
        section, _, key = dotted.partition("__")
        doc[section][key.replace("__", ".")] = value
    return doc


@pytest.mark.parametrize(
    ("command", "changes", "extra", "key"),
    [
        ("run", {"parameters__controller__gains__kk1": {"distribution": "fixed", "value": 1.0}}, [], "controller.gains.kk1"),
        ("run", {"scenario__control_period_s": 1e-12}, [], "scenario.control_period_s"),
        ("run", {"scenario__control_period_s": 0.9}, [], "scenario.control_period_s"),
        ("run", {"sweep__samples": 10_000_000}, [], "sweep.samples"),
        ("run", {}, ["--workers", "0"], "--workers"),
        ("tune", {"tune__bounds": {"gains.zz": [1.0, 2.0]}}, [], "tune.bounds.gains.zz"),
        ("tune", {"parameters__controller__gains__kk1": {"distribution": "fixed", "value": 1.0}}, [], "controller.gains.kk1"),
        ("tune", {}, ["--name", "x/y"], "--name"),
        ("tune", {}, ["--name", ""], "--name"),
        ("tune", {}, ["--name", ".hidden"], "--name"),
        ("tune", {}, ["--name", ".."], "--name"),
        ("tune", {}, ["--workers", "0"], "--workers"),
        ("tune", {"no_tune": True}, [], "tune = None"),
    ],
)
def test_a_bad_spec_or_argument_exits_2_before_any_work(
    make_doc: Callable[..., dict[str, Any]],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    no_work: list[str],
    command: str,
    changes: dict[str, Any],
    extra: list[str],
    key: str,
) -> None:
    no_tune = changes.pop("no_tune", False)
    doc = _doc(make_doc, **changes)
    if "scenario__control_period_s" in changes and changes["scenario__control_period_s"] == 0.9:
        doc["scenario"]["duration_s"] = 0.5
    if no_tune:
        del doc["tune"]
    out = tmp_path / "out"
    code = cli.main([command, str(_write(tmp_path, doc)), "--out", str(out), "--no-progress", *extra])
    err = capsys.readouterr().err
    assert code == cli.EXIT_USAGE, err
    assert key in err
    assert not out.exists()  # no spec.json, no rows.jsonl, no preset
    assert no_work == []  # no cluster, no search


def test_tune_refuses_an_out_path_that_is_a_file(
    make_doc: Callable[..., dict[str, Any]], tmp_path: Path, capsys: pytest.CaptureFixture[str], no_work: list[str]
) -> None:
    (tmp_path / "file").write_text("")
    code = cli.main(["tune", str(_write(tmp_path, _doc(make_doc))), "--out", str(tmp_path / "file" / "sub")])
    assert code == cli.EXIT_USAGE
    assert "--out" in capsys.readouterr().err
    assert no_work == []


@pytest.mark.parametrize("name", ["tuned", "my-preset_2", "v1.2"])
def test_plain_preset_names_are_accepted(name: str) -> None:
    assert tune.check_preset_name(name) == name
