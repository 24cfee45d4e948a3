"""Odometry: exact arc integration, M/C geometry, pose frames plus propagation, dead reckoning."""

from __future__ import annotations

import math

import pytest

from controller_service.service.odometry import Pose, PoseEstimator, axle_center, integrate_unicycle, mass_center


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
