"""Odometry: exact arc integration, M/C geometry, pose frames plus propagation, dead reckoning."""

from __future__ import annotations

import math

import pytest

from can_protocol import PoseMeasurement, quantize
from controller_service.service.odometry import (
    Pose,
    PoseEstimator,
    axle_center,
    integrate_unicycle,
    mass_center,
)


def euler(pose: Pose, v: float, w: float, dt: float, n: int = 20000) -> Pose:
    x, y, th = pose
    h = dt / n
    for _ in range(n):
        x, y, th = x + h * v * math.cos(th), y + h * v * math.sin(th), th + h * w
    return Pose(x, y, th)


@pytest.mark.parametrize(("v", "w", "dt"), [(1.0, 0.0, 0.5), (10.0, 10.0, 0.01), (0.5, -0.5, 2.0), (1.0, 1e-9, 1.0)])
def test_arc_matches_fine_integration(v: float, w: float, dt: float) -> None:
    start = Pose(0.3, -0.2, 0.7)
    exact, fine = integrate_unicycle(start, v, w, dt), euler(start, v, w, dt)
    assert all(math.isclose(a, b, abs_tol=1e-4 * max(1.0, v * dt)) for a, b in zip(exact, fine))


def test_mass_center_is_d_ahead_of_axle() -> None:
    c = Pose(1.0, 2.0, math.pi / 2)
    m = mass_center(c, 0.25)
    assert m.x_m == pytest.approx(1.0) and m.y_m == pytest.approx(2.25)
    assert axle_center(m, 0.25) == pytest.approx(c)


def test_frames_source_uses_the_frame_then_propagates_the_mass_center() -> None:
    est = PoseEstimator("frames", max_propagation_s=0.05)
    assert est.advance(1.0, 0.0, 0.01, 0.2) is None  # no pose frame yet
    est.on_pose_frame(Pose(0.0, 0.0, 0.0))
    assert est.advance(1.0, 0.5, 0.01, 0.2) == Pose(0.0, 0.0, 0.0)
    propagated = est.advance(1.0, 0.5, 0.01, 0.2)
    # M moves by (2): x' = v cos - d w sin, y' = v sin + d w cos (fine Euler on M itself).
    x, y, th, h = 0.0, 0.0, 0.0, 0.01 / 20000
    for _ in range(20000):
        x, y, th = (
            x + h * (math.cos(th) - 0.2 * 0.5 * math.sin(th)),
            y + h * (math.sin(th) + 0.2 * 0.5 * math.cos(th)),
            th + h * 0.5,
        )
    assert propagated == pytest.approx(Pose(x, y, th), abs=1e-8)


def test_frames_source_gives_up_after_max_propagation() -> None:
    est = PoseEstimator("frames", max_propagation_s=0.03)
    est.on_pose_frame(Pose(0.0, 0.0, 0.0))
    results = [est.advance(0.0, 0.0, 0.01, 0.2) for _ in range(6)]
    assert [r is not None for r in results] == [True, True, True, True, False, False]
    est.on_pose_frame(Pose(1.0, 1.0, 0.0))
    assert est.advance(0.0, 0.0, 0.01, 0.2) == Pose(1.0, 1.0, 0.0)


def test_pose_frames_are_unwrapped_next_to_the_running_heading() -> None:
    est = PoseEstimator("frames", max_propagation_s=1.0, initial_theta_hint_rad=4 * math.pi)
    est.on_pose_frame(Pose(0.0, 0.0, 0.1))
    assert est.advance(0.0, 0.0, 0.01, 0.0).theta_rad == pytest.approx(4 * math.pi + 0.1)
    est.advance(0.0, 100.0, 0.01, 0.0)  # turn +1 rad with the wheels
    est.on_pose_frame(Pose(0.0, 0.0, math.remainder(4 * math.pi + 2.1, 2 * math.pi)))
    assert est.advance(0.0, 100.0, 0.01, 0.0).theta_rad == pytest.approx(4 * math.pi + 2.1)


def test_odometry_source_dead_reckons_the_axle_and_places_m_with_d_hat() -> None:
    est = PoseEstimator("odometry", max_propagation_s=0.0, initial_axle_pose=Pose(0.0, 0.0, 0.0))
    est.on_pose_frame(Pose(5.0, 5.0, 1.0))  # ignored in odometry mode
    assert est.advance(1.0, 1.0, 0.001, 0.25) == pytest.approx(Pose(0.25, 0.0, 0.0))
    for _ in range(999):
        pose = est.advance(1.0, 1.0, 0.001, 0.25)
    axle = integrate_unicycle(Pose(0.0, 0.0, 0.0), 1.0, 1.0, 0.999)
    assert pose == pytest.approx(mass_center(axle, 0.25), abs=1e-9)


def test_odometry_source_needs_an_initial_pose() -> None:
    with pytest.raises(ValueError, match="initial_axle_pose"):
        PoseEstimator("odometry", 0.0)


# ------------------------------------------------------------------------------------------------
# The fit of d between pose frames (pose.odometry_offset = "fitted").

FRAME_EVERY = 10
"""Feedback sets per pose frame (the protocol's 100 Hz pose at 1 kHz control)."""
BOUNDS_M = (0.0, 0.75)


