"""The one validation module: one error type, one message format, one range check, one key check."""

from __future__ import annotations

import math
import pickle

import pytest

from controller_service.law import AdaptiveConfig, KnownOffsetConfig
from controller_service.law.validation import (
    ValidationError,
    check_choice,
    check_keys,
    check_real,
    check_table,
    check_vector,
    format_error,
)

REFUSED = [  # (value, bounds, what the error says is allowed)
    (True, {}, "a finite number"),  # TOML true is not 1
    ("1", {}, "a finite number"),
    (None, {}, "a finite number"),
    ([1.0], {}, "a finite number"),
    (math.nan, {}, "a finite number"),
    (math.inf, {}, "a finite number"),
    (-math.inf, {"allow_inf": True}, "a finite number (inf = off)"),  # only +inf means "off"
    (10**400, {}, "a finite number"),  # OverflowError in float() and math.isfinite
    (10**400, {"lo": 0, "hi": 1_000_000, "integer": True}, "an integer in [0, 1000000]"),
    (2.5, {"integer": True}, "an integer"),
    (0.0, {"lo": 0.0, "lo_open": True}, "a finite number > 0"),
    (1.0, {"hi": 1.0, "hi_open": True}, "a finite number < 1"),
    (-1, {"lo": 0}, "a finite number >= 0"),
]


@pytest.mark.parametrize(("value", "bounds", "allowed"), REFUSED, ids=[f"{v!r:.20}-{b}" for v, b, _ in REFUSED])
def test_check_real_refuses(value: object, bounds: dict, allowed: str) -> None:
    with pytest.raises(ValidationError) as info:
        check_real("x_m", value, **bounds)
    assert (info.value.field, info.value.allowed) == ("x_m", allowed)
    assert info.value.value is value
    assert str(info.value) == format_error("x_m", value, allowed)
    assert len(str(info.value)) < 200  # a 400-digit integer is shortened


@pytest.mark.parametrize(
    ("value", "bounds", "expected"),
    [(1, {}, 1.0), (math.inf, {"lo": 0.0, "lo_open": True, "allow_inf": True}, math.inf), (7, {"integer": True}, 7)],
)
def test_check_real_normalizes(value: object, bounds: dict, expected: float) -> None:
    out = check_real("x", value, **bounds)
    assert out == expected and type(out) is type(expected)


def test_message_format_and_paths() -> None:
    error = ValidationError("k1", -2.0, "a finite number > 0").within("gains").within("controller")
    assert (error.field, error.value) == ("controller.gains.k1", -2.0)
    assert str(error) == "controller.gains.k1 = -2.0 is out of range: allowed a finite number > 0"
    assert ValidationError("[1]", 0.0, "x").within("phi_hat0").field == "phi_hat0[1]"
    copy = pickle.loads(pickle.dumps(error))  # crosses process boundaries (sweeps) intact
    assert (copy.field, copy.value, copy.allowed) == (error.field, error.value, error.allowed)


def test_key_table_choice_vector_checks() -> None:
    with pytest.raises(ValidationError) as info:
        check_keys({"r_m": 1.0, "speed": 2}, ["r_m", "R_m"], prefix="geometry")
    assert info.value.field == "geometry.speed" and "r_m, R_m" in info.value.allowed
    with pytest.raises(ValidationError, match="a table"):
        check_table("bus", [1])
    with pytest.raises(ValidationError):
        check_choice("kind", [1], ["adaptive"])  # unhashable: refused, not a TypeError
    with pytest.raises(ValidationError):
        check_choice("flag", 1, [True])  # 1 == True but not the same choice
    with pytest.raises(ValidationError) as info:
        check_vector("phi_hat0", [1.0, math.nan, 2.0])
    assert info.value.field == "phi_hat0[1]"


@pytest.mark.parametrize(
    ("cls", "data", "field"),
    [
        (AdaptiveConfig, {"gains": {"k1": -1.0}}, "gains.k1"),
        (AdaptiveConfig, {"gains": {"gamma": 5}}, "gains.gamma"),
        (AdaptiveConfig, {"gains": {"k1": True}}, "gains.k1"),
        (AdaptiveConfig, {"geometry": 5}, "geometry"),
        (AdaptiveConfig, {"robust": [1, 2]}, "robust"),
        (AdaptiveConfig, {"projection": 7}, "projection"),
        (AdaptiveConfig, {"tau_max_Nm": True}, "tau_max_Nm"),
        (AdaptiveConfig, {"d_hat0_m": 10**400}, "d_hat0_m"),
        (AdaptiveConfig, {"projection": {"phi_min": [0.0, "a", 0.0]}}, "projection.phi_min[1]"),
        (KnownOffsetConfig, {"law": {"geometry": {"R_m": 0}}}, "law.geometry.R_m"),
        (KnownOffsetConfig, {"law": 3}, "law"),
    ],
)
def test_law_errors_carry_the_path_within_the_table(cls: type, data: dict, field: str) -> None:
    with pytest.raises(ValidationError) as info:
        cls.from_dict(data)
    assert info.value.field == field
