"""Where the reference resumes after a SAFE_STOP or incomplete sets: at the sample nearest the robot.

While the service is in SAFE_STOP, or RUNNING on incomplete sets (no pose known: a pose frame lost
for longer than odometry may bridge), the law is not updated and zero torque is commanded, but the
robot does not stop at once: it coasts (a frictionless robot on the paper's circle keeps following
it at zero torque) or brakes to a standstill. Resuming the reference where it paused puts it
behind a coasting robot by the length of the stop (at 10 m/s, 0.15 s of stop is 1.5 m); letting it
run on through the stop puts it ahead of a robot that stood still. Both are large posture errors
that the law then adapts on. ``nearest_sample`` resumes at the reference sample, among those the
stop spanned (k_pause .. k_pause + n), whose posture (x, y, theta of M_r) is nearest the robot's
M: the paused sample for a robot that stood still, the one a coasting robot has reached
otherwise. Ties go to the later sample (the reference keeps its time where it can).

The search runs in the recovering frame, so its work is bounded whatever the stop's length n (a
1 kHz loop must not block on a long stop): at most ``MAX_EVALUATIONS`` reference samples.

* **The near window**, the first ``NEAR_PERIODS`` periods of the stop (20 s at T = 1 ms), is
  searched as it always was: ``COARSE_SAMPLES`` coarse samples, then every sample between the
  best one's neighbours (exhaustive below 2 ``COARSE_SAMPLES`` periods). A stop no longer than
  that window gives exactly the sample it always gave. The window is longer than a lap of every
  shipped preset at T >= 1 ms (paper circle 0.63 s, slow circle 12.6 s, figure-eight 20 s), and a
  periodic reference repeats every posture each lap: on it, the near window alone finds the
  nearest posture of any stop, however long, to within the half period by which the nearest
  sample of another lap can be off (a later lap is as near; the far window may give one).
* **The far window**, the rest of a longer stop, matters for a reference that does not repeat (a
  straight line: a robot that coasted for an hour is kilometres on). ``COARSE_SAMPLES`` + 1
  evenly spread samples, then a descent from the best of them (probe +-h, move to the nearer,
  halve h) that finds the nearest sample exactly where the distance is unimodal between the
  best coarse sample's neighbours (a line, an arc shorter than a lap), in 2 (log2(n /
  ``COARSE_SAMPLES``) + 2) samples. Elsewhere it finds a local minimum no farther than the best
  coarse sample, as any bounded search must.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from controller_service.law.reference import Reference

COARSE_SAMPLES = 200
"""Samples of a coarse pass over a window; the fine pass searches around the best of them."""

NEAR_PERIODS = 100 * COARSE_SAMPLES
"""Periods at the start of the stop searched by coarse, then exhaustive fine pass (coarse step <= 100)."""

MAX_STOP_PERIODS = 2**53
"""A longer stop is searched over its first 2^53 periods (k exact as a float; 285 000 years at T = 1 ms)."""

MAX_EVALUATIONS = (2 * COARSE_SAMPLES + 1) + (COARSE_SAMPLES + 1) + 2 * (-(-MAX_STOP_PERIODS // COARSE_SAMPLES)).bit_length() + 2
"""Reference samples one ``nearest_sample`` evaluates at most, whatever n (the near window's
worst, a stop of 399 periods or of ``NEAR_PERIODS``, plus the far window's coarse pass and descent)."""


def posture_distance(reference: Reference, t_s: float, x_m: float, y_m: float, theta_rad: float) -> float:
    """||(e1, e2, e3)|| of (8) between the robot's M and the reference sample at ``t_s`` [s] (the
    rotation into the robot frame leaves the norm of (e1, e2) unchanged; e3 wrapped to (-pi, pi])."""
    ref = reference.sample(t_s)
    e3 = math.remainder(theta_rad - ref.theta_rad, 2.0 * math.pi)
    return math.sqrt((x_m - ref.x_m) ** 2 + (y_m - ref.y_m) ** 2 + e3 * e3)


def _coarse_fine(dist: Callable[[int], float], k_lo: int, n: int) -> tuple[int, float]:
    """(k, distance) nearest among k_lo .. k_lo + n: coarse with step n // ``COARSE_SAMPLES``, then
    every sample strictly between the best coarse sample's neighbours (at most 4 n / ``COARSE_SAMPLES``)."""
    step = max(1, n // COARSE_SAMPLES)
    best_k, best = k_lo, dist(k_lo)
    for k in range(k_lo + step, k_lo + n + 1, step):
        if (d := dist(k)) <= best:
            best_k, best = k, d
    for k in range(max(k_lo, best_k - step + 1), min(k_lo + n, best_k + step - 1) + 1):
        if (d := dist(k)) < best or (d == best and k > best_k):
            best_k, best = k, d
    return best_k, best


def _coarse_descent(dist: Callable[[int], float], k_lo: int, n: int) -> tuple[int, float]:
    """(k, distance) nearest among k_lo .. k_lo + n: ``COARSE_SAMPLES`` + 1 evenly spread samples,
    then a descent from the best: probe +-h, move to the nearest of the three, for h = 2^j .. 2, 1, 1
    with 2^j <= gap < 2^(j+1), gap the farthest a coarse neighbour lies. Where the distance is
    unimodal between the best coarse sample's neighbours, its minimum stays within 2 h of the
    descent before each level and within h after it, so the last level ends on it."""
    best_k, best = k_lo, dist(k_lo)
    previous = k_lo
    for i in range(1, COARSE_SAMPLES + 1):
        k = k_lo + i * n // COARSE_SAMPLES
        if k != previous and (d := dist(k)) <= best:
            best_k, best = k, d
        previous = k
    gap = -(-n // COARSE_SAMPLES)
    h = 1 << max(0, gap.bit_length() - 1)
    for _ in range(gap.bit_length() + 1):
        center = best_k
        for k in (center - h, center + h):
            if k_lo <= k <= k_lo + n and ((d := dist(k)) < best or (d == best and k > best_k)):
                best_k, best = k, d
        h = max(1, h // 2)
    return best_k, best


def nearest_sample(reference: Reference, k_pause: int, n: int, period_s: float, x_m: float, y_m: float, theta_rad: float) -> int:
    """The k in [k_pause, k_pause + n] whose sample at k ``period_s`` [s] is nearest the pose
    (``x_m``, ``y_m`` [m], ``theta_rad`` [rad]) of the robot's M, for a stop of ``n`` periods.

    The near window (the first ``NEAR_PERIODS``) by coarse and fine pass, as before; the far
    window (the rest, up to ``MAX_STOP_PERIODS``) by coarse pass and descent; the nearer of the
    two, the far one on a tie. At most ``MAX_EVALUATIONS`` samples of ``reference`` whatever n.
    """
    if n <= 0:
        return k_pause
    n = min(n, MAX_STOP_PERIODS)

    def dist(k: int) -> float:
        return posture_distance(reference, k * period_s, x_m, y_m, theta_rad)

    near_k, near = _coarse_fine(dist, k_pause, min(n, NEAR_PERIODS))
    if n <= NEAR_PERIODS:
        return near_k
    far_k, far = _coarse_descent(dist, k_pause + NEAR_PERIODS + 1, n - NEAR_PERIODS - 1)
    return far_k if far <= near else near_k
