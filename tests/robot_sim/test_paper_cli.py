"""``robot-sim paper`` writes its figures and metrics (a short run)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from controller_service.law import Measurement
from robot_sim import paper
from robot_sim.cli import main

FIGURES = {
    "fig2_trajectory.png",
    "fig3_posture_errors.png",
    "fig4_d_hat.png",
    "fig5_velocity_errors.png",
    "fig6_torques.png",
    "fig7_phi_hat.png",
    "fig8_posture_errors_ref18.png",
    "fig9_velocity_errors_ref18.png",
    "fig10_posture_comparison.png",
    "fig11_velocity_comparison.png",
}


def test_paper_cli_writes_figures_and_metrics(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "paper"
    code = main(
        ["paper", "--out", str(out), "--duration-s", "1.0", "--period-s", "0.005", "--gamma", "printed", "--phi-hat0", "true"]
    )
    assert code == 0
    assert {p.name for p in out.iterdir()} >= FIGURES
    assert all((out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for name in FIGURES)
    report = json.loads((out / "metrics.json").read_text())
    assumptions = report["assumptions"]
    assert assumptions["gamma"] == [[0.8, 0.0, 0.0], [0.0, 1.5, 0.0], [0.0, 0.0, 0.3]]
    assert assumptions["phi_hat0"] == [20.0, 5.0, 1.25]
    assert assumptions["reading"]["reference_start"] == "origin"
    for kind in ("adaptive", "known-offset"):
        metrics = report["controllers"][kind]["metrics"]
        assert metrics["duration_s"] == pytest.approx(1.0)
        assert {"posture_settling_s", "velocity_settling_s", "iae_posture", "peak_tau_right_Nm"} <= set(metrics)
    readings = report["readings"]
    assert len(readings) == len(paper.sweep_readings(paper.Reading(phi_hat0="true", gamma="printed")))
    assert sum(row["default"] for row in readings) == 1
    assert "| phi_hat(0) |" in (out / "readings.md").read_text()
    assert "proposed (d unknown)" in capsys.readouterr().out


def test_reference_start_readings() -> None:
    plant = paper.PAPER_PLANT
    robot = paper.reading_scenario(paper.Reading(reference_start="robot"), "adaptive", 1e-3, 1.0)
    out = robot.make_controller().update(robot.make_reference().sample(0.0), _measurement(robot), 1e-3)
    assert (out.e1, out.e2, out.e3) == pytest.approx((0.0, 0.0, 0.0), abs=1e-15)
    coords = paper.reading_scenario(paper.Reading(reference_start="error-coordinates"), "adaptive", 1e-3, 1.0)
    out = coords.make_controller().update(coords.make_reference().sample(0.0), _measurement(coords), 1e-3)
    assert (out.e1, out.e2, out.e3) == pytest.approx(paper.PAPER_POSTURE0, abs=1e-12)
    centered = paper.reading_scenario(paper.Reading(reference_start="centered"), "adaptive", 1e-3, 1.0).make_reference()
    for t in (0.0, 0.3, 1.7):
        s = centered.sample(t)
        # C_r = M_r - d (cos, sin) stays on the unit circle around the origin.
        assert math.hypot(s.x_m - plant.d_m * math.cos(s.theta_rad), s.y_m - plant.d_m * math.sin(s.theta_rad)) == pytest.approx(
            1.0
        )


def _measurement(scenario) -> Measurement:
    s = scenario.initial_state
    return Measurement(s.x_m, s.y_m, s.theta_rad, s.v_mps, s.w_radps)


def test_bad_cli_values_are_rejected(tmp_path: Path) -> None:
    with pytest.raises(SystemExit):
        main(["paper", "--out", str(tmp_path), "--period-s", "0"])
    with pytest.raises(SystemExit):
        main(["paper", "--out", str(tmp_path), "--reference-start", "moon"])


@pytest.mark.parametrize(
    ("out_name", "options", "option"),
    [
        ("out", ["--period-s", "1e-9"], "--period-s"),
        ("out", ["--period-s", "5", "--duration-s", "0.2"], "--period-s"),
        ("out", ["--period-s", "1e-5", "--duration-s", "1e6"], "--period-s"),
        ("out", ["--duration-s", "1e300"], "--duration-s"),
        ("out", ["--duration-s", "1e-9", "--period-s", "1e-9"], "--duration-s"),
        ("existing", [], "--out"),
        ("existing/sub", [], "--out"),
    ],
)
def test_paper_refuses_bad_options_before_any_simulation(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    out_name: str,
    options: list[str],
    option: str,
) -> None:
    def no_simulation(*args: object, **kwargs: object) -> None:
        raise AssertionError("simulated")

    monkeypatch.setattr(paper, "run_reading", no_simulation)
    (tmp_path / "existing").write_text("keep me")
    assert main(["paper", "--out", str(tmp_path / out_name), *options]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"robot-sim: error: {option} = ")
    assert "is out of range: allowed" in err
    assert "Traceback" not in err
    assert (tmp_path / "existing").read_text() == "keep me"
    assert not (tmp_path / "out").exists()
