"""``robot-cosim build`` and ``robot-cosim run`` as a user calls them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from robot_cosim.cli import main


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cosim-build")
    subprocess.run(
        [sys.executable, "-m", "robot_cosim.cli", "build", "-o", str(out), "--duration-s", "0.5"], check=True, capture_output=True
    )
    return out


def test_build_writes_both_fmus_and_the_ssp(built: Path) -> None:
    assert sorted(p.name for p in built.iterdir()) == ["RobotClosedLoop.ssp", "RobotController.fmu", "RobotPlant.fmu"]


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


def test_run_reports_a_failed_co_simulation(built: Path, tmp_path: Path, capsys) -> None:
    """A controller with invalid parameters refuses every step: the run fails with a message, not a traceback."""
    from robot_cosim.ssp import write_ssp
    from robot_sim.scenario import scenario_preset

    ssp = write_ssp(
        tmp_path / "bad.ssp",
        built / "RobotPlant.fmu",
        built / "RobotController.fmu",
        scenario_preset("paper-circle"),
        0.01,
        {"gains.k1": -1.0},
    )
    assert main(["run", str(ssp), "--master", "libcosim", "--out", str(tmp_path / "out")]) == 1
    assert "failed" in capsys.readouterr().err
