"""What a HIL run leaves behind: metrics.json, the plot, and a printed summary."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from can_protocol import DriveFault
from robot_hil.frame_log import FRAME_LOG
from robot_hil.result import RigResult
from robot_sim.metrics import (
    posture_error_norm,
    tracking_metrics,
    velocity_error_norm,
)
from robot_sim.plots import plot_trajectory

METRICS_FILE = "metrics.json"
PLOT_FILE = "hil.png"


def _percentile_us(values: np.ndarray, q: float) -> float | None:
    return float(np.percentile(values, q) * 1e6) if values.size else None


def rig_metrics(result: RigResult) -> dict[str, Any]:
    """Tracking metrics (robot_sim.metrics, as in the reproduction) and the rig's own counters.

    ``loop_latency_us`` is the wall time from an encoder frame sent by the drive to the torque
    frame that answers it (bus, service and law), over the cycles that got an answer.
    ``real_time_factor`` is simulated time over the wall time of the drive's cycles (the closed
    loop; ``wall_s`` is the whole run with start-up).
    """
    cfg = result.config
    sc = cfg.scenario
    drive = result.drive
    flags = drive.column("fault_flags").astype(int)
    latency = drive.column("latency_s")
    answered = latency[np.isfinite(latency)]
    simulated_s = len(drive.rows) * sc.control_period_s
    return {
        "scenario": sc.name,
        "controller": sc.controller,
        "clock": cfg.clock,
        "bus": {"interface": cfg.interface, "channel": cfg.channel},
        "control_period_s": sc.control_period_s,
        "cycles": len(drive.rows),
        "simulated_s": simulated_s,
        "wall_s": result.wall_s,
        "loop_wall_s": drive.wall_s,
        "real_time_factor": simulated_s / drive.wall_s if drive.wall_s > 0 else math.inf,
        "tracking": tracking_metrics(result.controller),
        "law_updates": len(result.controller.t_s),
        "frames_by_type": dict(sorted(result.frames_by_type.items())),
        "rejected": {"by_drive": dict(drive.rejected), "by_service": dict(result.service_rejected)},
        "service_transitions": result.service_transitions,
        "drive": {
            "frames_sent": dict(drive.frames_sent),
            "frames_lost": dict(drive.frames_lost),  # fault injection, or a failed send
            "watchdog_cycles": int(np.count_nonzero(flags & DriveFault.CMD_TIMEOUT)),
            "torque_limited_cycles": int(np.count_nonzero(flags & DriveFault.TORQUE_LIMITED)),
            "realtime_overruns": drive.overruns,
            "fault_injection": {
                "loss_probability": cfg.drive.loss_probability,
                "delay_periods": cfg.drive.delay_periods,
                "encoder_cpr": cfg.drive.encoder_cpr,
                "speed_noise_std_radps": cfg.drive.speed_noise_std_radps,
                "seed": cfg.drive.seed,
                "fault_at_s": cfg.drive.fault_at_s if math.isfinite(cfg.drive.fault_at_s) else None,
            },
        },
        "loop_latency_us": {
            "p50": _percentile_us(answered, 50),
            "p99": _percentile_us(answered, 99),
            "answered_cycles": int(answered.size),
        },
        **result.extra,
    }


def plot(result: RigResult, path: Path) -> Path:
    """One figure of the run: trajectory against the reference (first laps and last lap, from the
    controller's measurements: the pose frames), posture and velocity errors, torques, d_hat."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    drive, ctrl = result.drive, result.controller
    t = drive.column("t_s")
    fig, ax = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    plot_trajectory(ax[0, 0], ctrl, robot="robot (M) as measured")
    ax[0, 0].set_title("Trajectory (as the paper's Fig. 2)")
    a = ax[0, 1]
    tiny = 1e-9  # keeps exact zeros on the log axis
    # The velocity error carries the protocol's quantization as a band; the posture error is drawn over it.
    a.semilogy(ctrl.t_s, velocity_error_norm(ctrl) + tiny, lw=1, alpha=0.6, color="C1", label=r"velocity $\|\eta\|$ (17)")
    a.semilogy(ctrl.t_s, posture_error_norm(ctrl) + tiny, lw=1.5, color="C0", label=r"posture $\|(e_1, e_2, e_3)\|$ (8)")
    a.axhline(0.01, color="k", ls=":", lw=1, label="0.01")
    a.set(xlabel="t [s] (controller's reference time)", ylabel="error norm", title="Tracking errors")
    a.legend(loc="upper right")
    a = ax[1, 0]
    a.plot(t, drive.column("tau_right_Nm"), lw=1, label=r"$\tau_R$")
    a.plot(t, drive.column("tau_left_Nm"), lw=1, label=r"$\tau_L$")
    a.set(xlabel="t [s]", ylabel="torque [N m]", title="Torques applied by the drives")
    a.legend(loc="upper right")
    a = ax[1, 1]
    a.plot(ctrl.t_s, ctrl.d_hat, lw=1.2, label=r"$\hat d$")
    a.axhline(result.config.scenario.plant.d_m, color="k", ls="--", lw=1, label="true d")
    a.set(xlabel="t [s]", ylabel="[m]", title=r"Offset estimate $\hat d$ (29)")
    a.legend(loc="lower right")
    cfg = result.config
    fig.suptitle(
        f"HIL: {cfg.scenario.name}, {cfg.scenario.controller}, {cfg.clock} clock, "
        f"{cfg.interface} bus, {1.0 / cfg.scenario.control_period_s:g} Hz"
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_outputs(result: RigResult, out_dir: Path, plots: bool = True) -> dict[str, Any]:
    """Write metrics.json (and the plot) into ``out_dir``; return the metrics."""
    metrics = rig_metrics(result)
    (out_dir / METRICS_FILE).write_text(json.dumps(metrics, indent=2, allow_nan=False, default=_json_default) + "\n")
    if plots:
        plot(result, out_dir / PLOT_FILE)
    return metrics


def _json_default(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise TypeError(f"{value!r} is not JSON serialisable")


def _fmt(value: float | None, unit: str = "", digits: int = 4) -> str:
    return "not reached" if value is None else f"{value:.{digits}g}{unit}"


def summary(metrics: dict[str, Any], out_dir: Path, plots: bool = True) -> str:
    """A few lines for the terminal."""
    tr = metrics["tracking"]
    lat = metrics["loop_latency_us"]
    rejected = {
        **{f"drive {k}": v for k, v in metrics["rejected"]["by_drive"].items()},
        **{f"service {k}": v for k, v in metrics["rejected"]["by_service"].items()},
    }
    files = [FRAME_LOG, METRICS_FILE, *([PLOT_FILE] if plots else [])]
    return "\n".join(
        [
            f"HIL {metrics['scenario']} ({metrics['controller']}), {metrics['clock']} clock, {metrics['bus']['interface']} bus: "
            f"{metrics['cycles']} cycles at {1.0 / metrics['control_period_s']:g} Hz, {metrics['simulated_s']:g} s simulated "
            f"in {metrics['loop_wall_s']:.2f} s (real-time factor {metrics['real_time_factor']:.1f}x)",
            f"  posture error ||e||:   below {tr['threshold']:g} from {_fmt(tr['posture_settling_s'], ' s')}, "
            f"final {_fmt(tr['final_posture_error'])}, IAE {_fmt(tr['iae_posture'])}",
            f"  velocity error ||eta||: below {tr['threshold']:g} from {_fmt(tr['velocity_settling_s'], ' s')}, "
            f"final {_fmt(tr['final_velocity_error'])}",
            f"  peak torques: right {tr['peak_tau_right_Nm']:.4g} N.m, left {tr['peak_tau_left_Nm']:.4g} N.m; "
            f"final d_hat {tr['final_d_hat_m']:.4g} m",
            "  frames: "
            + ", ".join(f"{k} {v}" for k, v in metrics["frames_by_type"].items())
            + "; rejected: "
            + (", ".join(f"{k} {v}" for k, v in rejected.items()) or "none"),
            f"  loop latency (encoder frame -> torque frame): p50 {_fmt(lat['p50'], ' us', 3)}, "
            f"p99 {_fmt(lat['p99'], ' us', 3)}; "
            f"watchdog cycles {metrics['drive']['watchdog_cycles']}",
            f"  wrote {', '.join(str(out_dir / f) for f in files)}",
        ]
    )
