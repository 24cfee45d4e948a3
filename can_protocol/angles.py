"""Angles on the bus: the one wrap (to (-pi, pi]) and the one unwrap of the project's protocol.

The tracking law (``controller_service.law.adaptive.wrap_angle``) uses the same interval; it may not
import the protocol (nor the protocol the law), so the two one-liners are kept equal by a test.
"""

from __future__ import annotations

import math

_PI = math.pi
_TWO_PI = 2.0 * math.pi


def wrap_angle(theta_rad: float) -> float:
    """``theta_rad`` wrapped into (-pi, pi], as the pose frame carries it (non-finite: ValueError)."""
    wrapped = math.remainder(theta_rad, _TWO_PI)
    return wrapped + _TWO_PI if wrapped <= -_PI else wrapped


def unwrap_angle(theta_prev_rad: float, theta_wrapped_rad: float) -> float:
    """The angle equal to ``theta_wrapped_rad`` modulo 2 pi that is nearest to ``theta_prev_rad``.

    The paper's heading error e3 = theta_r - theta needs a continuous theta; feeding each received
    pose through this keeps it continuous as long as theta turns less than pi between two poses.
    """
    return theta_prev_rad + wrap_angle(theta_wrapped_rad - theta_prev_rad)
