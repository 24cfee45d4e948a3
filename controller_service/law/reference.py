"""Reference trajectories: the reference robot (7), in closed form (exact at any t).

A reference is a robot of the same kind as the plant: its mass center M_r is offset by ``d_m``
ahead of its axle center C_r, and it moves by (2) with inputs ``v_r(t)``, ``w_r(t)``, which is (7)
in the coordinates (5). Each sample gives the pose of M_r, the inputs, their derivatives and the
velocity of M_r.

The offset matters only through the reference itself: the paper's errors (8) do not depend on d
when robot and reference share it (Z1 = Z1_C + d, Z2 = Z2_C). A reference planned with an offset
``d_ref`` different from the plant's d is not exactly trackable (e2' gains a term
``(d - d_ref) w_r``); the presets therefore take the offset as their argument, and the
scenarios pass the plant's d, as the paper's simulation does.

Every reference is placed rigidly in the world: ``(x0_m, y0_m, theta0_rad)`` is the pose of M_r at
t = 0 (a rigid motion maps solutions of (2) to solutions of (2)).

Theorem 1 needs ``|w_r|`` bounded away from zero: the circles satisfy it; the figure-eight does
not (w_r crosses zero at its crossing point), it is a demonstration outside the theorem.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol

from controller_service.law.types import ReferenceSample
from controller_service.law.validation import check_choice, check_real


class Reference(Protocol):
    """Anything that gives the reference robot's state at time ``t_s`` [s]."""

    def sample(self, t_s: float) -> ReferenceSample: ...


def _sample_from_axle(xc: float, yc: float, theta: float, v: float, w: float, dv: float, dw: float, d: float) -> ReferenceSample:
    """The sample of M_r = C_r + d (cos th, sin th), whose velocity is (2)."""
    c, s = math.cos(theta), math.sin(theta)
    return ReferenceSample(xc + d * c, yc + d * s, theta, v, w, dv, dw, v * c - d * w * s, v * s + d * w * c)


def _check_finite(**values: float) -> None:
    for name, value in values.items():
        check_real(name, value)


@dataclass(frozen=True)
class ConstantInputReference:
    """Constant ``v_r`` [m/s], ``w_r`` [rad/s]: a circle of radius v_r / w_r for C_r (a line if w_r = 0)."""

    v_r_mps: float
    w_r_radps: float
    d_m: float
    x0_m: float = 0.0
    y0_m: float = 0.0
    theta0_rad: float = 0.0

    def __post_init__(self) -> None:
        _check_finite(
            v_r_mps=self.v_r_mps,
            w_r_radps=self.w_r_radps,
            d_m=self.d_m,
            x0_m=self.x0_m,
            y0_m=self.y0_m,
            theta0_rad=self.theta0_rad,
        )

    def sample(self, t_s: float) -> ReferenceSample:
        v, w, d, th0 = self.v_r_mps, self.w_r_radps, self.d_m, self.theta0_rad
        half = 0.5 * w * t_s
        # C_r(t) - C_r(0) = v * chord * (cos, sin)(th0 + w t / 2), chord = 2 sin(w t / 2) / w (-> t as w -> 0).
        chord = t_s if abs(half) < 1e-9 else math.sin(half) / (0.5 * w)
        mid = th0 + half
        xc = self.x0_m - d * math.cos(th0) + v * chord * math.cos(mid)
        yc = self.y0_m - d * math.sin(th0) + v * chord * math.sin(mid)
        return _sample_from_axle(xc, yc, th0 + w * t_s, v, w, 0.0, 0.0, d)


