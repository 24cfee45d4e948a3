"""``robot-sim paper --out DIR``: reproduce the simulation of the paper's Section 4.

Runs the proposed controller and the controller of the paper's reference [18] (d known) on the
plant model of ``fmu_plant`` (in process, zero-order hold at ``--period-s``), writes PNG figures
matching the paper's Figures 2-11 and ``metrics.json`` (every assumption, per-controller metrics
and, unless ``--no-sweep``, the same metrics for each reading of what the paper leaves open),
plus ``readings.md`` (that sweep as a markdown table).

The paper leaves open (docs/paper-notes.md, item 6): what "phi1 = 0.8, phi2 = 1.5, phi3 = 0.3" are (the initial
estimates phi_hat(0), or the diagonal of Gamma, then with some other phi_hat(0)); Gamma otherwise;
the reference's initial pose; d_hat(0) (Figure 4 suggests 0.2); friction, disturbance and the
bound N (Figure 6's torques decay to zero: none). Each is an option here; the defaults are the
reading most faithful to the text (docs/paper-reproduction.md explains why), not the one that best
matches the paper's headline numbers.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from controller_service.law import AdaptiveConfig, AdaptiveGains, KnownOffsetConfig, RobotGeometry
from controller_service.law.params import IDENTITY3, DHatLaw, Matrix3
from controller_service.law.presets import CONTROLLER_PRESETS, controller_preset
from fmu_plant.model import PlantParams, PlantState
from robot_sim.metrics import PAPER_THRESHOLD, posture_error_norm, tracking_metrics, velocity_error_norm
from robot_sim.plots import plot_trajectory
from robot_sim.run_limits import MAX_DURATION_S, MAX_STEPS, MIN_PERIOD_S, check_out_dir, check_timing
from robot_sim.scenario import Scenario
from robot_sim.simulation import Trace, simulate

PAPER_PLANT = PlantParams(m_kg=20.0, I_kgm2=5.0, d_m=0.25, R_m=0.75, r_m=0.15)
PAPER_POSTURE0 = (0.1, -0.1, 0.1)
PAPER_VELOCITY0 = (10.0, 10.0)
PRINTED_PHI = (0.8, 1.5, 0.3)
PAPER_CLAIMS = {
    "posture_settling_s": {"adaptive": 5.0, "known-offset": 10.0},
    "velocity_settling_s": {"adaptive": 5.0, "known-offset": 12.0},
}
CONTROLLERS = ("adaptive", "known-offset")
LABELS = {"adaptive": "proposed (d unknown)", "known-offset": "ref. [18] (d known)"}

PhiHat0Reading = Literal["printed", "true", "zero"]
GammaReading = Literal["identity", "printed"]
ReferenceStart = Literal["origin", "robot", "error-coordinates", "centered"]


@dataclass(frozen=True)
class Reading:
    """One reading of the open points of Section 4.

    ``phi_hat0``: phi_hat(0) is the printed (0.8, 1.5, 0.3), the true (m, I, m d^2), or zero.
    ``gamma``: Gamma is the identity, or diag(0.8, 1.5, 0.3) (the printed values).
    ``controller_preset``: "paper" (the printed gains k1 = 2, k2 = 0.5, k3 = 2, k4 = 0.5, a = 1) or
    another ``controller_service.law.presets`` name, whose gains, Gamma, robust term and projection
    replace the printed ones (``gamma`` is then ignored, and phi_hat(0) is clipped into the
    preset's projection box, if any).
    ``reference_start``: the pose of the reference's mass center at t = 0 is the origin with
    heading 0 ("origin"; the robot's printed posture is then its offset), the robot's own pose
    ("robot": zero initial posture error), the pose that makes the paper's errors (8) equal the
    printed posture ("error-coordinates"), or such that the reference circle of C is centered on
    the origin, heading 0 ("centered": Z1r, Z2r constant).
    """

    phi_hat0: PhiHat0Reading = "printed"
    gamma: GammaReading = "identity"
    reference_start: ReferenceStart = "origin"
    d_hat0_m: float = 0.2
    d_hat_law: DHatLaw = "derived"
    controller_preset: str = "paper"

    def label(self) -> str:
        gains = "" if self.controller_preset == "paper" else f"gains={self.controller_preset} preset, "
        return (
            f"{gains}phi_hat(0)={self.phi_hat0}, Gamma={self.gamma}, reference start={self.reference_start}, "
            f"d_hat(0)={self.d_hat0_m:g}, (29) {self.d_hat_law}"
        )


DEFAULT_READING = Reading()


def reference_pose0(
    start: ReferenceStart, plant: PlantParams, v_r: float = 10.0, w_r: float = 10.0
) -> tuple[float, float, float]:
    """The reference's initial pose of M_r for a reading of the reference start."""
    x, y, th = PAPER_POSTURE0
    if start == "origin":
        return (0.0, 0.0, 0.0)
    if start == "robot":
        return (x, y, th)
    if start == "error-coordinates":
        # (e1, e2, e3)(0) = the printed posture: theta_r(0) = theta(0) - e3 = 0, hence
        # (x_r, y_r) = (Z1r, Z2r) = (Z1 - e1, Z2 - e2).
        e1, e2, e3 = PAPER_POSTURE0
        z1 = x * math.cos(th) + y * math.sin(th)
        z2 = -x * math.sin(th) + y * math.cos(th)
        return (z1 - e1, z2 - e2, th - e3)
    # Centered: C_r(0) = (0, -rho) heading 0, so M_r(0) = (d, -rho) with rho = v_r / w_r.
    return (plant.d_m, -v_r / w_r, 0.0)


def diagonal(d: tuple[float, float, float]) -> Matrix3:
    """The 3x3 matrix diag(d)."""
    return ((d[0], 0.0, 0.0), (0.0, d[1], 0.0), (0.0, 0.0, d[2]))


def reading_law(reading: Reading, plant: PlantParams) -> AdaptiveConfig:
    """The proposed law's config under ``reading`` (the paper's gains, geometry of the plant; no
    projection: the paper's law, and some readings start outside physical plausibility)."""
    phi_true = (plant.m_kg, plant.I_kgm2, plant.m_kg * plant.d_m**2)
    phi_hat0 = {"printed": PRINTED_PHI, "true": phi_true, "zero": (0.0, 0.0, 0.0)}[reading.phi_hat0]
    gamma = IDENTITY3 if reading.gamma == "identity" else diagonal(PRINTED_PHI)
    if reading.controller_preset != "paper":
        preset = controller_preset(reading.controller_preset)
        box = preset.projection
        if box is not None:
            phi_hat0 = tuple(min(max(x, lo), hi) for x, lo, hi in zip(phi_hat0, box.phi_min, box.phi_max))  # type: ignore[assignment]
        return replace(
            preset,
            geometry=RobotGeometry(r_m=plant.r_m, R_m=plant.R_m),
            d_hat0_m=reading.d_hat0_m,
            phi_hat0=phi_hat0,
            d_hat_law=reading.d_hat_law,
        )
    return AdaptiveConfig(
        geometry=RobotGeometry(r_m=plant.r_m, R_m=plant.R_m),
        gains=AdaptiveGains(k1=2.0, k2=0.5, k3=2.0, k4=0.5, a=1.0, gamma=gamma),
        d_hat0_m=reading.d_hat0_m,
        phi_hat0=phi_hat0,
        d_hat_law=reading.d_hat_law,
        projection=None,
    )


def reading_scenario(reading: Reading, controller: str, period_s: float, duration_s: float) -> Scenario:
    """Section 4 under ``reading`` for ``controller`` ("adaptive" or "known-offset")."""
    plant = PAPER_PLANT
    law = reading_law(reading, plant)
    config = law if controller == "adaptive" else KnownOffsetConfig(law=law, d_m=plant.d_m)
    return Scenario(
        name="paper-circle",
        plant=plant,
        initial_state=PlantState(*PAPER_POSTURE0, *PAPER_VELOCITY0),
        reference="paper-circle",
        reference_pose0=reference_pose0(reading.reference_start, plant),
        controller=controller,
        controller_config=config,
        control_period_s=period_s,
        duration_s=duration_s,
    )


def sweep_readings(default: Reading) -> list[Reading]:
    """The readings explored: phi x reference start (full factorial over the starts with a nonzero
    initial error), the start at the robot's pose (zero initial error: nothing moves, whatever phi),
    then (29) as printed and d_hat(0) = d."""
    phi_readings: list[tuple[PhiHat0Reading, GammaReading]] = [("printed", "identity"), ("true", "printed"), ("zero", "printed")]
    starts: list[ReferenceStart] = ["origin", "error-coordinates", "centered"]
    readings = [replace(default, phi_hat0=p, gamma=g, reference_start=s) for p, g in phi_readings for s in starts]
    readings.append(replace(default, reference_start="robot"))
    readings.append(replace(default, d_hat_law="printed" if default.d_hat_law == "derived" else "derived"))
    readings.append(replace(default, d_hat0_m=PAPER_PLANT.d_m))
    unique: list[Reading] = []
    for r in readings:
        if r not in unique:
            unique.append(r)
    return unique


def run_reading(reading: Reading, period_s: float, duration_s: float) -> dict[str, tuple[Scenario, Trace]]:
    """Both controllers under one reading."""
    out = {}
    for kind in CONTROLLERS:
        scenario = reading_scenario(reading, kind, period_s, duration_s)
        out[kind] = (scenario, simulate(scenario))
    return out


def assumptions(reading: Reading, scenario: Scenario) -> dict[str, Any]:
    """Every value the paper leaves open, as used (enough to rerun this reading)."""
    law = scenario.resolved_controller_config()
    law = law.law if isinstance(law, KnownOffsetConfig) else law
    if not isinstance(law, AdaptiveConfig):
        raise ValueError(f"controller = {scenario.controller!r} is out of range (allowed: {', '.join(CONTROLLERS)})")
    return {
        "reading": asdict(reading),
        "phi_hat0": list(law.phi_hat0),
        "gamma": [list(row) for row in law.gains.gamma],
        "d_hat0_m": law.d_hat0_m,
        "d_hat_law": law.d_hat_law,
        "reference_pose0": list(scenario.reference_pose0 or (0.0, 0.0, 0.0)),
        "reference_offset_d_m": scenario.plant.d_m,
        "robust_bound_N": [law.robust.N_force_N, law.robust.N_moment_Nm],
        "friction": {"viscous_Nms": scenario.plant.viscous_Nms, "coulomb_Nm": scenario.plant.coulomb_Nm},
        "disturbance": "none",
        "torque_saturation": "none",
        "projection": "off" if law.projection is None else asdict(law.projection),
        "v_c_dot_w_c_dot": "analytic, certainty equivalence (d -> d_hat in e2' of (10))",
        "adaptation": "explicit Euler at the control period (torque with current estimates, then update)",
        "control": f"zero-order hold at {scenario.control_period_s:g} s (the paper's control is continuous)",
        "plant_integration": f"RK4, step <= {scenario.plant.max_step_s:g} s",
        "initial_state": asdict(scenario.initial_state),
    }


def _metric_cells(m: dict[str, Any]) -> tuple[str, str]:
    def fmt(x: float | None) -> str:
        return "never" if x is None else f"{x:.2f} s"

    return fmt(m["posture_settling_s"]), fmt(m["velocity_settling_s"])


def readings_table(rows: Sequence[dict[str, Any]], duration_s: float) -> str:
    """Markdown table of the sweep (settling times below 0.01 of both controllers)."""
    lines = [
        "| phi_hat(0) | Gamma | reference start | d_hat(0) [m] | (29) | posture < 0.01: proposed | [18] "
        "| velocity < 0.01: proposed | [18] | final d_hat [m] | peak torque proposed [N m] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        r = row["reading"]
        pa, va = _metric_cells(row["adaptive"])
        pk, vk = _metric_cells(row["known-offset"])
        peak = max(row["adaptive"]["peak_tau_right_Nm"], row["adaptive"]["peak_tau_left_Nm"])
        mark = " (default)" if row.get("default") else ""
        lines.append(
            f"| {r['phi_hat0']}{mark} | {r['gamma']} | {r['reference_start']} | {r['d_hat0_m']:g} | {r['d_hat_law']} | "
            f"{pa} | {pk} | {va} | {vk} | {row['adaptive']['final_d_hat_m']:.4f} | {peak:.3g} |"
        )
    lines.append("")
    lines.append(
        f'Paper: posture 5 s (proposed) vs 10 s ([18]); velocity 5 s vs 12 s. "never" = still >= 0.01 at {duration_s:g} s.'
    )
    return "\n".join(lines) + "\n"


def _plot_figures(out: Path, runs: dict[str, tuple[Scenario, Trace]], reading: Reading) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    proposed = runs["adaptive"][1]
    ref18 = runs["known-offset"][1]
    step = max(1, len(proposed.t_s) // 20000)  # plot at most ~20k points per curve
    written: list[Path] = []
    subtitle = reading.label()

    def save(fig: Any, name: str, title: str) -> None:
        fig.suptitle(title, fontsize=10)
        fig.text(0.5, 0.005, subtitle, ha="center", fontsize=7, color="0.4")
        fig.tight_layout(rect=(0, 0.03, 1, 1))
        path = out / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    def series(ax: Any, trace: Trace, columns: Sequence[tuple[np.ndarray, str]], ylabel: str) -> None:
        t = trace.t_s[::step]
        for values, label in columns:
            ax.plot(t, values[::step], label=label, lw=0.9)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)

    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    plot_trajectory(ax, proposed)
    save(fig, "fig2_trajectory.png", "Fig. 2: tracking the circle (proposed controller)")

    for trace, number, who in ((proposed, 3, "proposed"), (ref18, 8, "ref. [18]")):
        fig, ax = plt.subplots(figsize=(7, 4))
        series(ax, trace, [(trace.e1, "e1 [m]"), (trace.e2, "e2 [m]"), (trace.e3, "e3 [rad]")], "posture error")
        save(fig, f"fig{number}_posture_errors{'' if number == 3 else '_ref18'}.png", f"Fig. {number}: posture errors, {who}")
    for trace, number, who in ((proposed, 5, "proposed"), (ref18, 9, "ref. [18]")):
        fig, ax = plt.subplots(figsize=(7, 4))
        series(ax, trace, [(trace.eta1, "eta1 [m/s]"), (trace.eta2, "eta2 [rad/s]")], "velocity error")
        save(fig, f"fig{number}_velocity_errors{'' if number == 5 else '_ref18'}.png", f"Fig. {number}: velocity errors, {who}")

    fig, ax = plt.subplots(figsize=(7, 4))
    series(ax, proposed, [(proposed.d_hat, "d_hat [m]")], "estimate of d [m]")
    ax.axhline(runs["adaptive"][0].plant.d_m, color="k", ls=":", lw=0.8, label="true d")
    ax.legend(fontsize=8)
    save(fig, "fig4_d_hat.png", "Fig. 4: the estimate of d")

    fig, ax = plt.subplots(figsize=(7, 4))
    series(
        ax, proposed, [(proposed.tau_right_Nm, "tau1 (right) [N m]"), (proposed.tau_left_Nm, "tau2 (left) [N m]")], "torque [N m]"
    )
    save(fig, "fig6_torques.png", "Fig. 6: wheel torques, proposed")

    fig, ax = plt.subplots(figsize=(7, 4))
    series(ax, proposed, [(proposed.phi_hat[:, i], f"phi{i + 1}_hat") for i in range(3)], "estimate")
    save(fig, "fig7_phi_hat.png", "Fig. 7: estimated parameters phi1, phi2, phi3")

    for number, norm, what in (
        (10, posture_error_norm, "posture error ||(e1, e2, e3)||"),
        (11, velocity_error_norm, "velocity error ||eta||"),
    ):
        fig, ax = plt.subplots(figsize=(7, 4))
        for trace, kind in ((proposed, "adaptive"), (ref18, "known-offset")):
            ax.semilogy(trace.t_s[::step], np.maximum(norm(trace)[::step], 1e-12), lw=0.9, label=LABELS[kind])
        ax.axhline(PAPER_THRESHOLD, color="k", ls=":", lw=0.8, label="0.01")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(what)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        save(
            fig,
            f"fig{number}_{'posture' if number == 10 else 'velocity'}_comparison.png",
            f"Fig. {number}: {what}, proposed vs ref. [18]",
        )
    return written


def reproduce(out: Path, reading: Reading, period_s: float, duration_s: float, sweep: bool) -> dict[str, Any]:
    """Run the reproduction; write figures, metrics.json and (with the sweep) readings.md into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    runs = run_reading(reading, period_s, duration_s)
    report: dict[str, Any] = {
        "paper": "Hu & Wang (2011), Section 4",
        "paper_claims": PAPER_CLAIMS,
        "threshold": PAPER_THRESHOLD,
        "assumptions": assumptions(reading, runs["adaptive"][0]),
        "controllers": {
            kind: {"metrics": tracking_metrics(trace), "scenario": scenario.to_dict()} for kind, (scenario, trace) in runs.items()
        },
    }
    figures = _plot_figures(out, runs, reading)
    report["figures"] = [p.name for p in figures]
    if sweep:
        rows = []
        for r in sweep_readings(reading):
            metrics = (
                {kind: report["controllers"][kind]["metrics"] for kind in CONTROLLERS}
                if r == reading
                else {kind: tracking_metrics(trace) for kind, (_, trace) in run_reading(r, period_s, duration_s).items()}
            )
            rows.append({"reading": asdict(r), "default": r == reading, **metrics})
        report["readings"] = rows
        (out / "readings.md").write_text(readings_table(rows, duration_s))
    report["wall_time_s"] = round(time.perf_counter() - t0, 1)
    (out / "metrics.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


def _run(args: argparse.Namespace) -> int:
    # Refused before any simulation (ValidationError naming the option, exit 2 in robot_sim.cli).
    period_s, duration_s = check_timing("--period-s", args.period_s, "--duration-s", args.duration_s)
    out = check_out_dir("--out", args.out)
    reading = Reading(
        phi_hat0=args.phi_hat0,
        gamma=args.gamma,
        reference_start=args.reference_start,
        d_hat0_m=args.d_hat0,
        d_hat_law=args.d_hat_law,
        controller_preset=args.controller_preset,
    )
    report = reproduce(out, reading, period_s, duration_s, sweep=not args.no_sweep)
    print(f"reading: {reading.label()}")
    print("| controller | posture < 0.01 after | paper | velocity < 0.01 after | paper |")
    print("|---|---|---|---|---|")
    for kind in CONTROLLERS:
        m = report["controllers"][kind]["metrics"]
        p, v = _metric_cells(m)
        print(
            f"| {LABELS[kind]} | {p} | {PAPER_CLAIMS['posture_settling_s'][kind]:g} s | {v} | "
            f"{PAPER_CLAIMS['velocity_settling_s'][kind]:g} s |"
        )
    print(f"wrote {len(report['figures'])} figures and metrics.json to {args.out} in {report['wall_time_s']} s")
    return 0


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is out of range: allowed finite")
    return value


def _positive_float(text: str) -> float:
    value = _finite_float(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} is out of range: allowed finite > 0")
    return value


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    """Register ``paper`` on the ``robot-sim`` command line."""
    p = subparsers.add_parser(
        "paper",
        help="reproduce the paper's Section 4 (figures + metrics.json)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", required=True, help="output directory (created; an existing file is refused)")
    p.add_argument(
        "--duration-s",
        type=_positive_float,
        default=100.0,
        help=f"simulated time [s] (paper's figures: 100; allowed: one period to {MAX_DURATION_S:g} s)",
    )
    p.add_argument(
        "--period-s",
        type=_positive_float,
        default=1e-3,
        help=f"control period, zero-order hold [s] (allowed: {MIN_PERIOD_S:g} s to the duration, at most {MAX_STEPS} periods)",
    )
    p.add_argument(
        "--phi-hat0",
        choices=["printed", "true", "zero"],
        default=DEFAULT_READING.phi_hat0,
        help="phi_hat(0): the printed (0.8, 1.5, 0.3), the true (m, I, m d^2), or zero",
    )
    p.add_argument(
        "--gamma",
        choices=["identity", "printed"],
        default=DEFAULT_READING.gamma,
        help="Gamma: identity, or diag of the printed (0.8, 1.5, 0.3)",
    )
    p.add_argument(
        "--reference-start",
        choices=["origin", "robot", "error-coordinates", "centered"],
        default=DEFAULT_READING.reference_start,
        help="reference's initial pose (see Reading)",
    )
    p.add_argument("--d-hat0", type=_finite_float, default=DEFAULT_READING.d_hat0_m, help="d_hat(0) [m]")
    p.add_argument(
        "--d-hat-law",
        choices=["derived", "printed"],
        default=DEFAULT_READING.d_hat_law,
        help="(29) as derived (docs/paper-notes.md, item 1) or as printed",
    )
    p.add_argument(
        "--controller-preset",
        choices=sorted(CONTROLLER_PRESETS),
        default=DEFAULT_READING.controller_preset,
        help="gains of both controllers: 'paper' (the printed ones) or a named preset, e.g. 'tuned'",
    )
    p.add_argument("--no-sweep", action="store_true", help="skip the sweep over the readings")
    p.set_defaults(func=_run)
    return p
