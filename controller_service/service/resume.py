"""Where the reference resumes after a SAFE_STOP: at the sample nearest the robot.

While the service is in SAFE_STOP the law is not updated and zero torque is commanded, but the
robot does not stop at once: it coasts (a frictionless robot on the paper's circle keeps following
it at zero torque) or brakes to a standstill. Resuming the reference where it paused puts it
behind a coasting robot by the length of the stop (at 10 m/s, 0.15 s of stop is 1.5 m); letting it
run on through the stop puts it ahead of a robot that stood still. Both are large posture errors
that the law then adapts on. ``nearest_sample`` resumes at the reference sample, among those the
stop spanned (k_pause .. k_pause + n), whose posture (x, y, theta of M_r) is nearest the robot's
M: the paused sample for a robot that stood still, the one a coasting robot has reached
otherwise. Ties go to the later sample (the reference keeps its time where it can).
"""

from __future__ import annotations

import math

from controller_service.law.reference import Reference

COARSE_SAMPLES = 200
"""Samples of the coarse pass over the stop; the fine pass searches around the best of them."""


def posture_distance(reference: Reference, t_s: float, x_m: float, y_m: float, theta_rad: float) -> float:
    """||(e1, e2, e3)|| of (8) between the robot's M and the reference sample at ``t_s`` (the
    rotation into the robot frame leaves the norm of (e1, e2) unchanged; e3 wrapped to (-pi, pi])."""
    ref = reference.sample(t_s)
    e3 = math.remainder(theta_rad - ref.theta_rad, 2.0 * math.pi)
    return math.sqrt((x_m - ref.x_m) ** 2 + (y_m - ref.y_m) ** 2 + e3 * e3)


def nearest_sample(reference: Reference, k_pause: int, n: int, period_s: float, x_m: float, y_m: float, theta_rad: float) -> int:
    """The k in [k_pause, k_pause + n] whose sample k T is nearest the pose (coarse, then fine)."""
    if n <= 0:
        return k_pause

    def dist(k: int) -> float:
        return posture_distance(reference, k * period_s, x_m, y_m, theta_rad)

    step = max(1, n // COARSE_SAMPLES)
    best_k, best = k_pause, dist(k_pause)
    for k in range(k_pause + step, k_pause + n + 1, step):
        if (d := dist(k)) <= best:
            best_k, best = k, d
    for k in range(max(k_pause, best_k - step + 1), min(k_pause + n, best_k + step - 1) + 1):
        if (d := dist(k)) < best or (d == best and k > best_k):
            best_k, best = k, d
    return best_k
