"""Where the reference resumes after a stop (controller_service.service.resume): the search for the
sample nearest the robot does bounded work whatever the stop's length, gives short stops the sample
it always gave, and still finds the nearest sample after long ones."""

from __future__ import annotations

import math
import random

import pytest

from controller_service.law.reference import ConstantInputReference, Reference, paper_circle
from controller_service.law.types import ReferenceSample
from controller_service.service.resume import (
    COARSE_SAMPLES,
    MAX_EVALUATIONS,
    MAX_STOP_PERIODS,
    NEAR_PERIODS,
    nearest_sample,
    posture_distance,
)

T = 0.001
K_PAUSE = 1000
CIRCLE = paper_circle(0.25)  # v_r = 10 m/s, w_r = 10 rad/s: a lap is 628.3 periods of 1 ms
LINE = ConstantInputReference(10.0, 0.0, 0.25, 1.0, -2.0, 0.3)  # 1 cm per period, never back
REFERENCES = {"circle": CIRCLE, "line": LINE, "slow-circle": ConstantInputReference(0.5, 0.5, 0.05)}


class CountingReference:
    """A reference counting the samples taken of it."""

    def __init__(self, inner: Reference) -> None:
        self.inner, self.samples = inner, 0

    def sample(self, t_s: float) -> ReferenceSample:
        self.samples += 1
        return self.inner.sample(t_s)


def _nearest_sample_before(
    reference: Reference, k_pause: int, n: int, period_s: float, x_m: float, y_m: float, theta_rad: float
) -> int:
    """The search as it was before its work was bounded (coarse, then fine over 2 n / 200 samples)."""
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


def _pose(reference: Reference, k: int, rng: random.Random, noise: float) -> tuple[float, float, float]:
    """The posture of the reference sample k, perturbed by ``noise`` [m, rad] (standard deviation)."""
    s = reference.sample(k * T)
    return s.x_m + rng.gauss(0.0, noise), s.y_m + rng.gauss(0.0, noise), s.theta_rad + rng.gauss(0.0, noise)


def _one_sample(reference: Reference, k: int) -> float:
    """The posture distance the reference moves in one period from sample k."""
    s = reference.sample(k * T)
    return posture_distance(reference, (k + 1) * T, s.x_m, s.y_m, s.theta_rad)


def test_the_bound_is_a_constant() -> None:
    # The near window's worst (400 coarse + 1 fine at n = 399), plus the far window's coarse pass
    # and a descent of 2 (log2(2^53 / 200) + 1) levels: well within a 1 kHz period's work.
    assert MAX_EVALUATIONS <= 700
    assert NEAR_PERIODS == 20_000 and MAX_STOP_PERIODS == 2**53


@pytest.mark.parametrize("reference", ["circle", "line"])
@pytest.mark.parametrize("where", [0.0, 0.37, 1.0])
@pytest.mark.parametrize(
    "n",
    [10, 399, 400, 5_000, NEAR_PERIODS, NEAR_PERIODS + 1, 20_200, 10**5, 4_500_000, 108_000_000, 10**8, 2**53, 10**30],
    ids=lambda n: f"n={n}",
)
def test_the_search_takes_a_bounded_number_of_samples_whatever_the_stop(reference: str, where: float, n: int) -> None:
    # 4 500 000 and 108 000 000: a stop of 1 h and of 1 day at T = 1 ms, with the loop's 25 % margin.
    ref = REFERENCES[reference]
    x, y, theta = _pose(ref, K_PAUSE + int(where * min(n, 10**9)), random.Random(n), 0.01)
    counting = CountingReference(ref)
    k = nearest_sample(counting, K_PAUSE, n, T, x, y, theta)
    assert counting.samples <= MAX_EVALUATIONS
    assert K_PAUSE <= k <= K_PAUSE + min(n, MAX_STOP_PERIODS)


@pytest.mark.parametrize("reference", sorted(REFERENCES))
@pytest.mark.parametrize("n", [0, 1, 10, 75, 399, 400, 401, 1_234, 5_000, 19_999, NEAR_PERIODS], ids=lambda n: f"n={n}")
def test_a_stop_within_the_near_window_gives_the_sample_it_always_gave(reference: str, n: int) -> None:
    ref = REFERENCES[reference]
    rng = random.Random(n)
    for _ in range(5):
        x, y, theta = _pose(ref, K_PAUSE + rng.randint(-50, n + 50), rng, 0.05)
        assert nearest_sample(ref, K_PAUSE, n, T, x, y, theta) == _nearest_sample_before(ref, K_PAUSE, n, T, x, y, theta)


