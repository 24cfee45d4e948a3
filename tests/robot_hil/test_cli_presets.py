"""``robot-hil run --controller-preset NAME``: the adaptive law's gains from a named preset; the CLI's
refusals of bad input (exit 2, the option named with its range), SIGINT (exit 130) and truncated runs (exit 1)."""

from __future__ import annotations

import json
import re
import signal
import zipfile
from pathlib import Path
from typing import Any

import can
import pytest

from controller_service.law.presets import CONTROLLER_PRESETS
from robot_hil import cli, in_process
from robot_hil.cli import build_parser, scenario_from_args
from robot_hil.cli import main as robot_hil
from robot_sim.scenario import scenario_preset


def test_robot_hil_run_takes_a_preset_then_the_controller_params() -> None:
    args = build_parser().parse_args(["run", "--controller-preset", "tuned", "--controller-param", "gains.k4=7"])
    law = scenario_from_args(args).controller_config
    tuned = CONTROLLER_PRESETS["tuned"]
    assert law.gains.k4 == 7.0 and law.gains.k1 == tuned.gains.k1 and law.robust == tuned.robust  # type: ignore[union-attr]
    bad = build_parser().parse_args(["run", "--controller", "fierro-lewis", "--controller-preset", "tuned"])
    with pytest.raises(ValueError, match="--controller-preset"):
        scenario_from_args(bad)


@pytest.mark.parametrize("pose_every", [1, 10], ids=["pose-1kHz", "pose-100Hz"])
@pytest.mark.parametrize(
    "plant",
    [
        [],  # the paper's plant: the printed gains take 26.6 s here
        ["m_kg=26", "I_kgm2=3.5", "d_m=0.325", "coulomb_Nm=0.2", "viscous_Nms=0.002"],  # a corner of the swept range
    ],
    ids=["paper-plant", "heavy-high-friction"],
)
def test_the_hil_confirms_the_tuned_preset(fmu_path: Path, tmp_path: Path, plant: list[str], pose_every: int) -> None:
    """The FMU as the drives and the service over CAN (frame quantization), 1 kHz, lockstep, a pose frame
    every cycle or at the drive's default 100 Hz with the service's odometry between. At 100 Hz the
    heavy corner (d = 0.325 m, d_hat 0.2 m) settles because the odometry fits d: placed with d_hat, M is
    off by up to 1 cm between frames and the run ends at a posture error of 0.0147."""
    args = ["run", "--controller-preset", "tuned", "--duration-s", "4", "--pose-every", str(pose_every)]
    args += ["--fmu", str(fmu_path), "--out", str(tmp_path)]
    for assignment in plant:
        args += ["--plant", assignment]
    assert robot_hil([*args, "--no-plots", "--no-progress"]) == 0
    tracking = json.loads((tmp_path / "metrics.json").read_text())["tracking"]
    assert tracking["posture_settling_s"] is not None and tracking["posture_settling_s"] <= 2.5
    assert max(tracking["peak_tau_right_Nm"], tracking["peak_tau_left_Nm"]) <= 5.0


# Bad input: a clear error naming the option and its range, exit 2, no traceback, nothing lost.

