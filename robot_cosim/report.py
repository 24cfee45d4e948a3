"""What a co-simulation run leaves behind: metrics.json and the plot, as the HIL rig's (robot_sim metrics)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from robot_cosim.master import CosimRun
from robot_sim.metrics import tracking_metrics
from robot_sim.plots import plot_error_norms, plot_trajectory

METRICS_FILE = "metrics.json"
PLOT_FILE = "cosim.png"


def run_metrics(run: CosimRun, ssp_path: Path) -> dict[str, Any]:
    """Tracking metrics of the run (``robot_sim.metrics``, as the reproduction and the HIL rig) and its timing.

    ``loop_delay_steps`` is the number of communication steps between a control instant and the
    plant applying its torque: 1 under libcosim's Jacobi algorithm, 0 under the Gauss-Seidel fmpy loop.
    ``real_time_factor`` is simulated time over the wall time of the stepping loop.
    """
    return {
        "ssp": str(ssp_path),
        "master": run.master,
        "controller": run.trace.controller,
        "control_period_s": float(run.trace.t_s[1] - run.trace.t_s[0]) if len(run.trace.t_s) > 1 else None,
        "step_size_s": run.step_size_s,
        "loop_delay_steps": 1 if run.master == "libcosim" else 0,
        "control_instants": len(run.trace.t_s),
        "simulated_s": run.simulated_s,
        "wall_s": run.wall_s,
        "loop_wall_s": run.loop_wall_s,
        "real_time_factor": run.real_time_factor,
        "tracking": tracking_metrics(run.trace),
    }


def plot(run: CosimRun, path: Path, title: str) -> Path:
    """One figure: trajectory against the reference, posture and velocity errors, torques, d_hat."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = run.trace
    fig, ax = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    plot_trajectory(ax[0, 0], tr)
    ax[0, 0].set_title("Trajectory (as the paper's Fig. 2)")
    plot_error_norms(ax[0, 1], tr)
    a = ax[1, 0]
    a.plot(tr.t_s, tr.tau_right_Nm, lw=1, label=r"$\tau_R$")
    a.plot(tr.t_s, tr.tau_left_Nm, lw=1, label=r"$\tau_L$")
    a.set(xlabel="t [s]", ylabel="torque [N m]", title="Controller torques")
    a.legend(loc="upper right")
    a = ax[1, 1]
    a.plot(tr.t_s, tr.d_hat, lw=1.2, label=r"$\hat d$")
    a.set(xlabel="t [s]", ylabel="[m]", title=r"Offset estimate $\hat d$ (29)")
    a.legend(loc="lower right")
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_outputs(run: CosimRun, ssp_path: Path, out_dir: Path, plots: bool = True) -> dict[str, Any]:
    """Write metrics.json (and the plot) into ``out_dir`` (created); return the metrics."""
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = run_metrics(run, ssp_path)
    (out_dir / METRICS_FILE).write_text(json.dumps(metrics, indent=2, allow_nan=False, default=_json_default) + "\n")
    if plots:
        title = f"Co-simulation of {Path(ssp_path).name}: {run.master}, {run.trace.controller}, step {run.step_size_s:g} s"
        plot(run, out_dir / PLOT_FILE, title)
    return metrics


def _json_default(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise TypeError(f"{value!r} is not JSON serialisable")


def summary(metrics: dict[str, Any], out_dir: Path, plots: bool = True) -> str:
    """A few lines for the terminal."""
    tr = metrics["tracking"]

    def fmt(value: float | None, unit: str = "") -> str:
        return "not reached" if value is None else f"{value:.4g}{unit}"

    files = [METRICS_FILE, *([PLOT_FILE] if plots else [])]
    return "\n".join(
        [
            f"co-simulation ({metrics['master']}, {metrics['controller']}): {metrics['control_instants']} control instants, "
            f"{metrics['simulated_s']:g} s simulated in {metrics['loop_wall_s']:.2f} s "
            f"(real-time factor {metrics['real_time_factor']:.1f}x; loop delay {metrics['loop_delay_steps']} step)",
            f"  posture error ||e||:   below {tr['threshold']:g} from {fmt(tr['posture_settling_s'], ' s')}, "
            f"final {fmt(tr['final_posture_error'])}, IAE {fmt(tr['iae_posture'])}",
            f"  velocity error ||eta||: below {tr['threshold']:g} from {fmt(tr['velocity_settling_s'], ' s')}, "
            f"final {fmt(tr['final_velocity_error'])}",
            f"  peak torques: right {tr['peak_tau_right_Nm']:.4g} N.m, left {tr['peak_tau_left_Nm']:.4g} N.m; "
            f"final d_hat {tr['final_d_hat_m']:.4g} m",
            f"  wrote {', '.join(str(out_dir / f) for f in files)}",
        ]
    )
