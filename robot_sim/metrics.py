"""Tracking metrics of a closed-loop trace (shared by the paper reproduction and the HIL rig).

The posture error is the paper's ``||(e1, e2, e3)||`` of (8); the velocity error ``||eta||`` of (17)
is each controller's own ``V - V_c``. A settling time is the first instant after which the norm
stays below the threshold until the end of the trace (the paper's "time needed to the accuracy
0.01"); None when the last sample is still above it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from robot_sim.simulation import Trace

PAPER_THRESHOLD = 0.01


def settling_time_s(t_s: np.ndarray, norm: np.ndarray, threshold: float) -> float | None:
    """First time after which ``norm`` stays below ``threshold``; None if it never does (to the end)."""
    above = np.flatnonzero(norm >= threshold)
    if above.size == 0:
        return float(t_s[0])
    last = int(above[-1])
    return None if last + 1 >= len(t_s) else float(t_s[last + 1])


def posture_error_norm(trace: Trace) -> np.ndarray:
    """||(e1, e2, e3)|| per row."""
    norm: np.ndarray = np.sqrt(trace.e1**2 + trace.e2**2 + trace.e3**2)
    return norm


def velocity_error_norm(trace: Trace) -> np.ndarray:
    """||(eta1, eta2)|| per row."""
    norm: np.ndarray = np.hypot(trace.eta1, trace.eta2)
    return norm


def tracking_metrics(trace: Trace, threshold: float = PAPER_THRESHOLD) -> dict[str, Any]:
    """Settling times, final and peak values, IAE; plain floats (JSON-ready).

    Keys: ``posture_settling_s``, ``velocity_settling_s`` (None = not settled), ``final_posture_error``,
    ``final_velocity_error``, ``final_e`` (e1, e2, e3), ``final_eta``, ``final_position_error_m``
    (Euclidean distance of M to M_r), ``max_posture_error``, ``iae_posture`` (trapezoidal integral of
    the posture error norm over time), ``peak_tau_right_Nm``, ``peak_tau_left_Nm`` (max |tau|),
    ``final_d_hat_m``, ``final_phi_hat``, ``d_hat_range_m``, ``phi_hat_min``, ``phi_hat_max``,
    ``duration_s``, ``threshold``.
    """
    if len(trace.t_s) == 0:
        raise ValueError("trace is empty")
    t = trace.t_s
    e = posture_error_norm(trace)
    eta = velocity_error_norm(trace)
    iae = float(np.sum(0.5 * (e[1:] + e[:-1]) * np.diff(t))) if len(t) > 1 else 0.0
    return {
        "threshold": threshold,
        "duration_s": float(t[-1] - t[0]),
        "posture_settling_s": settling_time_s(t, e, threshold),
        "velocity_settling_s": settling_time_s(t, eta, threshold),
        "final_posture_error": float(e[-1]),
        "final_velocity_error": float(eta[-1]),
        "final_e": [float(trace.e1[-1]), float(trace.e2[-1]), float(trace.e3[-1])],
        "final_eta": [float(trace.eta1[-1]), float(trace.eta2[-1])],
        "final_position_error_m": float(np.hypot(trace.x_m[-1] - trace.x_r_m[-1], trace.y_m[-1] - trace.y_r_m[-1])),
        "max_posture_error": float(e.max()),
        "iae_posture": iae,
        "peak_tau_right_Nm": float(np.abs(trace.tau_right_Nm).max()),
        "peak_tau_left_Nm": float(np.abs(trace.tau_left_Nm).max()),
        "final_d_hat_m": float(trace.d_hat[-1]),
        "d_hat_range_m": [float(trace.d_hat.min()), float(trace.d_hat.max())],
        "final_phi_hat": [float(x) for x in trace.phi_hat[-1]],
        "phi_hat_min": [float(x) for x in trace.phi_hat.min(axis=0)],
        "phi_hat_max": [float(x) for x in trace.phi_hat.max(axis=0)],
    }
