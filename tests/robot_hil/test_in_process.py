"""The HIL rig in one process: the controller service's loop against the drive emulator (FMU) on an in-process bus."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import tomllib
from collections import Counter
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, ClassVar

import can
import numpy as np
import pytest

from can_protocol import CanProtocol
from controller_service.service.config import ServiceConfig
from robot_hil import in_process
from robot_hil.config import RigConfig, service_config_dict, service_toml
from robot_hil.drive_emulator import TRACE_COLUMNS as DRIVE_COLUMNS
from robot_hil.drive_options import default_drive_config
from robot_hil.frame_log import FRAME_LOG
from robot_hil.in_process import run_in_process
from robot_hil.plant_thread import cpus_available
from robot_hil.replay import replay_controller
from robot_hil.report import draw, hil_figure, plot_process
from robot_hil.result import CONTROLLER_TRACE, DRIVE_TRACE
from robot_sim.metrics import posture_error_norm, tracking_metrics
from robot_sim.scenario import scenario_preset
from robot_sim.simulation import TRACE_COLUMNS, simulate
from robot_sim.table import NpyRowWriter

SCENARIO = replace(scenario_preset("slow-circle"), duration_s=12.0, control_period_s=0.01)


def rig(fmu_path: Path, **drive: object) -> RigConfig:
    return RigConfig(SCENARIO, fmu_path, default_drive_config(SCENARIO, **drive))


@pytest.fixture(scope="module")
def clean_run(fmu_path: Path, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("hil")
    return run_in_process(rig(fmu_path), out), out


def test_closed_loop_converges_like_the_simulation(clean_run) -> None:
    result, _ = clean_run
    hil = tracking_metrics(result.controller)
    sim = tracking_metrics(simulate(SCENARIO))
    e = posture_error_norm(result.controller.load())
    assert e[-1] < 0.15 * e[0]
    # Same law, same plant (the FMU), zero-order hold in lockstep: only the protocol's quantization differs.
    assert hil["iae_posture"] == pytest.approx(sim["iae_posture"], rel=0.01)
    assert hil["final_posture_error"] == pytest.approx(sim["final_posture_error"], rel=0.05, abs=1e-3)
    assert len(result.controller) == len(result.drive.rows) == round(SCENARIO.duration_s / SCENARIO.control_period_s)
    assert [t["new"] for t in result.service_transitions] == ["RUNNING", "SAFE_STOP"]


def test_lockstep_is_deterministic(clean_run, fmu_path: Path, tmp_path: Path) -> None:
    again = run_in_process(rig(fmu_path), tmp_path)
    first = clean_run[0]
    latency = first.drive.rows.shape[1] - 1  # wall time: the one column that may differ
    np.testing.assert_array_equal(first.drive.rows[:, :latency], again.drive.rows[:, :latency])
    np.testing.assert_array_equal(first.controller.load().d_hat, again.controller.load().d_hat)


LOSS = {"loss_probability": 0.05}


@pytest.mark.parametrize(
    ("changes", "kwargs", "drive"),
    [
        pytest.param({}, {"service_thread": True}, {}, id="service-thread"),
        pytest.param({}, {"service_thread": True}, {**LOSS, "seed": 1}, id="service-thread-loss"),
        pytest.param({"interface": "virtual"}, {}, {}, id="virtual-bus"),
        pytest.param({"interface": "virtual"}, {}, {**LOSS, "seed": 2, "encoder_cpr": 4096}, id="virtual-bus-loss"),
        pytest.param({"plant_thread": True}, {}, {}, id="plant-thread"),
        pytest.param({"plant_thread": True}, {}, {**LOSS, "seed": 3, "fault_at_s": 8.0}, id="plant-thread-fault"),
    ],
)
def test_every_way_of_running_the_lockstep_rig_gives_the_results_of_the_default(
    fmu_path: Path, tmp_path: Path, changes: dict, kwargs: dict, drive: dict
) -> None:
    """The service in a thread of its own, python-can's virtual bus instead of the in-process one, the
    plant on its own thread: each gives the default run's results bit for bit (the same frames too)."""
    cfg = rig(fmu_path, **drive)
    default = run_in_process(cfg, tmp_path / "default")
    other = run_in_process(replace(cfg, **changes), tmp_path / "other", **kwargs)
    latency = default.drive.rows.shape[1] - 1  # wall time: the one column that may differ
    np.testing.assert_array_equal(default.drive.rows[:, :latency], other.drive.rows[:, :latency])
    np.testing.assert_array_equal(default.controller.load().rows(), other.controller.load().rows())
    assert default.frames_by_type == other.frames_by_type
    assert default.service_transitions == other.service_transitions
    assert default.service_rejected == other.service_rejected
    for out in ("default", "other"):  # every frame counted is in the log (written by one thread only)
        assert len((tmp_path / out / FRAME_LOG).read_text().splitlines()) == sum(default.frames_by_type.values())


@pytest.mark.parametrize(
    "changes", [{"clock": "realtime"}, {"interface": "socketcan", "channel": "vcan0"}], ids=["realtime", "vcan"]
)
def test_the_plant_thread_is_for_lockstep_in_one_process(fmu_path: Path, changes: dict) -> None:
    with pytest.raises(ValueError, match="plant_thread"):
        replace(rig(fmu_path), plant_thread=True, **changes)


