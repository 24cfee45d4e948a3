"""What a HIL run leaves behind: metrics.json, the plot, and a printed summary."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from can_protocol import DriveFault
from robot_hil.bus_load import bus_load_report
from robot_hil.config import RigConfig
from robot_hil.drive_emulator import TRACE_COLUMNS, DriveTrace
from robot_hil.frame_log import FRAME_LOG
from robot_hil.plant_thread import cpus_available
from robot_hil.result import RigResult
from robot_sim.memory import rss_mb
from robot_sim.metrics import (
    tracking_metrics,
)
from robot_sim.plot_process import PlotProcess
from robot_sim.plots import plot_error_norms, plot_trajectory
from robot_sim.simulation import Trace, TraceTable
from robot_sim.table import chunks, decimated, search_sorted

METRICS_FILE = "metrics.json"
PLOT_FILE = "hil.png"


PLOT_POINTS = 20_000
"""At most this many points per curve (longer runs are drawn at a stride)."""
_LATENCY_BINS_PER_DECADE = 200
"""Loop-latency histogram resolution: 200 log bins per decade, quantiles to about 1.2 %."""


def drive_counts(drive: DriveTrace) -> dict[str, Any]:
    """Watchdog and torque-limit cycles, and the loop latency p50/p99 [us] of the answered cycles,
    from the drive's rows read in pieces (latency quantiles from a log histogram, to about 1 %)."""
    flags_at, latency_at = TRACE_COLUMNS.index("fault_flags"), TRACE_COLUMNS.index("latency_s")
    watchdog = limited = answered = 0
    edges = np.logspace(-8, 2, 10 * _LATENCY_BINS_PER_DECADE + 1)  # 10 ns .. 100 s
    counts = np.zeros(edges.size + 1, dtype=np.int64)
    for _, rows in chunks(drive.table):
        flags = rows[:, flags_at].astype(int)
        watchdog += int(np.count_nonzero(flags & DriveFault.CMD_TIMEOUT))
        limited += int(np.count_nonzero(flags & DriveFault.TORQUE_LIMITED))
        latency = rows[:, latency_at]
        latency = latency[np.isfinite(latency)]
        answered += latency.size
        counts += np.bincount(np.searchsorted(edges, latency), minlength=counts.size)

    def quantile_us(q: float) -> float | None:
        if answered == 0:
            return None
        k = int(np.searchsorted(np.cumsum(counts), math.ceil(q * answered)))
        k = min(max(k, 1), edges.size - 1)
        return float(math.sqrt(edges[k - 1] * edges[k]) * 1e6)  # the bin's geometric center

    return {
        "watchdog_cycles": watchdog,
        "torque_limited_cycles": limited,
        "loop_latency_us": {"p50": quantile_us(0.50), "p99": quantile_us(0.99), "answered_cycles": answered},
    }


def rig_metrics(result: RigResult) -> dict[str, Any]:
    """Tracking metrics (robot_sim.metrics, as in the reproduction) and the rig's own counters.

    ``loop_latency_us`` is the wall time from an encoder frame sent by the drive to the torque
    frame that answers it (bus, service and law), over the cycles that got an answer.
    ``real_time_factor`` is simulated time over the wall time of the drive's cycles (the closed
    loop; ``wall_s`` is the whole run with start-up). ``bus_load`` is the CAN bus load of the
    frames on the bus (``robot_hil.bus_load``). Every value is computed from the streamed traces
    in pieces: the memory does not grow with the run's length.
    """
    cfg = result.config
    sc = cfg.scenario
    drive = result.drive
    counts = drive_counts(drive)
    simulated_s = len(drive) * sc.control_period_s
    return {
        "scenario": sc.name,
        "controller": sc.controller,
        "clock": cfg.clock,
        "plant_thread": cfg.plant_thread,
        "plant_steps_in_drive_thread": result.drive.plant_steps_in_drive_thread,
        "bus": {"interface": cfg.interface, "channel": cfg.channel},
        "control_period_s": sc.control_period_s,
        "cycles": len(drive),
        "planned_cycles": cfg.n_cycles,
        "complete": len(drive) >= cfg.n_cycles,
        "simulated_s": simulated_s,
        "wall_s": result.wall_s,
        "loop_wall_s": drive.wall_s,
        "real_time_factor": simulated_s / drive.wall_s if drive.wall_s > 0 else math.inf,
        "tracking": tracking_metrics(result.controller),
        "law_updates": len(result.controller),
        "frames_by_type": dict(sorted(result.frames_by_type.items())),
        "bus_load": bus_load_report(cfg, result.frames_by_type, simulated_s),
        "rejected": {"by_drive": dict(drive.rejected), "by_service": dict(result.service_rejected)},
        "service_transitions": result.service_transitions,
        "drive": {
            "frames_sent": dict(drive.frames_sent),
            "frames_lost": dict(drive.frames_lost),  # fault injection, or a failed send
            "watchdog_cycles": counts["watchdog_cycles"],
            "torque_limited_cycles": counts["torque_limited_cycles"],
            "realtime_overruns": drive.overruns,
            "realtime_caught_up": drive.caught_up,  # cycles stepped unpublished after a drive-process stall
            "fault_injection": {
                "loss_probability": cfg.drive.loss_probability,
                "delay_periods": cfg.drive.delay_periods,
                "encoder_cpr": cfg.drive.encoder_cpr,
                "speed_noise_std_radps": cfg.drive.speed_noise_std_radps,
                "seed": cfg.drive.seed,
                "fault_at_s": cfg.drive.fault_at_s if math.isfinite(cfg.drive.fault_at_s) else None,
            },
        },
        "loop_latency_us": counts["loop_latency_us"],
        **result.extra,
    }


