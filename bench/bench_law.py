"""Cost of one controller update (the whole law with adaptation), pure Python against numpy.

The numpy variant is a straightforward transcription of the same equations (5), (8), (10), (21),
(27), (28), (29) with vectors and matrices; both run the same sequence of inputs in the same
process, and the bench checks they produce the same torques before timing them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import numpy as np

from bench.common import Row, median_per_call_s
from controller_service.law import AdaptiveConfig, Measurement, ReferenceSample, make_controller, make_reference
from controller_service.law.adaptive import wrap_angle

TARGET_US = 10.0
CALLS = 20000


class NumpyAdaptiveLaw:
    """The adaptive law written with numpy arrays (the reference for the comparison)."""

    def __init__(self, config: AdaptiveConfig) -> None:
        g = config.gains
        self.k1, self.k2, self.k3, self.k4, self.a = g.k1, g.k2, g.k3, g.k4, g.a
        self.gamma = np.array(config.gains.gamma)
        r, R = config.geometry.r_m, config.geometry.R_m
        self.B_bar_inv = np.linalg.inv(np.array([[1.0, 1.0], [R, -R]]) / r)
        self.K = np.diag([g.k3, g.k4])
        self.d_hat = config.d_hat0_m
        self.phi_hat = np.array(config.phi_hat0)

    def update(self, ref: ReferenceSample, meas: Measurement, dt_s: float) -> np.ndarray:
        q = np.array([meas.x_m, meas.y_m])
        V = np.array([meas.v_mps, meas.w_radps])
        rot = np.array([[np.cos(meas.theta_rad), np.sin(meas.theta_rad)], [-np.sin(meas.theta_rad), np.cos(meas.theta_rad)]])
        rot_r = np.array([[np.cos(ref.theta_rad), np.sin(ref.theta_rad)], [-np.sin(ref.theta_rad), np.cos(ref.theta_rad)]])
        Z = rot @ q
        Zr = rot_r @ np.array([ref.x_m, ref.y_m])
        e = np.array([*(Z - Zr), wrap_angle(meas.theta_rad - ref.theta_rad)])
        S = e[0] * Zr[1] - e[1] * Zr[0] + e[1] * self.d_hat + e[2]
        V_c = np.array([ref.v_mps - self.k1 * e[0], ref.w_radps - self.k2 * S])
        eta = V - V_c
        d_hat_dot = -e[1] * (self.k2 * S - eta[1]) / self.a
        dZr = rot_r @ np.array([ref.dx_mps, ref.dy_mps]) + ref.w_radps * np.array([Zr[1], -Zr[0]])
        dw = V[1] - ref.w_radps
        de = np.array(
            [
                e[1] * V[1] + Zr[1] * dw + V[0] - ref.v_mps,
                -e[0] * V[1] + (self.d_hat - Zr[0]) * dw,
                dw,
            ]
        )
        dS = de[0] * Zr[1] + e[0] * dZr[1] + de[1] * (self.d_hat - Zr[0]) - e[1] * dZr[0] + e[1] * d_hat_dot + de[2]
        dV_c = np.array([ref.dv_mps2 - self.k1 * de[0], ref.dw_radps2 - self.k2 * dS])
        Y = np.array([[dV_c[0], 0.0, 0.0], [0.0, dV_c[1], -dV_c[1]]])
        tau: np.ndarray = self.B_bar_inv @ (Y @ self.phi_hat - np.array([e[0], S]) - self.K @ eta)
        self.phi_hat = self.phi_hat - dt_s * (self.gamma @ (Y.T @ eta))
        self.d_hat += dt_s * d_hat_dot
        return tau


def _inputs(n: int) -> list[tuple[ReferenceSample, Measurement]]:
    ref = make_reference("paper-circle", 0.25)
    out = []
    for k in range(n):
        t = 1e-3 * k
        s = ref.sample(t)
        out.append((s, Measurement(s.x_m + 0.1 * math.cos(t), s.y_m - 0.1, s.theta_rad + 0.1, 10.0 + 0.1 * math.sin(t), 10.0)))
    return out


def run() -> list[Row]:
    inputs = _inputs(256)
    dt = 1e-3
    config = AdaptiveConfig()
    fast = make_controller("adaptive", config)
    slow = NumpyAdaptiveLaw(config)
    for ref, meas in inputs:
        out = fast.update(ref, meas, dt)
        tau = slow.update(ref, meas, dt)
        if not np.allclose([out.tau_right_Nm, out.tau_left_Nm], tau, rtol=1e-9, atol=1e-12):
            raise AssertionError(f"numpy and pure-Python laws disagree: {tau} vs {out[:2]}")

    def cycler(update: Callable[[ReferenceSample, Measurement, float], object]) -> Callable[[], None]:
        it: Iterator[tuple[ReferenceSample, Measurement]] = iter(())

        def call() -> None:
            nonlocal it
            try:
                ref, meas = next(it)
            except StopIteration:
                it = iter(inputs)
                ref, meas = next(it)
            update(ref, meas, dt)

        return call

    rows: list[Row] = []
    timings = {}
    for kind in ("adaptive", "known-offset", "fierro-lewis"):
        controller = make_controller(kind)
        timings[kind] = median_per_call_s(cycler(controller.update), CALLS)
    timings["numpy"] = median_per_call_s(cycler(NumpyAdaptiveLaw(config).update), CALLS // 10)
    us = timings["adaptive"] * 1e6
    rows.append(
        Row(
            "law.update adaptive (pure Python)",
            us,
            "us",
            f"<= {TARGET_US:g} us",
            us <= TARGET_US,
            f"{1.0 / timings['adaptive']:,.0f} updates/s; 1 kHz loop = {100 * 1e3 * timings['adaptive']:.2f} % of a core",
        )
    )
    rows.append(
        Row(
            "law.update adaptive (numpy, same equations)",
            timings["numpy"] * 1e6,
            "us",
            "",
            None,
            f"{1.0 / timings['numpy']:,.0f} updates/s",
        )
    )
    rows.append(
        Row(
            "law.update speed-up pure Python vs numpy",
            timings["numpy"] / timings["adaptive"],
            "x",
            "> 1",
            timings["numpy"] > timings["adaptive"],
            "same run",
        )
    )
    for kind in ("known-offset", "fierro-lewis"):
        rows.append(
            Row(
                f"law.update {kind} (pure Python)",
                timings[kind] * 1e6,
                "us",
                f"<= {TARGET_US:g} us",
                timings[kind] * 1e6 <= TARGET_US,
                f"{1.0 / timings[kind]:,.0f} updates/s",
            )
        )
    return rows