@pytest.mark.parametrize("noise", [0.0, 0.01])
@pytest.mark.parametrize("where", [0.0, 0.001, 0.25, 0.5, 0.9, 1.0])
@pytest.mark.parametrize("n", [NEAR_PERIODS + 1, 10**5, 1_256_700, 4_500_000, 10**8], ids=lambda n: f"n={n}")
def test_a_long_stop_on_the_circle_finds_the_nearest_posture(n: int, where: float, noise: float) -> None:
    # Every lap repeats the posture: any lap will do, and another lap's nearest sample is at most
    # half a period off the continuous minimum (the refinement's tolerance: half a sample's motion).
    # n = 1 256 700: a coarse step of 6 283 periods, 10 laps less 0.18 periods (aliasing).
    k_true = K_PAUSE + round(where * n)
    x, y, theta = _pose(CIRCLE, k_true, random.Random(n), noise)
    k = nearest_sample(CIRCLE, K_PAUSE, n, T, x, y, theta)
    nearest_by_k_true = min(posture_distance(CIRCLE, (k_true + j) * T, x, y, theta) for j in range(-20, 21))
    assert posture_distance(CIRCLE, k * T, x, y, theta) <= nearest_by_k_true + 0.5 * _one_sample(CIRCLE, k_true) + 1e-9


@pytest.mark.parametrize("noise", [0.0, 0.003])
@pytest.mark.parametrize("where", [0.0, 0.0001, 0.2, 0.5, 0.777, 0.9999, 1.0])
@pytest.mark.parametrize("n", [NEAR_PERIODS + 1, 10**5, 4_500_000, 108_000_000, 10**8], ids=lambda n: f"n={n}")
def test_a_long_stop_on_a_line_finds_the_nearest_sample_exactly(n: int, where: float, noise: float) -> None:
    # A line does not repeat: a robot that coasted through the stop is found where it is, to the
    # sample (the distance is unimodal along it, where the descent is exact).
    k_true = K_PAUSE + round(where * n)
    x, y, theta = _pose(LINE, k_true, random.Random(n), noise)
    candidates = [k for k in range(k_true - 10, k_true + 11) if K_PAUSE <= k <= K_PAUSE + n]
    expected = min(candidates, key=lambda k: (posture_distance(LINE, k * T, x, y, theta), -k))
    assert nearest_sample(LINE, K_PAUSE, n, T, x, y, theta) == expected


@pytest.mark.parametrize("reference", sorted(REFERENCES))
def test_a_robot_that_stood_still_or_coasted_through_a_long_stop_is_found(reference: str) -> None:
    ref, n = REFERENCES[reference], 4_500_000
    s = ref.sample(K_PAUSE * T)
    assert nearest_sample(ref, K_PAUSE, n, T, s.x_m, s.y_m, s.theta_rad) == K_PAUSE
    s = ref.sample((K_PAUSE + n) * T)
    k = nearest_sample(ref, K_PAUSE, n, T, s.x_m, s.y_m, s.theta_rad)
    assert k == K_PAUSE + n or (
        reference != "line" and posture_distance(ref, k * T, s.x_m, s.y_m, s.theta_rad) < 0.5 * _one_sample(ref, k)
    )


def test_a_stop_longer_than_any_is_searched_over_its_first_periods() -> None:
    s = LINE.sample(K_PAUSE * T)
    assert nearest_sample(LINE, K_PAUSE, 10**30, T, s.x_m, s.y_m, s.theta_rad) == K_PAUSE
    far = 1e15  # [m] along the line, beyond any sample searched: the last one is nearest
    k = nearest_sample(LINE, K_PAUSE, 10**30, T, far * math.cos(0.3), far * math.sin(0.3), 0.3)
    assert K_PAUSE + MAX_STOP_PERIODS - COARSE_SAMPLES <= k <= K_PAUSE + MAX_STOP_PERIODS