@dataclass(frozen=True)
class FigureEightReference:
    """C_r on the lemniscate of Gerono ``(A sin u, (A/2) sin 2u)``, ``u = 2 pi t / period``.

    ``half_width_m`` is A [m], ``period_s`` the lap time [s]. v_r > 0 everywhere (the path has
    no cusp); w_r changes sign twice per lap, so this is outside Theorem 1.
    """

    half_width_m: float
    period_s: float
    d_m: float
    x0_m: float = 0.0
    y0_m: float = 0.0
    theta0_rad: float = 0.0

    def __post_init__(self) -> None:
        _check_finite(d_m=self.d_m, x0_m=self.x0_m, y0_m=self.y0_m, theta0_rad=self.theta0_rad)
        for name in ("half_width_m", "period_s"):
            check_real(name, getattr(self, name), 0.0, lo_open=True)

    def sample(self, t_s: float) -> ReferenceSample:
        A = self.half_width_m
        Om = 2.0 * math.pi / self.period_s
        u = Om * t_s
        cu, su, c2u, s2u = math.cos(u), math.sin(u), math.cos(2.0 * u), math.sin(2.0 * u)
        # Local-frame derivatives of C_r.
        x1, y1 = A * Om * cu, A * Om * c2u
        x2, y2 = -A * Om**2 * su, -2.0 * A * Om**2 * s2u
        x3, y3 = -A * Om**3 * cu, -4.0 * A * Om**3 * c2u
        speed_sq = x1 * x1 + y1 * y1
        v = math.sqrt(speed_sq)
        w = (x1 * y2 - y1 * x2) / speed_sq
        along = x1 * x2 + y1 * y2
        dv = along / v
        dw = (x1 * y3 - y1 * x3) / speed_sq - 2.0 * w * along / speed_sq
        # The heading stays within (-5 pi / 4, pi / 4]: measured from -pi/2 it never wraps.
        phi = math.atan2(x1, -y1) - 0.5 * math.pi
        # Rigid placement: rotate by alpha, translate so that M_r(0) = (x0, y0).
        alpha = self.theta0_rad - 0.25 * math.pi
        ca, sa = math.cos(alpha), math.sin(alpha)
        d = self.d_m
        xl, yl = A * su, 0.5 * A * s2u
        m0 = d * math.sqrt(0.5)  # local M_r(0) = d (cos pi/4, sin pi/4)
        xc = self.x0_m + ca * (xl - m0) - sa * (yl - m0)
        yc = self.y0_m + sa * (xl - m0) + ca * (yl - m0)
        return _sample_from_axle(xc, yc, phi + alpha, v, w, dv, dw, d)


def paper_circle(d_m: float) -> ConstantInputReference:
    """The paper's Section 4: v_r = 10 m/s, w_r = 10 rad/s (C_r on a 1 m circle), M_r(0) at the origin, heading 0."""
    return ConstantInputReference(10.0, 10.0, d_m)


def slow_circle(d_m: float) -> ConstantInputReference:
    """A realistic circle for a small robot: v_r = 0.5 m/s, w_r = 0.5 rad/s (1 m radius)."""
    return ConstantInputReference(0.5, 0.5, d_m)


def figure_eight(d_m: float) -> FigureEightReference:
    """A 2 m x 1 m figure-eight in 20 s (0.2 <= v_r <= 0.45 m/s, |w_r| <= 1 rad/s); outside Theorem 1."""
    return FigureEightReference(1.0, 20.0, d_m)


REFERENCE_PRESETS: dict[str, Callable[[float], ConstantInputReference | FigureEightReference]] = {
    "paper-circle": paper_circle,
    "slow-circle": slow_circle,
    "figure-eight": figure_eight,
}


def make_reference(
    preset: str, d_m: float, pose0: tuple[float, float, float] | None = None
) -> ConstantInputReference | FigureEightReference:
    """The preset ``preset`` for a reference robot of offset ``d_m``, optionally placed at ``pose0``."""
    check_choice("reference", preset, sorted(REFERENCE_PRESETS))
    ref = REFERENCE_PRESETS[preset](d_m)
    if pose0 is None:
        return ref
    x0, y0, th0 = pose0
    return replace(ref, x0_m=x0, y0_m=y0, theta0_rad=th0)
