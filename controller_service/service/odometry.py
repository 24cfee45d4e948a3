"""Pose of the mass center M between pose frames, or from wheel odometry alone.

Geometry (paper, eq. 2): M lies at distance d ahead of the axle center C along the heading,
M = C + d (cos theta, sin theta). The wheels measure the motion of C (a unicycle:
x_C' = v cos theta, y_C' = v sin theta, theta' = w), so odometry integrates C and places M
ahead of it.

Both sources keep C as the integrated state and output M = C + d (cos theta, sin theta), with d
the law's d_hat or, between pose frames, a fit of d to them:

- ``"frames"``: each pose frame (of M, from a localization unit) resets the estimate; between
  frames the pose is propagated with the wheel speeds, for at most ``max_propagation_s``.
  A pose frame is taken as the pose at the next feedback set (the service does not know the
  localization latency), so a source that publishes a pose for the same instant as the
  encoder feedback must send the pose frame first; when that set's feedback frame is refused,
  the pose is dropped with it (``drop_pending``). Propagated with the law's d_hat, M is off by
  about (d - d_hat) times the heading change since the frame (5 mm at 10 rad/s, 10 ms, 5 cm
  off): an error the law sees at every cycle between frames and adapts on. But between two
  frames d *is* observable: M_k - M_a = (C_k - C_a) + d (e(theta_k) - e(theta_a)) with the
  displacement of C from the wheels, so with ``offset_bounds_m`` the estimator fits d to the
  frame pairs by least squares (:class:`OffsetFit`) and places M with that fit once the turns
  have excited it (``MIN_OFFSET_EXCITATION_RAD2``), with d_hat before.
- ``"odometry"``: dead reckoning of C from ``initial_axle_pose``; no pose frames are needed.
  Its bias: the law sees M_hat = C_odo + d_hat e(theta) while the robot's M is
  C + d e(theta), an error of (C_odo - C) + (d_hat - d) e(theta). The first term is the
  dead-reckoning drift (wheel slip, radius errors, quantization), unbounded in time. The second
  is an offset of |d - d_hat| along the heading that the loop cannot remove: the law adapts
  d_hat from errors computed with the same d_hat, so d is not observable, and when the law
  reports zero error the real M is off the reference by (d - d_hat) e(theta).
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple, Protocol

from can_protocol import unwrap_angle
from controller_service.law.projection import clip

PoseSource = Literal["frames", "odometry"]

# Below this |w dt| the arc integral uses its series expansion (sin(x)/x = 1 - x^2/6 + ...).
_SMALL_ANGLE_RAD = 1e-6
MIN_OFFSET_EXCITATION_RAD2 = 0.25
"""Sum over the frame pairs of |e(theta_k) - e(theta_a)|^2 (about the squared heading change per pair)
before the fit of d is used: with the protocol's 1 mm pose resolution its standard error is then about
1 mm (25 pairs of 0.1 rad; a slow turn takes longer, and its propagation error is as much smaller)."""
OFFSET_RESIDUAL_TOLERANCE_M = 0.005
"""A frame pair that no d within the bounds explains to this distance [m] is not fitted (counted in
``OffsetFit.rejected``): a localization glitch, wheel slip, or a frame not of its set's instant."""


class Pose(NamedTuple):
    """Planar pose: position in metres, heading in radians."""

    x_m: float
    y_m: float
    theta_rad: float


class PoseLike(Protocol):
    """Anything with a pose's fields (a ``Pose``, or a decoded ``PoseMeasurement`` frame)."""

    @property
    def x_m(self) -> float: ...

    @property
    def y_m(self) -> float: ...

    @property
    def theta_rad(self) -> float: ...