def _excerpt(ctrl: TraceTable) -> Trace:
    """The rows ``plot_trajectory`` draws (first two laps and the last lap), at most PLOT_POINTS each."""
    table, n = ctrl.table, len(ctrl)
    first, last = ctrl.read(0, 1), ctrl.read(n - 1, n)
    w_r0, t0, t_end = float(first.w_r_radps[0]), float(first.t_s[0]), float(last.t_s[0])
    lap = 2.0 * math.pi / abs(w_r0) if w_r0 else t_end - t0
    head = search_sorted(table, "t_s", t0 + 2.0 * lap + 1e-9)
    tail = max(head, search_sorted(table, "t_s", t_end - lap - 1e-9))
    rows = np.concatenate([decimated(table, PLOT_POINTS, start=0, stop=head), decimated(table, PLOT_POINTS, start=tail)])
    return Trace.from_rows(ctrl.controller, rows)


@dataclass(frozen=True)
class HilFigure:
    """What the HIL figure draws, decimated to at most PLOT_POINTS per curve: small and picklable
    (drawn in the plot process, ``robot_sim.plot_process``)."""

    controller: Trace
    """The controller's view of the run (from its measurements: the pose frames)."""
    laps: Trace
    """The first two laps and the last lap of it (``_excerpt``)."""
    t_s: np.ndarray
    tau_right_Nm: np.ndarray
    tau_left_Nm: np.ndarray
    """The torques the drives applied, at their times [s]."""
    d_m: float
    """The plant's true offset d [m]."""
    title: str


def hil_figure(result: RigResult) -> HilFigure:
    """The figure's data from ``result``'s streamed traces."""
    cfg = result.config
    t, tau_r, tau_l = decimated(result.drive.table, PLOT_POINTS, ("t_s", "tau_right_Nm", "tau_left_Nm")).T
    return HilFigure(
        controller=Trace.from_rows(result.controller.controller, decimated(result.controller.table, PLOT_POINTS)),
        laps=_excerpt(result.controller),
        t_s=t,
        tau_right_Nm=tau_r,
        tau_left_Nm=tau_l,
        d_m=cfg.scenario.plant.d_m,
        title=(
            f"HIL: {cfg.scenario.name}, {cfg.scenario.controller}, {cfg.clock} clock, "
            f"{cfg.interface} bus, {1.0 / cfg.scenario.control_period_s:g} Hz"
        ),
    )


