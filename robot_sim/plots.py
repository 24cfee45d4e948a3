"""Plot panels shared by the paper reproduction and the HIL report (matplotlib axes in, nothing out)."""

from __future__ import annotations

import math
from typing import Any

from robot_sim.metrics import posture_error_norm, velocity_error_norm
from robot_sim.simulation import Trace


def plot_trajectory(ax: Any, trace: Trace, robot: str = "robot (M)") -> None:
    """Figure 2's panel on the matplotlib axes ``ax``: the path of ``trace`` over its first two
    laps and its last lap, against the first two laps of the reference.

    100 s of the paper's circle are about 160 laps, which drawn whole would be a solid band. A
    lap is 2 pi / |w_r| of the reference's initial angular velocity (the whole run if that is 0).
    """
    lap = 2.0 * math.pi / abs(float(trace.w_r_radps[0])) if trace.w_r_radps[0] else float(trace.t_s[-1])
    first = trace.t_s <= 2.0 * lap
    last = trace.t_s >= trace.t_s[-1] - lap
    ax.plot(trace.x_m[first], trace.y_m[first], lw=0.9, label=f"{robot}, first {2 * lap:.2g} s")
    ax.plot(trace.x_m[last], trace.y_m[last], lw=2.5, alpha=0.6, label=f"{robot}, last {lap:.2g} s")
    ax.plot(trace.x_r_m[first], trace.y_r_m[first], "k--", lw=1.0, label="reference (M_r)")
    ax.plot(trace.x_m[0], trace.y_m[0], "o", ms=4, label="robot start")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)


def plot_error_norms(ax: Any, trace: Trace, xlabel: str = "t [s]") -> None:
    """The tracking-error panel on ``ax``: velocity ||eta|| (17) and posture ||(e1, e2, e3)|| (8) on a
    log axis against the 0.01 threshold (the posture error drawn over the velocity error's band)."""
    tiny = 1e-9  # keeps exact zeros on the log axis
    ax.semilogy(trace.t_s, velocity_error_norm(trace) + tiny, lw=1, alpha=0.6, color="C1", label=r"velocity $\|\eta\|$ (17)")
    ax.semilogy(trace.t_s, posture_error_norm(trace) + tiny, lw=1.5, color="C0", label=r"posture $\|(e_1, e_2, e_3)\|$ (8)")
    ax.axhline(0.01, color="k", ls=":", lw=1, label="0.01")
    ax.set(xlabel=xlabel, ylabel="error norm", title="Tracking errors")
    ax.legend(loc="upper right")