class OffsetFit(NamedTuple):
    """Least-squares fit of d over pairs of consecutive pose frames (a, k), immutable.

    Each pair gives ``r = (M_k - M_a) - (C_k - C_a) = d g`` with ``g = e(theta_k) - e(theta_a)``,
    e(theta) = (cos theta, sin theta), and ``C_k - C_a`` the wheels' displacement of the axle center
    between the frames; d = sum(r . g) / sum(g . g). Straight driving (g = 0) adds nothing.
    """

    sum_rg_m: float = 0.0
    sum_gg: float = 0.0
    pairs: int = 0
    rejected: int = 0

    def add(self, r: tuple[float, float], g: tuple[float, float], bounds_m: tuple[float, float]) -> OffsetFit:
        """The fit with one more pair, or with it counted as rejected: its residual with the fitted d
        (before the fit is excited: with the pair's own best d within the bounds) exceeds
        ``OFFSET_RESIDUAL_TOLERANCE_M``."""
        (rx, ry), (gx, gy) = r, g
        rg, gg = rx * gx + ry * gy, gx * gx + gy * gy
        d_m = self.d_m(bounds_m)
        if d_m is None:
            d_m = clip(rg / gg, *bounds_m) if gg > 0.0 else 0.0
        if math.hypot(rx - d_m * gx, ry - d_m * gy) > OFFSET_RESIDUAL_TOLERANCE_M:
            return self._replace(rejected=self.rejected + 1)
        return OffsetFit(self.sum_rg_m + rg, self.sum_gg + gg, self.pairs + 1, self.rejected)

    def d_m(self, bounds_m: tuple[float, float]) -> float | None:
        """The fitted d [m] within ``bounds_m``; None until the pairs' excitation reaches MIN_OFFSET_EXCITATION_RAD2."""
        if self.sum_gg < MIN_OFFSET_EXCITATION_RAD2:
            return None
        return clip(self.sum_rg_m / self.sum_gg, *bounds_m)


def integrate_unicycle(pose: Pose, v_mps: float, w_radps: float, dt_s: float) -> Pose:
    """Exact pose of C after ``dt_s`` at constant (v, w) (the arc of eq. 2 with d = 0)."""
    dtheta = w_radps * dt_s
    mid = pose.theta_rad + 0.5 * dtheta
    if abs(dtheta) < _SMALL_ANGLE_RAD:
        chord_m = v_mps * dt_s * (1.0 - dtheta * dtheta / 24.0)
    else:
        chord_m = 2.0 * v_mps / w_radps * math.sin(0.5 * dtheta)
    return Pose(pose.x_m + chord_m * math.cos(mid), pose.y_m + chord_m * math.sin(mid), pose.theta_rad + dtheta)


def mass_center(axle: Pose, d_m: float) -> Pose:
    """M = C + d (cos theta, sin theta)."""
    return Pose(axle.x_m + d_m * math.cos(axle.theta_rad), axle.y_m + d_m * math.sin(axle.theta_rad), axle.theta_rad)


def axle_center(m: Pose, d_m: float) -> Pose:
    """C = M - d (cos theta, sin theta)."""
    return mass_center(m, -d_m)