@pytest.mark.parametrize("offset", ["fitted", "d_hat"])
def test_the_rig_passes_the_odometry_offset_to_the_service(fmu_path: Path, offset: str) -> None:
    config = ServiceConfig.from_dict(service_config_dict(replace(rig(fmu_path), odometry_offset=offset)))
    assert config.pose.odometry_offset == offset
    with pytest.raises(ValueError, match="odometry_offset = 'true' is out of range"):
        replace(rig(fmu_path), odometry_offset="true")


def test_the_streamed_traces_are_the_files_in_the_output_directory(clean_run) -> None:
    result, out = clean_run
    np.testing.assert_array_equal(np.load(out / DRIVE_TRACE), result.drive.rows)
    np.testing.assert_array_equal(np.load(out / CONTROLLER_TRACE), result.controller.load().rows())


class CountingWriter(NpyRowWriter):
    """An NpyRowWriter that remembers the most rows it ever held in memory."""

    made: ClassVar[list[CountingWriter]] = []

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.most = 0
        CountingWriter.made.append(self)

    def append(self, row: Sequence[float]) -> None:
        super().append(row)
        self.most = max(self.most, self.buffered_rows)


@pytest.mark.slow
def test_a_long_run_keeps_a_bounded_number_of_rows_in_memory(fmu_path: Path, tmp_path: Path, monkeypatch) -> None:
    """10,000 cycles: the recorder and the drive never hold more than one buffer of rows (4,096) in
    memory; every row is in the files. (Before, the recorder kept every update: 2 KB per cycle.)"""
    monkeypatch.setattr(in_process, "NpyRowWriter", CountingWriter)
    scenario = replace(SCENARIO, duration_s=100.0)
    result = run_in_process(RigConfig(scenario, fmu_path, default_drive_config(scenario)), tmp_path)
    cycles = round(scenario.duration_s / scenario.control_period_s)
    assert len(result.drive) == len(result.controller) == cycles
    controller, drive = CountingWriter.made
    assert (controller.columns, drive.columns) == (TRACE_COLUMNS, DRIVE_COLUMNS)
    assert 0 < controller.most <= 4096 and 0 < drive.most <= 4096
    assert np.load(tmp_path / CONTROLLER_TRACE).shape[0] == np.load(tmp_path / DRIVE_TRACE).shape[0] == cycles


def test_the_plot_process_draws_the_figure_drawn_here(clean_run, tmp_path: Path) -> None:
    result, _ = clean_run
    figure = hil_figure(result)
    draw(figure, tmp_path / "here.png")
    with plot_process(result.config) as plotter:
        assert (plotter.pid is not None) == (cpus_available() >= 2)  # a helper where a CPU is spare
        plotter.draw(draw, figure, tmp_path / "helper.png")
    assert (tmp_path / "helper.png").read_bytes() == (tmp_path / "here.png").read_bytes()


@pytest.mark.parametrize(("clock", "plots"), [("realtime", True), ("lockstep", False)])
def test_no_plot_process_beside_a_real_time_run_or_without_plots(fmu_path: Path, clock: str, plots: bool) -> None:
    with plot_process(replace(rig(fmu_path), clock=clock), enabled=plots) as plotter:
        assert plotter.pid is None


def test_frame_log_has_every_frame_and_replays_to_the_same_controller(clean_run) -> None:
    result, out = clean_run
    protocol = CanProtocol()
    names = {protocol.frame_id(t): t.__name__ for t in protocol.message_types}
    frames = list(can.LogReader(str(out / FRAME_LOG)))
    assert Counter(names[f.arbitration_id] for f in frames) == result.frames_by_type
    sent = result.drive.frames_sent
    for kind in ("EncoderFeedback", "PoseMeasurement", "DriveStatus"):
        assert result.frames_by_type[kind] == sent[kind]
    # One torque frame per encoder frame, and the zero-torque frame of the shutdown.
    assert result.frames_by_type["TorqueCommand"] == sent["EncoderFeedback"] + 1

    config = ServiceConfig.from_dict(service_config_dict(result.config))
    replayed, loop, mismatch = replay_controller(frames, config, SCENARIO)
    assert mismatch == 0.0
    np.testing.assert_array_equal(replayed.load().d_hat, result.controller.load().d_hat)
    np.testing.assert_array_equal(replayed.load().e1, result.controller.load().e1)
    assert loop.rejected() == result.service_rejected