RUN = ["run", "--no-plots", "--no-progress"]


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--duration-s", "1e-9"], r"--duration-s = 1e-09 is out of range: allowed a finite number in \[0.001, 604800\]"),
        (["--duration-s", "1e300"], r"--duration-s = 1e\+300 is out of range"),
        (["--duration-s", "nan"], r"--duration-s = nan is out of range"),
        (
            ["--duration-s", "0.3", "--delay-periods", "100000000"],
            r"--delay-periods = 100000000 .* an integer in \[0, 299\]",
        ),
        (
            ["--duration-s", "0.2", "--plant", "max_step_s=1e-12"],
            r"--plant max_step_s = 1e-12 .* >= 1e-09",
        ),
        (["--plant", "m_kg=-1"], r"--plant m_kg = -1 is out of range"),
        (["--plant", "foo=1"], r"--plant foo = 1 is out of range: allowed one of the known keys"),
        (["--initial", "x_m=abc"], r"--initial x_m = 'abc' is out of range: allowed a finite number"),
        (["--initial", "x_m=NaN"], r"--initial x_m = nan is out of range: allowed a finite number"),
        (["--initial", "v_mps=Infinity"], r"--initial v_mps = inf is out of range: allowed a finite number"),
        (["--initial", "x_m=true"], r"--initial x_m = True is out of range: allowed a finite number"),
        (["--initial", "foo=1"], r"--initial foo = 1 is out of range: allowed one of the known keys"),
        (["--lockstep-wait-s", "0"], r"--lockstep-wait-s = 0.0 is out of range: allowed a finite number > 0"),
        (["--control-rate-hz", "inf"], r"--control-rate-hz = inf is out of range: allowed a finite number in \(0, 1000000\]"),
        (["--control-rate-hz", "0"], r"--control-rate-hz = 0.0 is out of range"),
        (["--loss", "1.5"], r"--loss-probability = 1.5 is out of range: allowed a finite number in \[0, 1\)"),
        (["--cmd-timeout-s", "0"], r"--cmd-timeout-s = 0.0 is out of range: allowed a finite number > 0"),
        (["--encoder-cpr", "2"], r"--encoder-cpr = 2 is out of range: allowed 0 \(off\) or an integer >= 4"),
        (["--controller-param", "gains.k1=-1"], r"--controller-param gains.k1 = -1 is out of range: allowed a finite number > 0"),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, list) else "",
)
def test_run_refuses_bad_options_before_starting(
    fmu_path: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    options: list[str],
    message: str,
) -> None:
    out = tmp_path / "out"
    monkeypatch.setattr(can, "Bus", lambda *args, **kwargs: pytest.fail("a bus was opened for a refused run"))
    assert robot_hil([*RUN, "--fmu", str(fmu_path), "--out", str(out), *options]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err
    assert "Traceback" not in err and "LockstepClock" not in err
    assert not out.exists()  # refused before anything was written


def _zip(path: Path, members: dict[str, str]) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        for name, text in members.items():
            archive.writestr(name, text)
    return path


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda d: (d / "plain.fmu").write_text("not a zip") and d / "plain.fmu", "BadZipFile"),
        (lambda d: _zip(d / "nomd.fmu", {"a.txt": "hi"}), "KeyError: .*modelDescription.xml"),
        (lambda d: _zip(d / "badxml.fmu", {"modelDescription.xml": "<a"}), "XMLSyntaxError"),
        (lambda d: d / "missing.fmu", "is not a file"),
    ],
    ids=["not-a-zip", "no-model-description", "bad-xml", "missing"],
)
def test_run_refuses_a_bad_fmu(tmp_path: Path, capsys: pytest.CaptureFixture[str], make: Any, message: str) -> None:
    fmu = make(tmp_path)
    assert robot_hil([*RUN, "--duration-s", "0.2", "--fmu", str(fmu), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"robot-hil: --fmu = {str(fmu)!r}") and re.search(message, err), err


def test_a_refused_run_leaves_the_previous_result_whole_and_a_new_run_replaces_every_file(fmu_path: Path, tmp_path: Path) -> None:
    """A refused run touches nothing; a run removes every file of the previous one before it starts."""
    out = tmp_path / "out"
    assert robot_hil([*RUN, "--duration-s", "0.3", "--fmu", str(fmu_path), "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert json.loads(before["metrics.json"])["cycles"] == 300
    for options in (["--duration-s", "1e-9"], ["--duration-s", "0.3", "--delay-periods", "100000000"]):
        assert robot_hil([*RUN, "--fmu", str(fmu_path), "--out", str(out), *options]) == 2
        assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    (out / "hil.png").write_text("a previous run's plot")  # a file this run (--no-plots) does not write
    assert robot_hil([*RUN, "--duration-s", "0.1", "--fmu", str(fmu_path), "--out", str(out)]) == 0
    assert not (out / "hil.png").exists()
    assert json.loads((out / "metrics.json").read_text())["cycles"] == 100


def test_a_run_the_plant_cuts_short_exits_1_and_says_so(
    fmu_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Not a fault-injection scenario (docs/hil.md): the plant refusing a step ends the run early, exit 1."""
    monkeypatch.setattr(cli, "check_max_step", lambda scenario, field="": None)  # let the plant refuse the first step
    out = tmp_path / "out"
    assert robot_hil([*RUN, "--duration-s", "0.2", "--plant", "max_step_s=1e-12", "--fmu", str(fmu_path), "--out", str(out)]) == 1
    captured = capsys.readouterr()
    assert "INCOMPLETE: ended after 1 of 200 cycles" in captured.out
    assert "failed: the run ended after 1 of 200 cycles: the plant refused a step" in captured.err
    metrics = json.loads((out / "metrics.json").read_text())
    assert (metrics["cycles"], metrics["planned_cycles"], metrics["complete"]) == (1, 200, False)


def test_sigint_during_a_run_exits_130_and_leaves_no_partial_output(
    fmu_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Ctrl-C stops the drive at its next cycle; no result is presented and no half-written file stays."""

    def bar(n: int, enabled: bool) -> tuple[Any, Any]:
        def tick(k: int) -> None:
            if k == 50:
                signal.raise_signal(signal.SIGINT)

        return tick, lambda: None

    monkeypatch.setattr(in_process, "progress_bar", bar)
    out = tmp_path / "out"
    assert robot_hil([*RUN, "--duration-s", "0.3", "--fmu", str(fmu_path), "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert "interrupted (SIGINT)" in err and "Traceback" not in err
    assert list(out.iterdir()) == []
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


def _scenario_file(tmp_path: Path, **changes: Any) -> Path:
    data = {**scenario_preset("paper-circle").to_dict(), "duration_s": 0.2, **changes}
    path = tmp_path / "scenario.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"reference_pose0": 5}, r"--scenario reference_pose0 = 5 is out of range"),
        ({"initial_state": {"x_m": True}}, r"--scenario initial_state.x_m = True is out of range"),
        ({"duration_s": 1e-9}, r"--scenario duration_s = 1e-09 is out of range"),
        ({"duration_s": 1e9}, r"--scenario duration_s = 1000000000.0 is out of range"),
    ],
    ids=["pose0-not-a-list", "initial-bool", "duration-short", "duration-long"],
)
def test_drive_refuses_a_bad_scenario_file(
    fmu_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], changes: dict[str, Any], message: str
) -> None:
    path = _scenario_file(tmp_path, **changes)
    argv = [
        "drive",
        "--scenario",
        str(path),
        "-i",
        "virtual",
        "-c",
        "x",
        "--trace",
        str(tmp_path / "t.npy"),
        "--fmu",
        str(fmu_path),
    ]
    assert robot_hil(argv) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and "Traceback" not in err, err


@pytest.mark.parametrize("nodes", [["0"], ["999"], ["-1"], ["1", "128"]])
def test_canopen_log_refuses_node_ids_outside_1_127(tmp_path: Path, capsys: pytest.CaptureFixture[str], nodes: list[str]) -> None:
    log = tmp_path / "frames.log"
    log.write_text("")
    assert robot_hil(["canopen-log", str(log), "--nodes", *nodes]) == 2
    assert re.search(r"--nodes = -?\d+ is out of range: allowed an integer in \[1, 127\]", capsys.readouterr().err)
