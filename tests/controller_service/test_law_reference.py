"""The reference presets are exact solutions of the reference robot (7)."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import can_protocol
from controller_service.law import REFERENCE_PRESETS, make_reference
from controller_service.law.adaptive import wrap_angle
from controller_service.law.reference import ConstantInputReference, FigureEightReference

H = 1e-5  # central differences: error O(H^2)
TIMES = [0.0, 0.37, 1.9, 7.3, 18.1]
PLACEMENTS = [None, (0.1, -0.1, 0.1), (-3.0, 2.0, 2.5)]


def _z(sample):
    c, s = math.cos(sample.theta_rad), math.sin(sample.theta_rad)
    return sample.x_m * c + sample.y_m * s, -sample.x_m * s + sample.y_m * c


@pytest.mark.parametrize("pose0", PLACEMENTS)
@pytest.mark.parametrize("d_m", [0.25, -0.1])
@pytest.mark.parametrize("preset", sorted(REFERENCE_PRESETS))
def test_preset_satisfies_the_reference_robot_7(preset: str, d_m: float, pose0) -> None:
    ref = make_reference(preset, d_m, pose0)
    for t in TIMES:
        s, before, after = ref.sample(t), ref.sample(t - H), ref.sample(t + H)
        z1r, z2r = _z(s)
        (z1_before, z2_before), (z1_after, z2_after) = _z(before), _z(after)
        dz1r = (z1_after - z1_before) / (2 * H)
        dz2r = (z2_after - z2_before) / (2 * H)
        scale = 1.0 + abs(s.v_mps) + abs(s.w_radps) * (1.0 + abs(z1r) + abs(z2r))
        tol = 1e-6 * scale
        # (7): Z1r' = w_r Z2r + v_r, Z2r' = -w_r Z1r + d w_r, th_r' = w_r.
        assert dz1r == pytest.approx(s.w_radps * z2r + s.v_mps, abs=tol)
        assert dz2r == pytest.approx(-s.w_radps * z1r + d_m * s.w_radps, abs=tol)
        assert (after.theta_rad - before.theta_rad) / (2 * H) == pytest.approx(s.w_radps, abs=tol)
        # The sample's own derivatives are consistent with its trajectory.
        assert (after.x_m - before.x_m) / (2 * H) == pytest.approx(s.dx_mps, abs=tol)
        assert (after.y_m - before.y_m) / (2 * H) == pytest.approx(s.dy_mps, abs=tol)
        assert (after.v_mps - before.v_mps) / (2 * H) == pytest.approx(s.dv_mps2, abs=tol)
        assert (after.w_radps - before.w_radps) / (2 * H) == pytest.approx(s.dw_radps2, abs=tol)


@pytest.mark.parametrize("preset", sorted(REFERENCE_PRESETS))
def test_placement_sets_the_pose_at_t0(preset: str) -> None:
    s0 = make_reference(preset, 0.25, (1.5, -2.0, 0.7)).sample(0.0)
    assert (s0.x_m, s0.y_m, s0.theta_rad) == pytest.approx((1.5, -2.0, 0.7), abs=1e-12)


def test_circle_radius_and_straight_line_limit() -> None:
    circle = ConstantInputReference(0.5, 0.5, 0.0)
    center = (0.0, 1.0)  # C starts at the origin heading +x, turning left on a 1 m circle
    for t in TIMES:
        s = circle.sample(t)
        assert math.hypot(s.x_m - center[0], s.y_m - center[1]) == pytest.approx(1.0, abs=1e-12)
    line = ConstantInputReference(2.0, 0.0, 0.3)
    almost = ConstantInputReference(2.0, 1e-12, 0.3)
    assert line.sample(3.0).x_m == pytest.approx(6.0, abs=1e-12)  # M_r(0) is placed at the origin
    assert almost.sample(3.0).x_m == pytest.approx(line.sample(3.0).x_m, abs=1e-9)


def test_figure_eight_is_outside_theorem_1() -> None:
    ref = FigureEightReference(1.0, 20.0, 0.05)
    samples = [ref.sample(0.05 * k) for k in range(400)]
    assert min(s.v_mps for s in samples) > 0.0
    assert min(s.w_radps for s in samples) < 0.0 < max(s.w_radps for s in samples)
    end = ref.sample(20.0)
    assert (end.x_m, end.y_m) == pytest.approx((samples[0].x_m, samples[0].y_m), abs=1e-12)


def test_bad_reference_values() -> None:
    with pytest.raises(ValueError, match="period_s"):
        FigureEightReference(1.0, 0.0, 0.1)
    with pytest.raises(ValueError, match="v_r_mps"):
        ConstantInputReference(math.nan, 1.0, 0.1)
    with pytest.raises(ValueError, match="reference"):
        make_reference("spiral", 0.1)


WRAPS = {"law": wrap_angle, "protocol": can_protocol.wrap_angle}


@pytest.mark.parametrize("wrap", WRAPS.values(), ids=WRAPS.keys())
@pytest.mark.parametrize("angle", [0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 7.0, -7.0, 1000.1, -5e-324])
def test_wrap_angle_lands_in_half_open_interval(wrap: Callable[[float], float], angle: float) -> None:
    wrapped = wrap(angle)
    assert -math.pi < wrapped <= math.pi
    assert math.cos(wrapped) == pytest.approx(math.cos(angle), abs=1e-12)
    assert math.sin(wrapped) == pytest.approx(math.sin(angle), abs=1e-12)


@settings(max_examples=500, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False))
def test_law_and_protocol_wrap_angles_mean_the_same(angle: float) -> None:
    """One meaning of wrap_angle, (-pi, pi]: the law may not import the protocol nor the protocol the law."""
    assert wrap_angle(angle) == can_protocol.wrap_angle(angle)
