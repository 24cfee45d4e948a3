"""Pose of the mass center M between pose frames, or from wheel odometry alone.

Geometry (paper, eq. 2): M lies at distance d ahead of the axle center C along the heading,
M = C + d (cos theta, sin theta). The wheels measure the motion of C (a unicycle:
x_C' = v cos theta, y_C' = v sin theta, theta' = w), so odometry integrates C and places M
with the current estimate d_hat.

Both sources keep C as the integrated state and output M = C + d_hat (cos theta, sin theta):

- ``"frames"``: each pose frame (of M, from a localization unit) resets the estimate; between
  frames the pose is propagated with the wheel speeds, for at most ``max_propagation_s``.
  A pose frame is taken as the pose at the next feedback set (the service does not know the
  localization latency), so a source that publishes a pose for the same instant as the
  encoder feedback must send the pose frame first.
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

PoseSource = Literal["frames", "odometry"]

# Below this |w dt| the arc integral uses its series expansion (sin(x)/x = 1 - x^2/6 + ...).
_SMALL_ANGLE_RAD = 1e-6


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
    """

    def __init__(
        self,
        source: PoseSource,
        max_propagation_s: float,
        initial_axle_pose: Pose | None = None,
        initial_theta_hint_rad: float = 0.0,
    ) -> None:
        if source == "odometry" and initial_axle_pose is None:
            raise ValueError("odometry pose source needs initial_axle_pose")
        self.source: PoseSource = source
        self.theta_hint_rad = initial_theta_hint_rad
        self.max_propagation_s = max_propagation_s
        self._axle: Pose | None = initial_axle_pose if source == "odometry" else None
        self._pending: PoseLike | None = None
        self._since_frame_s = 0.0
        self._last_v: tuple[float, float] | None = None

    def on_pose_frame(self, m: PoseLike) -> None:
        """A pose frame of M arrived; it becomes the pose at the next feedback set."""
        if self.source == "frames":
            self._pending = m

    def on_feedback_gap(self, keep_pending: bool) -> None:
        """Encoder feedback stopped for longer than the feedback timeout: odometry cannot bridge it.

        The propagated pose is dropped. With pose frames, the next set needs a pose frame that
        arrived after the gap (``keep_pending`` says whether the waiting one did). With odometry
        alone, dead reckoning has nothing to restart from: the pose stays unknown for good.
        """
        self._axle = None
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
            self._axle = axle_center(m, d_hat_m)
            self._since_frame_s = 0.0
            return m
        if self._axle is None:
            return None
        if self.source == "frames":
            self._since_frame_s += dt_s
            if self._since_frame_s > self.max_propagation_s:
                return None
        return mass_center(self._axle, d_hat_m)