def drive_circle(
    est: PoseEstimator, d_m: float, w_radps: float, sets: int, d_hat_m: float = 0.2, glitch_at: int | None = None
) -> list[float]:
    """Drive C at 1 m/s and ``w_radps`` for ``sets`` feedback sets at 1 kHz, a pose frame of M (at
    the protocol's resolution) every FRAME_EVERY sets, one of them off by 2 cm at set ``glitch_at``;
    the distances [m] between the estimator's M and the true M at the sets between frames."""
    axle, errors = Pose(0.0, 0.0, 0.0), []
    for k in range(sets):
        axle = integrate_unicycle(axle, 1.0, w_radps, 0.001) if k else axle
        m = mass_center(axle, d_m)
        if k % FRAME_EVERY == 0:
            frame = quantize(PoseMeasurement(m.x_m + (0.02 if k == glitch_at else 0.0), m.y_m, m.theta_rad))
            est.on_pose_frame(Pose(frame.x_m, frame.y_m, frame.theta_rad))
        pose = est.advance(1.0, w_radps, 0.001, d_hat_m)
        assert pose is not None
        if k % FRAME_EVERY:
            errors.append(math.hypot(pose.x_m - m.x_m, pose.y_m - m.y_m))
    return errors


@pytest.mark.parametrize("d_m", [0.05, 0.25, 0.6])
def test_the_fit_finds_d_and_places_m_between_frames(d_m: float) -> None:
    """On a turn of 8 rad/s, M placed with d_hat = 0.2 is off by up to |d - d_hat| x 0.072 rad between
    frames; with d fitted to the frames and the wheels, by the pose's resolution."""
    fitted = PoseEstimator("frames", max_propagation_s=0.1, offset_bounds_m=BOUNDS_M)
    errors = drive_circle(fitted, d_m, 8.0, 2000)
    assert fitted.fitted_offset_m == pytest.approx(d_m, abs=1e-3)
    assert fitted.offset_fit.pairs == 199 and fitted.offset_fit.rejected == 0
    assert max(errors[-900:]) < 1.5e-3  # the protocol's 1 mm pose resolution
    with_d_hat = drive_circle(PoseEstimator("frames", max_propagation_s=0.1), d_m, 8.0, 2000)
    assert max(with_d_hat[-900:]) > 0.8 * abs(d_m - 0.2) * 8.0 * 0.009


def test_until_turns_excite_the_fit_m_is_placed_with_d_hat() -> None:
    """Driving straight tells nothing of d: M stays where d_hat puts it, as without the fit."""
    fitted = PoseEstimator("frames", max_propagation_s=0.1, offset_bounds_m=BOUNDS_M)
    plain = PoseEstimator("frames", max_propagation_s=0.1)
    assert drive_circle(fitted, 0.25, 0.0, 500) == drive_circle(plain, 0.25, 0.0, 500)
    assert fitted.fitted_offset_m is None and fitted.offset_m(0.2) == 0.2
    assert fitted.offset_fit.pairs == 49 and fitted.offset_fit.sum_gg < 1e-12


def test_a_pose_frame_no_admissible_d_explains_is_not_fitted() -> None:
    """A frame 2 cm off (a localization glitch) leaves both of its pairs unexplained: they are counted, not fitted."""
    est = PoseEstimator("frames", max_propagation_s=0.1, offset_bounds_m=BOUNDS_M)
    drive_circle(est, 0.25, 8.0, 2000, glitch_at=1000)
    assert est.offset_fit.rejected == 2 and est.offset_fit.pairs == 197
    assert est.fitted_offset_m == pytest.approx(0.25, abs=1e-3)


def test_the_fit_stays_within_the_bounds() -> None:
    """A d beyond the bounds (here the law's projection to [0, 0.2]) is fitted at the bound."""
    est = PoseEstimator("frames", max_propagation_s=0.1, offset_bounds_m=(0.0, 0.2))
    drive_circle(est, 0.25, 2.0, 8000)
    assert est.offset_fit.rejected == 0 and est.fitted_offset_m == 0.2


def test_no_pair_spans_a_feedback_gap_or_a_frame_older_than_max_propagation() -> None:
    est = PoseEstimator("frames", max_propagation_s=0.015, offset_bounds_m=BOUNDS_M)
    drive_circle(est, 0.25, 8.0, 100)
    fit = est.offset_fit
    assert fit.pairs == 9

    def frame_then(sets: int) -> None:
        est.on_pose_frame(Pose(1.0, 1.0, 1.0))
        for _ in range(sets):
            est.advance(1.0, 8.0, 0.001, 0.2)

    est.on_feedback_gap(keep_pending=False)
    frame_then(20)  # the first frame after the gap starts no pair ...
    assert est.offset_fit == fit
    frame_then(2)  # ... nor does the next, 20 ms on (past max_propagation_s)
    frame_then(1)  # ... the next, 2 ms on, does
    assert est.offset_fit.pairs + est.offset_fit.rejected == fit.pairs + 1
    frame_then(1)  # a frame at the very next set (nothing propagated since the last) gives none
    frame_then(1)
    assert est.offset_fit.pairs + est.offset_fit.rejected == fit.pairs + 1


def test_offset_bounds_must_be_ordered() -> None:
    with pytest.raises(ValueError, match="offset_bounds_m"):
        PoseEstimator("frames", max_propagation_s=0.1, offset_bounds_m=(0.5, 0.1))