class PoseEstimator:
    """Pose of M at each feedback set, from pose frames plus odometry, or odometry alone.

    Pose frames carry theta wrapped to (-pi, pi]; the estimator keeps a continuous heading (the
    law's e3 = theta - theta_r compares it with an unbounded reference heading) by unwrapping
    each frame next to the propagated heading, the first one next to ``initial_theta_hint_rad``
    (the reference's initial heading). The speeds are integrated with the trapezoidal rule: between two feedback sets the body
    velocities are taken as the mean of the two measured ones (the drive's speed changes
    nearly linearly within a control period under a zero-order-hold torque).

    ``offset_bounds_m`` (``"frames"`` only): fit d to the frame pairs (see the module docstring)
    within these bounds [m] and place M with the fit once it is excited; None: always with d_hat.
    Pairs are of consecutive frames at most ``max_propagation_s`` apart with no feedback gap
    between, and with M propagated between them: frames that come with every feedback set need no
    fit (and give little: a 1 ms pair turns by little), and skip its cost. The fit changes only at
    a pose frame, so M is propagated with one d between frames.
    """

    def __init__(
        self,
        source: PoseSource,
        max_propagation_s: float,
        initial_axle_pose: Pose | None = None,
        initial_theta_hint_rad: float = 0.0,
        offset_bounds_m: tuple[float, float] | None = None,
    ) -> None:
        if source == "odometry" and initial_axle_pose is None:
            raise ValueError("odometry pose source needs initial_axle_pose")
        if offset_bounds_m is not None and not offset_bounds_m[0] <= offset_bounds_m[1]:
            raise ValueError(f"offset_bounds_m={offset_bounds_m!r}: the lower bound exceeds the upper")
        self.source: PoseSource = source
        self.theta_hint_rad = initial_theta_hint_rad
        self.max_propagation_s = max_propagation_s
        self.offset_bounds_m = offset_bounds_m if source == "frames" else None
        self.offset_fit = OffsetFit()
        self.fitted_offset_m: float | None = None
        """The d [m] M is placed with between pose frames, while the fit is excited (None: d_hat)."""
        self._axle: Pose | None = initial_axle_pose if source == "odometry" else None
        self._anchor: tuple[Pose, Pose] | None = None
        """(M, C) at the last pose frame, the start of the next pair (None: no pair can start there)."""
        self._pending: PoseLike | None = None
        self.unpaired_frames = 0
        """Pose frames dropped because the feedback frame of their set was refused (``drop_pending``)."""
        self._since_frame_s = 0.0
        self._last_v: tuple[float, float] | None = None

    def on_pose_frame(self, m: PoseLike) -> None:
        """A pose frame of M arrived; it becomes the pose at the next feedback set."""
        if self.source == "frames":
            self._pending = m

    def drop_pending(self) -> None:
        """The feedback frame that followed the waiting pose frame was refused (implausible, stale, or
        failed its E2E check): that was the pose's set, so the pose is dropped with it, not taken as the
        pose of the next set, a period or more later."""
        if self._pending is not None:
            self._pending = None
            self.unpaired_frames += 1

    def on_feedback_gap(self, keep_pending: bool) -> None:
        """Encoder feedback stopped for longer than the feedback timeout: odometry cannot bridge it.

        The propagated pose is dropped. With pose frames, the next set needs a pose frame that
        arrived after the gap (``keep_pending`` says whether the waiting one did). With odometry
        alone, dead reckoning has nothing to restart from: the pose stays unknown for good.
        """
        self._axle = None
        self._anchor = None
        self._last_v = None
        if not keep_pending:
            self._pending = None

    def advance(self, v_mps: float, w_radps: float, dt_s: float, d_hat_m: float) -> Pose | None:
        """Pose of M at the feedback set just received, with measured (v, w); None if unknown.

        Unknown means: no pose frame yet, or the last one is older than ``max_propagation_s``.
        """
        last_v, self._last_v = self._last_v, (v_mps, w_radps)
        if self._axle is not None and last_v is not None:
            self._axle = integrate_unicycle(self._axle, 0.5 * (last_v[0] + v_mps), 0.5 * (last_v[1] + w_radps), dt_s)
        if self._pending is not None:
            frame, self._pending = self._pending, None
            near = self._axle.theta_rad if self._axle is not None else self.theta_hint_rad
            m = Pose(frame.x_m, frame.y_m, unwrap_angle(near, frame.theta_rad))
            bounds, anchor, since_s = self.offset_bounds_m, self._anchor, self._since_frame_s
            if bounds is not None and anchor is not None and since_s > 0.0 and since_s + dt_s <= self.max_propagation_s:
                assert self._axle is not None  # a gap clears the anchor with the axle
                self._fit(anchor, m, self._axle, bounds)
            self._axle = axle_center(m, self.offset_m(d_hat_m))
            self._anchor = (m, self._axle) if bounds is not None else None
            self._since_frame_s = 0.0
            return m
        if self._axle is None:
            return None
        if self.source == "frames":
            self._since_frame_s += dt_s
            if self._since_frame_s > self.max_propagation_s:
                return None
        return mass_center(self._axle, self.offset_m(d_hat_m))

    def offset_m(self, d_hat_m: float) -> float:
        """The d [m] that places M on the axle: the fit where it is excited, else ``d_hat_m``."""
        fitted = self.fitted_offset_m
        return d_hat_m if fitted is None else fitted

    def _fit(self, anchor: tuple[Pose, Pose], m: Pose, axle: Pose, bounds: tuple[float, float]) -> None:
        """Add the pair from ``anchor`` (M, C at the last frame) to ``m``; ``axle``: C propagated by the
        wheels to ``m``'s set."""
        m_a, axle_a = anchor
        r = (m.x_m - m_a.x_m - (axle.x_m - axle_a.x_m), m.y_m - m_a.y_m - (axle.y_m - axle_a.y_m))
        g = (math.cos(m.theta_rad) - math.cos(m_a.theta_rad), math.sin(m.theta_rad) - math.sin(m_a.theta_rad))
        self.offset_fit = self.offset_fit.add(r, g, bounds)
        self.fitted_offset_m = self.offset_fit.d_m(bounds)
