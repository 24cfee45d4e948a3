"""``robot-cosim build`` and ``robot-cosim run`` as a user calls them."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from robot_cosim.cli import main


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory, fmu_path: Path) -> Path:
    """``robot-cosim build`` with the session's plant FMU (``--plant``; building one is fmu-plant's, tested there)."""
    out = tmp_path_factory.mktemp("cosim-build")
    command = [sys.executable, "-m", "robot_cosim.cli", "build", "-o", str(out), "--duration-s", "0.5", "--plant", str(fmu_path)]
    subprocess.run(command, check=True, capture_output=True)
    return out


def test_build_writes_the_controller_fmu_and_the_ssp(built: Path, fmu_path: Path) -> None:
    assert sorted(p.name for p in built.iterdir()) == ["RobotClosedLoop.ssp", "RobotController.fmu"]
    with zipfile.ZipFile(built / "RobotClosedLoop.ssp") as ssp:
        assert ssp.read("resources/RobotPlant.fmu") == fmu_path.read_bytes()


@pytest.mark.parametrize("master", ["libcosim", "fmpy"])
def test_run_writes_metrics_and_plot(built: Path, tmp_path: Path, capsys, master: str) -> None:
    assert main(["run", str(built / "RobotClosedLoop.ssp"), "--master", master, "--out", str(tmp_path)]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["master"] == master
    assert metrics["controller"] == "adaptive"
    assert metrics["simulated_s"] == pytest.approx(0.5)
    assert metrics["control_instants"] == 501
    assert metrics["loop_delay_steps"] == (1 if master == "libcosim" else 0)
    assert metrics["tracking"]["duration_s"] == pytest.approx(0.5)
    assert metrics["tracking"]["max_posture_error"] > 0.1
    assert (tmp_path / "cosim.png").stat().st_size > 10_000
    assert "real-time factor" in capsys.readouterr().out


def test_run_refuses_a_missing_file(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit):
        main(["run", str(tmp_path / "nope.ssp")])
    assert "is not a file" in capsys.readouterr().err


def test_run_refuses_a_file_that_is_not_an_ssp(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.ssp"
    bad.write_text("not a zip")
    with pytest.raises(SystemExit):
        main(["run", str(bad), "--master", "fmpy"])
    assert "bad.ssp: File is not a zip file" in capsys.readouterr().err


@pytest.mark.parametrize("master", ["libcosim", "fmpy"])
def test_run_refuses_bad_parameters_before_any_fmu_starts(built: Path, fmu_path: Path, tmp_path: Path, capsys, master) -> None:
    from robot_cosim.ssp import write_ssp
    from robot_sim.scenario import scenario_preset

    ssp = write_ssp(
        tmp_path / "bad.ssp", fmu_path, built / "RobotController.fmu", scenario_preset("paper-circle"), 0.01, {"gains.k1": -1.0}
    )
    with pytest.raises(SystemExit):
        main(["run", str(ssp), "--master", master, "--out", str(tmp_path / "out")])
    assert "bad.ssp: controller: gains.k1 = -1.0 is out of range: allowed a finite number > 0" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize(
    ("out_name", "options", "option"),
    [
        ("existing", [], "--out-dir"),
        ("existing/sub", [], "--out-dir"),
        ("out", ["--duration-s", "1e300"], "--duration-s"),
        ("out", ["--duration-s", "1e-9"], "--duration-s"),
    ],
)
def test_build_refuses_bad_options_before_building(
    tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch, out_name: str, options: list[str], option: str
) -> None:
    def no_build(*args: object) -> None:
        raise AssertionError("built")

    monkeypatch.setattr("robot_cosim.cli.build_all", no_build)
    (tmp_path / "existing").write_text("keep me")
    err = _refused(["build", "-o", str(tmp_path / out_name), *options], capsys)
    assert f"robot-cosim: error: {option} = " in err
    assert "is out of range: allowed" in err
    assert (tmp_path / "existing").read_text() == "keep me"
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("out_name", "options", "option"),
    [
        ("existing", [], "--out"),
        ("existing/sub", [], "--out"),
        ("out", ["--stop-time-s", "1e-9"], "--stop-time-s"),
        ("out", ["--stop-time-s", "1e300"], "--stop-time-s"),
        ("out", ["--step-size-s", "1e-9"], "--step-size-s"),
        ("out", ["--step-size-s", "0.01"], "--step-size-s"),
        ("out", ["--step-size-s", "1e-5", "--stop-time-s", "1000"], "--stop-time-s"),
    ],
)
def test_run_refuses_bad_options_before_any_fmu_starts(
    built: Path, tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch, out_name: str, options: list[str], option: str
) -> None:
    def no_run(*args: object) -> None:
        raise AssertionError("ran")

    monkeypatch.setattr("robot_cosim.cli.run", no_run)
    (tmp_path / "existing").write_text("keep me")
    err = _refused(["run", str(built / "RobotClosedLoop.ssp"), "--out", str(tmp_path / out_name), *options], capsys)
    assert f"robot-cosim: error: {option} = " in err
    assert "is out of range: allowed" in err
    assert (tmp_path / "existing").read_text() == "keep me"
    assert not (tmp_path / "out").exists()