def test_five_percent_frame_loss_still_converges(fmu_path: Path, tmp_path: Path) -> None:
    T = SCENARIO.control_period_s
    result = run_in_process(rig(fmu_path, loss_probability=0.05, seed=1, cmd_timeout_s=2 * T), tmp_path)
    lost = result.drive.frames_lost
    assert lost["EncoderFeedback"] > 0 and lost["PoseMeasurement"] > 0 and lost["TorqueCommand"] > 0
    e = posture_error_norm(result.controller.load())
    assert e[-1] < 0.25 * e[0]
    clean = tracking_metrics(simulate(SCENARIO))
    assert tracking_metrics(result.controller)["iae_posture"] < 1.5 * clean["iae_posture"]
    # Three commands missing in a row (lost feedback or lost answers) trip the 2-period watchdog;
    # the service stops on the drive's FAULT status and resumes once the drive is enabled again.
    during = [t for t in result.service_transitions if t["reason"] != "OPERATOR"]
    assert during[-1]["new"] == "RUNNING"
    assert {t["reason"] for t in during if t["new"] == "SAFE_STOP"} <= {"DRIVE_FAULT"}


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_generated_service_config_is_valid_toml(fmu_path: Path, clock: str) -> None:
    cfg = replace(rig(fmu_path), clock=clock, interface="socketcan", channel="vcan0")
    doc = service_config_dict(cfg)
    assert tomllib.loads(service_toml(cfg)) == doc
    config = ServiceConfig.from_dict(doc)
    assert config.control.period_s == SCENARIO.control_period_s
    assert config.control.check_period is (clock == "realtime")
    assert config.bus.can_kwargs() == {"interface": "socketcan", "channel": "vcan0"}


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "robot_hil.cli", *args], capture_output=True, text=True, timeout=300)


def test_cli_run_writes_log_metrics_and_plot(fmu_path: Path, tmp_path: Path) -> None:
    done = run_cli(
        "run",
        "--preset",
        "slow-circle",
        "--duration-s",
        "2",
        "--control-rate-hz",
        "100",
        "--fmu",
        str(fmu_path),
        "--out",
        str(tmp_path),
        "--encoder-cpr",
        "4096",
    )
    assert done.returncode == 0, done.stderr
    assert "real-time factor" in done.stdout and "IAE" in done.stdout
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["cycles"] == 200 and metrics["drive"]["fault_injection"]["encoder_cpr"] == 4096
    assert metrics["frames_by_type"]["EncoderFeedback"] == 200
    assert metrics["loop_latency_us"]["p50"] > 0 and metrics["real_time_factor"] > 0
    assert set(metrics["tracking"]) >= {"iae_posture", "posture_settling_s", "final_posture_error"}
    assert (tmp_path / "hil.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / FRAME_LOG).stat().st_size > 0


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--loss", "1.5"], "--loss-probability"),
        (["--plant", "m_kg=-1"], "m_kg"),
        (["--plant", "mass=3"], "mass"),
        (["--controller-param", "gains.k9=1"], "k9"),
        (["--control-rate-hz", "0"], "control-rate-hz"),
        (["--bus", "can0"], "--bus"),
        (["--fmu", "/nonexistent.fmu"], "--fmu"),
        (["--plant-thread", "on", "--clock", "realtime"], "--plant-thread"),
    ],
)
def test_cli_rejects_bad_values_naming_them(fmu_path: Path, tmp_path: Path, args: list[str], named: str) -> None:
    base = ["run", "--duration-s", "0.1", "--out", str(tmp_path)]
    done = run_cli(*base, *(["--fmu", str(fmu_path)] if "--fmu" not in args else []), *args)
    assert done.returncode == 2
    assert named in done.stderr


@pytest.mark.parametrize(
    "make",
    [
        lambda cfg: replace(cfg, lockstep_wait_s=0.0),  # LockstepClock refuses it after the buses are open
        lambda cfg: replace(cfg, fmu_path=cfg.fmu_path.with_name("missing.fmu")),  # the drive cannot open the FMU
    ],
    ids=["lockstep-wait-0", "missing-fmu"],
)
def test_a_run_that_fails_before_it_starts_shuts_its_buses_down(
    fmu_path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, make: Any
) -> None:
    opened = open_buses_recorded(monkeypatch)
    cfg = make(rig(fmu_path))
    with pytest.raises(Exception):  # noqa: B017 (what fails varies)
        run_in_process(cfg, tmp_path)
    assert len(opened) == 2 and all(bus._is_shutdown for bus in opened)


def open_buses_recorded(monkeypatch: pytest.MonkeyPatch) -> list[can.BusABC]:
    """Every bus ``can.Bus`` opens from now on in this test, in order."""
    opened: list[can.BusABC] = []
    real = can.Bus

    def recorded(*args: Any, **kwargs: Any) -> can.BusABC:
        opened.append(real(*args, **kwargs))
        return opened[-1]

    monkeypatch.setattr(can, "Bus", recorded)
    return opened


def test_a_stop_ends_the_run_at_the_next_cycle(fmu_path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``stop`` (set by ``robot-hil run`` on SIGINT): the result holds the cycles run, the files are consistent."""
    stop = threading.Event()

    def bar(n: int, enabled: bool) -> tuple[Any, Any]:
        return (lambda k: stop.set() if k == 9 else None), (lambda: None)

    monkeypatch.setattr(in_process, "progress_bar", bar)
    result = run_in_process(replace(rig(fmu_path), scenario=replace(SCENARIO, duration_s=0.5)), tmp_path, stop=stop)
    assert len(result.drive) == 10 and len(np.load(tmp_path / DRIVE_TRACE)) == 10
