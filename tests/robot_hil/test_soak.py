"""The real-time closed loop (robot_hil.soak): the drive's watchdog as real drives set it, the
soak's verdict, and a 60 s real-time regression that used to diverge (docs/adaptation.md)."""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import pytest

from controller_service.service.config import SafetyConfig
from robot_hil.cli import main as robot_hil
from robot_hil.config import RigConfig
from robot_hil.drive_emulator import DEFAULT_CMD_TIMEOUT_S, DriveConfig
from robot_hil.drive_options import default_drive_config
from robot_hil.soak import SOAK_FILE, Interval, longest_judged_interval_s, soak_virtual, stops_since, verdict
from robot_sim.scenario import scenario_preset

PAPER = scenario_preset("paper-circle")
WITH_CPU_LOAD = Path(__file__).resolve().parents[2] / "tools" / "with-cpu-load.sh"


def test_the_drive_watchdog_defaults_to_a_real_drives() -> None:
    """Tens to hundreds of ms (ODrive watchdog_timeout, CiA 402 heartbeat consumer time), longer
    than the service's own feedback timeout: the former 2 periods (2 ms) tripped on jitter."""
    assert DriveConfig(control_period_s=1e-3).cmd_timeout_s == DEFAULT_CMD_TIMEOUT_S
    assert default_drive_config(PAPER).cmd_timeout_s == DEFAULT_CMD_TIMEOUT_S
    assert 0.01 <= DEFAULT_CMD_TIMEOUT_S < 1.0
    assert SafetyConfig().feedback_timeout_s < DEFAULT_CMD_TIMEOUT_S


def _interval(minute: int, peak: float, saturation: float = 0.0, reason: str = "NONE") -> Interval:
    return Interval(60.0 * minute, 60.0 * minute, peak, peak, saturation, 0, 0, 0, 0, "RUNNING", reason, 0.2, [1.0] * 3, 60.0)


@pytest.mark.parametrize(
    ("intervals", "converged"),
    [
        ([_interval(1, 0.2), _interval(2, 0.005), _interval(3, 0.004)], True),
        ([_interval(1, 0.2), _interval(2, 0.005), _interval(3, 0.02)], False),  # left the bound after settling
        ([_interval(1, 0.2), _interval(2, 0.005, saturation=0.01), _interval(3, 0.004)], False),
        ([_interval(1, 0.2), _interval(2, 0.005), _interval(3, 0.004, reason="SUPERVISOR")], False),
        ([_interval(1, 0.2)], False),  # nothing judged after settling
    ],
)
def test_soak_verdict(intervals: list[Interval], converged: bool) -> None:
    assert verdict(intervals, settle_s=60.0, threshold=0.01)["converged"] is converged


def _reported(duration_s: float, interval_s: float) -> list[Interval]:
    """The intervals a soak of ``duration_s`` reports every ``interval_s`` (full ones only, as the runners do)."""
    n = math.floor(duration_s / interval_s + 1e-9)
    return [replace(_interval(0, 0.001), wall_s=(i + 1) * interval_s, sim_s=(i + 1) * interval_s) for i in range(n)]


@pytest.mark.parametrize(("duration_s", "settle_s"), [(3600.0, 60.0), (300.0, 60.0), (10.0, 6.0), (2.0, 0.0), (100.0, 99.0)])
def test_every_interval_up_to_the_longest_allowed_has_one_judged(duration_s: float, settle_s: float) -> None:
    longest_s = longest_judged_interval_s(duration_s, settle_s)
    for interval_s in [longest_s * f for f in (1.0, 0.97, 0.8, 0.6, 0.52, 0.5, 0.33, 0.1, 0.013)]:
        assert verdict(_reported(duration_s, interval_s), settle_s, threshold=0.01)["judged_intervals"] >= 1, interval_s
    assert verdict(_reported(duration_s, 0.51 * duration_s), settle_s, threshold=0.01)["judged_intervals"] == 0


def test_an_interval_names_the_stops_since_the_previous_one() -> None:
    totals = {"FEEDBACK_TIMEOUT": 3, "STALE_FEEDBACK": 1}
    assert stops_since(totals, {"FEEDBACK_TIMEOUT": 1, "STALE_FEEDBACK": 1}) == {"FEEDBACK_TIMEOUT": 2}
    assert stops_since(totals, {}) == totals
    iv = replace(_interval(2, 0.005), transitions=4, stops={"FEEDBACK_TIMEOUT": 2})
    assert "transitions 4 (stops FEEDBACK_TIMEOUT:2)" in iv.line()
    assert "stops" not in _interval(2, 0.005).line()


@pytest.mark.slow
def test_a_60_s_real_time_run_stays_bounded(fmu_path: Path, tmp_path: Path) -> None:
    """The paper's circle for 60 s on the wall clock, on whatever load this machine has: it used to
    diverge (estimates to 1e6, torques saturated at the DBC limit). What must hold on any load is
    asserted here: no saturation, no supervisor or non-finite stop, estimates finite and plausible.
    Convergence on the wall clock depends on the machine's load (a stall beyond the feedback timeout
    is a stop), so it is the soak's verdict (`make soak`, docs/adaptation.md), not a test's."""
    scenario = replace(PAPER, duration_s=60.0)
    cfg = RigConfig(scenario, fmu_path, default_drive_config(scenario), clock="realtime")
    intervals = soak_virtual(cfg, tmp_path, interval_s=10.0)
    assert len(intervals) == 6
    assert all(iv.saturation_share == 0.0 for iv in intervals)
    assert all(iv.reason not in ("SUPERVISOR", "NON_FINITE_OUTPUT") for iv in intervals)
    last = intervals[-1]
    assert math.isfinite(last.d_hat_m) and abs(last.d_hat_m - PAPER.plant.d_m) < 0.5
    assert all(math.isfinite(p) and abs(p) < 100.0 for p in last.phi_hat)