def draw(figure: HilFigure, path: Path) -> None:
    """One figure of the run into ``path`` (PNG): trajectory against the reference (first laps and
    last lap), posture and velocity errors, torques, d_hat."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 8))
    FigureCanvasAgg(fig)
    ax = fig.subplots(2, 2)
    # Fixed margins for this figure's size and labels: a layout engine measures every tick label's
    # extent in an extra draw, about half the plot's time (bench/bench_hil.py: outside the loop).
    fig.subplots_adjust(left=0.075, right=0.985, bottom=0.065, top=0.91, wspace=0.22, hspace=0.3)
    plot_trajectory(ax[0, 0], figure.laps, robot="robot (M) as measured")
    ax[0, 0].set_title("Trajectory (as the paper's Fig. 2)")
    # The velocity error carries the protocol's quantization as a band; the posture error is drawn over it.
    plot_error_norms(ax[0, 1], figure.controller, xlabel="t [s] (controller's reference time)")
    a = ax[1, 0]
    a.plot(figure.t_s, figure.tau_right_Nm, lw=1, label=r"$\tau_R$")
    a.plot(figure.t_s, figure.tau_left_Nm, lw=1, label=r"$\tau_L$")
    a.set(xlabel="t [s]", ylabel="torque [N m]", title="Torques applied by the drives")
    a.legend(loc="upper right")
    a = ax[1, 1]
    a.plot(figure.controller.t_s, figure.controller.d_hat, lw=1.2, label=r"$\hat d$")
    a.axhline(figure.d_m, color="k", ls="--", lw=1, label="true d")
    a.set(xlabel="t [s]", ylabel="[m]", title=r"Offset estimate $\hat d$ (29)")
    a.legend(loc="lower right")
    fig.suptitle(figure.title)
    for a in ax.flat:  # titles at a fixed place: placing them clear of the axes measures every tick label
        a.set_title(a.get_title(), y=1.0)
    fig.savefig(path, dpi=110)


def plot(result: RigResult, path: Path, plotter: PlotProcess | None = None) -> float | None:
    """Draw ``result``'s figure into ``path``: in ``plotter``'s process where one is given (then
    its peak RSS [MB] is returned, see ``PlotProcess.draw``), else here (None)."""
    figure = hil_figure(result)
    if plotter is None:
        draw(figure, path)
        return None
    return plotter.draw(draw, figure, path)


def plot_process(cfg: RigConfig, enabled: bool = True) -> PlotProcess:
    """A plot process for ``plot``, started now to load the plotting stack while ``cfg``'s run goes:
    in lockstep only (a real-time run's timing must not share the machine with the warm-up: it
    stalls the drive's cycles; a run's figure is a small part of a run in real time anyway) and
    where this process may use a second CPU (else it would take the run's)."""
    return PlotProcess(preload=(__name__,), enabled=enabled and cfg.clock == "lockstep" and cpus_available() >= 2)


def write_outputs(result: RigResult, out_dir: Path, plots: bool = True, plotter: PlotProcess | None = None) -> dict[str, Any]:
    """Write metrics.json (and the plot, in ``plotter``'s process where one is given) into ``out_dir``;
    return the metrics."""
    metrics = rig_metrics(result)
    helper_mb = plot(result, out_dir / PLOT_FILE, plotter) if plots else None
    peak_mb = rss_mb(peak=True)  # the run, its metrics and the plot where not drawn by the plot process
    metrics["peak_rss_mb"] = _finite_or_none(peak_mb)  # no /proc: unknown (JSON has no NaN)
    metrics["plot_process_peak_rss_mb"] = _finite_or_none(helper_mb)  # None: no plot process drew it
    (out_dir / METRICS_FILE).write_text(json.dumps(metrics, indent=2, allow_nan=False, default=_json_default) + "\n")
    return metrics


def _finite_or_none(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None


def _json_default(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise TypeError(f"{value!r} is not JSON serialisable")


def _fmt(value: float | None, unit: str = "", digits: int = 4) -> str:
    return "not reached" if value is None else f"{value:.{digits}g}{unit}"


def _bus_load_line(bus_load: dict[str, dict[str, float]]) -> str:
    parts = [
        f"{int(bps) / 1e6:g} Mbit/s {v['configured_worst_case']:.1%} worst case at the configured rates, "
        f"{v['frames_worst_case']:.1%} worst case ({v['frames_no_stuffing']:.1%} unstuffed) from the frames on the bus"
        for bps, v in bus_load.items()
    ]
    return "  bus load: " + "; ".join(parts)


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
            f"in {metrics['loop_wall_s']:.2f} s (real-time factor {metrics['real_time_factor']:.1f}x)"
            + (
                f"; plant on its own thread ({metrics['plant_steps_in_drive_thread']} steps in the drive's thread)"
                if metrics.get("plant_thread")
                else ""
            ),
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
            _bus_load_line(metrics["bus_load"]),
            f"  loop latency (encoder frame -> torque frame): p50 {_fmt(lat['p50'], ' us', 3)}, "
            f"p99 {_fmt(lat['p99'], ' us', 3)}; "
            f"watchdog cycles {metrics['drive']['watchdog_cycles']}; peak RSS "
            + (f"{metrics['peak_rss_mb']:.4g} MB" if metrics["peak_rss_mb"] is not None else "unknown")
            + (f" (plot process {helper_mb:.4g} MB)" if (helper_mb := metrics.get("plot_process_peak_rss_mb")) else ""),
            f"  wrote {', '.join(str(out_dir / f) for f in files)}",
            *(
                []
                if metrics.get("complete", True)
                else [
                    f"  INCOMPLETE: ended after {metrics['cycles']} of {metrics['planned_cycles']} cycles "
                    "(the plant refused a step: PLANT_ERROR); not a result"
                ]
            ),
            *(
                [
                    f"  WARNING: the replay's torque frames differ from the service's by up to {mismatch:.4g} N.m: "
                    "the controller's trace (errors, d_hat, phi_hat) is the replay's, not the service's; "
                    "the service's own log says what it did"
                ]
                if (mismatch := metrics.get("replay_max_torque_mismatch_Nm"))
                else []
            ),
        ]
    )
