"""Tracking metrics of a closed-loop trace (shared by the paper reproduction and the HIL rig).

The posture error is the paper's ``||(e1, e2, e3)||`` of (8); the velocity error ``||eta||`` of (17)
is each controller's own ``V - V_c``. A settling time is the first instant after which the norm
stays below the threshold until the end of the trace (the paper's "time needed to the accuracy
0.01"); None when the last sample is still above it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from robot_sim.simulation import Trace, TraceTable
from robot_sim.table import chunks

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


PAIRWISE_LEAF_ROWS = 1 << 16
"""The largest piece summed by one ``np.sum`` in ``pairwise_sum``."""


def pairwise_sum(n: int, values: Callable[[int, int], np.ndarray], leaf: int | None = None) -> float:
    """``np.sum`` of n values, bit for bit, reading them in pieces of at most ``leaf``: ``values(a, b)``
    gives values [a, b).

    numpy sums a contiguous float64 array pairwise: halves (the first rounded down to a multiple
    of 8) until a piece is at most 128 long. Splitting where numpy splits and letting ``np.sum``
    do each piece gives the same additions in the same order (``tests/robot_sim`` checks it
    against ``np.sum``), so a metric of an overnight run read from disk equals the in-memory one.
    ``leaf`` defaults to PAIRWISE_LEAF_ROWS.
    """
    leaf = PAIRWISE_LEAF_ROWS if leaf is None else leaf

    def part(a: int, b: int) -> float:
        m = b - a
        if m <= leaf:
            return float(np.sum(values(a, b)))
        half = m // 2
        half -= half % 8
        return part(a, a + half) + part(a + half, b)

    return part(0, n) if n > 0 else 0.0


def _iae_integrand(trace: Trace) -> np.ndarray:
    """Trapezoids of the posture error norm between consecutive rows of ``trace``."""
    e = posture_error_norm(trace)
    integrand: np.ndarray = 0.5 * (e[1:] + e[:-1]) * np.diff(trace.t_s)
    return integrand


def tracking_metrics(trace: Trace | TraceTable, threshold: float = PAPER_THRESHOLD) -> dict[str, Any]:
    """Settling times, final and peak values, IAE; plain floats (JSON-ready).

    Keys: ``posture_settling_s``, ``velocity_settling_s`` (None = not settled), ``final_posture_error``,
    ``final_velocity_error``, ``final_e`` (e1, e2, e3), ``final_eta``, ``final_position_error_m``
    (Euclidean distance of M to M_r), ``max_posture_error``, ``iae_posture`` (trapezoidal integral of
    the posture error norm over time), ``peak_tau_right_Nm``, ``peak_tau_left_Nm`` (max |tau|),
    ``final_d_hat_m``, ``final_phi_hat``, ``d_hat_range_m``, ``phi_hat_min``, ``phi_hat_max``,
    ``duration_s``, ``threshold``.

    A ``TraceTable`` (e.g. a run streamed to disk) is read in pieces of ``CHUNK_ROWS`` rows: the
    memory does not grow with its length, and the values equal those of the same trace in memory.
    """
    table = trace if isinstance(trace, TraceTable) else TraceTable.of(trace)
    n = len(table)
    if n == 0:
        raise ValueError("trace is empty")
    first = table.read(0, 1)
    last = table.read(n - 1, n)
    last_above = {"posture": -1, "velocity": -1}
    peaks: dict[str, float] = {}
    lows: dict[str, np.ndarray] = {}
    highs: dict[str, np.ndarray] = {}

    def fold(into: dict[str, Any], key: str, value: Any, pick: Callable[[Any, Any], Any]) -> None:
        into[key] = value if key not in into else pick(into[key], value)

    for start, rows in chunks(table.table):
        part = Trace.from_rows(table.controller, rows)
        for name, norm in (("posture", posture_error_norm(part)), ("velocity", velocity_error_norm(part))):
            above = np.flatnonzero(norm >= threshold)
            if above.size:
                last_above[name] = start + int(above[-1])
            if name == "posture":
                fold(peaks, "max_posture_error", float(norm.max()), max)
        fold(peaks, "peak_tau_right_Nm", float(np.abs(part.tau_right_Nm).max()), max)
        fold(peaks, "peak_tau_left_Nm", float(np.abs(part.tau_left_Nm).max()), max)
        fold(lows, "d_hat", part.d_hat.min(), np.minimum)
        fold(highs, "d_hat", part.d_hat.max(), np.maximum)
        fold(lows, "phi_hat", part.phi_hat.min(axis=0), np.minimum)
        fold(highs, "phi_hat", part.phi_hat.max(axis=0), np.maximum)

    def settling(name: str) -> float | None:
        k = last_above[name]
        if k < 0:
            return float(first.t_s[0])
        return None if k + 1 >= n else float(table.read(k + 1, k + 2).t_s[0])

    e_last = posture_error_norm(last)
    eta_last = velocity_error_norm(last)
    iae = pairwise_sum(n - 1, lambda a, b: _iae_integrand(table.read(a, b + 1)))
    return {
        "threshold": threshold,
        "duration_s": float(last.t_s[0] - first.t_s[0]),
        "posture_settling_s": settling("posture"),
        "velocity_settling_s": settling("velocity"),
        "final_posture_error": float(e_last[0]),
        "final_velocity_error": float(eta_last[0]),
        "final_e": [float(last.e1[0]), float(last.e2[0]), float(last.e3[0])],
        "final_eta": [float(last.eta1[0]), float(last.eta2[0])],
        "final_position_error_m": float(np.hypot(last.x_m[0] - last.x_r_m[0], last.y_m[0] - last.y_r_m[0])),
        "max_posture_error": peaks["max_posture_error"],
        "iae_posture": iae,
        "peak_tau_right_Nm": peaks["peak_tau_right_Nm"],
        "peak_tau_left_Nm": peaks["peak_tau_left_Nm"],
        "final_d_hat_m": float(last.d_hat[0]),
        "d_hat_range_m": [float(lows["d_hat"]), float(highs["d_hat"])],
        "final_phi_hat": [float(x) for x in last.phi_hat[0]],
        "phi_hat_min": [float(x) for x in lows["phi_hat"]],
        "phi_hat_max": [float(x) for x in highs["phi_hat"]],
    }