def test_the_soak_command_reports_every_interval_and_gives_its_verdict(fmu_path: Path, tmp_path: Path) -> None:
    """``robot-hil soak`` (what ``make soak`` runs), 2 s judged from 1 s on against a threshold no run meets: exit 1."""
    args = ["soak", "--duration-s", "2", "--interval-s", "1", "--settle-s", "0", "--threshold", "1e-12"]
    assert robot_hil([*args, "--controller-preset", "tuned", "--fmu", str(fmu_path), "--out", str(tmp_path)]) == 1
    lines = [json.loads(line) for line in (tmp_path / SOAK_FILE).read_text().splitlines()]
    assert [line["sim_s"] for line in lines] == [1.0, 2.0]
    summary = json.loads((tmp_path / "soak.json").read_text())
    assert summary["judged_intervals"] == 1 and not summary["converged"] and "posture error peak" in summary["failures"][0]
    assert all(isinstance(line["stops"], dict) for line in lines)
    for key in ("pose_frames_unpaired", "pose_frames_late"):  # counted since the start, by the service and the drive
        counts = [line["extra"][key] for line in lines]
        assert all(isinstance(n, int) and n >= 0 for n in counts) and counts == sorted(counts)
    assert json.loads((tmp_path / "soak.json").read_text())["extra"] == lines[-1]["extra"]


SHORT = ["--duration-s", "0.3"]


@pytest.mark.parametrize(
    ("options", "option", "allowed"),
    [
        ([*SHORT, "--interval-s", "nan"], "--interval-s", r"\[0.001, 604800\]"),
        ([*SHORT, "--interval-s", "0"], "--interval-s", r"\[0.001, 604800\]"),
        ([*SHORT, "--interval-s", "-1"], "--interval-s", r"\[0.001, 604800\]"),
        ([*SHORT, "--settle-s", "nan"], "--settle-s", ">= 0"),
        ([*SHORT, "--settle-s", "-1"], "--settle-s", ">= 0"),
        ([*SHORT, "--threshold", "nan"], "--threshold", "> 0"),
        ([*SHORT, "--threshold", "-1"], "--threshold", "> 0"),
        ([*SHORT, "--threshold", "0"], "--threshold", "> 0"),
        (["--duration-s", "1e300"], "--duration-s", r"\[0.001, 604800\]"),
        # A soak its verdict could not judge: settling to the end, no interval after the settling.
        (["--duration-s", "2", "--settle-s", "2"], "--settle-s", r"< --duration-s \(2 s\)"),
        (["--duration-s", "2", "--settle-s", "0.5", "--interval-s", "0.8"], "--interval-s", r"<= 0.75 \(half of"),
        (["--duration-s", "100"], "--interval-s", r"<= 20 \(half of"),  # the defaults: 60 s reports, 60 s settling
    ],
)
def test_soak_refuses_bad_options_before_starting(
    fmu_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], options: list[str], option: str, allowed: str
) -> None:
    out = tmp_path / "out"
    assert robot_hil(["soak", *options, "--fmu", str(fmu_path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert re.search(f"robot-hil: {option} = .* is out of range: allowed .*{allowed}", err) and "Traceback" not in err, err
    assert not out.exists()  # no soak.jsonl left behind


def _busy_loops(script_pid: int) -> int:
    """The busy loops of the load that the script of ``script_pid`` runs, by their command line."""
    found = subprocess.run(["pgrep", "-fx", f"sh -c while :; do :; done with-cpu-load-{script_pid}"], capture_output=True)
    return len(found.stdout.split())


def _start_with_load(command: str, output: int | None = subprocess.PIPE, **load: str) -> subprocess.Popen[str]:
    """The script in a session of its own: whatever happens, the test can end all it started."""
    env = {**os.environ, **load}
    return subprocess.Popen(
        [str(WITH_CPU_LOAD), "sh", "-c", command], env=env, stdout=output, stderr=output, text=True, start_new_session=True
    )


def test_the_cpu_load_runs_beside_the_command_and_ends_with_it() -> None:
    """``make soak-load``'s load: the busy loops run while the command does; the command's exit status
    is the script's; no busy loop outlives it (its bursts last 30 s: only the script's exit ends them sooner)."""
    script = _start_with_load("sleep 2; exit 3", subprocess.DEVNULL, START_S="0", PERIOD_S="60", BURST_S="30", BURNERS="2")
    try:
        time.sleep(1.0)
        assert _busy_loops(script.pid) == 2
        assert script.wait(timeout=30) == 3
        deadline = time.monotonic() + 5.0
        while _busy_loops(script.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _busy_loops(script.pid) == 0, "a busy loop outlived the command"
    finally:
        with contextlib.suppress(ProcessLookupError):  # the session's leftovers, had the script failed
            os.killpg(script.pid, signal.SIGKILL)
        script.wait()


@pytest.mark.parametrize(("load", "named"), [({"BURST_S": "60", "PERIOD_S": "60"}, "BURST_S"), ({"BURNERS": "x"}, "BURNERS")])
def test_a_bad_cpu_load_setting_is_refused_by_name(load: dict[str, str], named: str) -> None:
    refused = _start_with_load("exit 0", **load)
    _, err = refused.communicate(timeout=30)
    assert refused.returncode == 2 and named in err
