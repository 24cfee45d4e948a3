"""The ``[drive.cia402]`` section's checks (``Cia402Config``): the heartbeat timeout against the
drives' heartbeat period, the velocity unit's bounds, the EDS read when the config is loaded (a bad
one is exit code 2 before the bus is opened), and the exact interpolation period 0x60C2."""

from __future__ import annotations

import configparser
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from controller_service.law.validation import ValidationError
from controller_service.service.config import Cia402Config, ServiceConfig
from controller_service.service.drives.cia402 import shipped_eds


def load(**cia402: Any) -> Cia402Config:
    config: Cia402Config = ServiceConfig.from_dict({"drive": {"profile": "cia402", "cia402": cia402}}).drive.cia402
    return config


def refused(**cia402: Any) -> ValidationError:
    with pytest.raises(ValidationError) as error:
        load(**cia402)
    return error.value


# -- heartbeat ------------------------------------------------------------------------------------


@pytest.mark.parametrize(("period_s", "timeout_s"), [(1.0, 0.35), (0.35, 0.35), (0.1, 0.1), (2.0, 1.999)])
def test_a_heartbeat_timeout_not_above_the_drives_heartbeat_period_is_refused(period_s: float, timeout_s: float) -> None:
    error = refused(drive_heartbeat_period_s=period_s, heartbeat_timeout_s=timeout_s)
    assert error.field == "drive.cia402.heartbeat_timeout_s" and error.value == timeout_s
    assert error.allowed == f"> drive_heartbeat_period_s = {period_s} (and <= 60)"


@pytest.mark.parametrize(("period_s", "timeout_s"), [(0.1, 0.35), (1.0, 1.5), (0.001, 0.0011)])
def test_a_heartbeat_timeout_above_the_period_is_accepted(period_s: float, timeout_s: float) -> None:
    config = load(drive_heartbeat_period_s=period_s, heartbeat_timeout_s=timeout_s)
    assert (config.drive_heartbeat_period_s, config.heartbeat_timeout_s) == (period_s, timeout_s)


# -- velocity unit --------------------------------------------------------------------------------


@pytest.mark.parametrize("units", [1e-320, 5e-324, 1e-4, 0.0, -60.0, 1.1e9])
def test_a_velocity_unit_outside_its_range_is_refused(units: float) -> None:
    error = refused(velocity_units_per_rev_s=units)
    assert error.field == "drive.cia402.velocity_units_per_rev_s"
    assert error.allowed == "a finite number in [0.001, 1000000000]"


@pytest.mark.parametrize("units", [1e-3, 0.06, 60.0, 4096.0, 1e9])
def test_a_velocity_unit_in_range_is_accepted(units: float) -> None:
    assert load(velocity_units_per_rev_s=units).velocity_units_per_rev_s == units


# -- EDS ------------------------------------------------------------------------------------------


def shipped_sections() -> configparser.RawConfigParser:
    parser = configparser.RawConfigParser()
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read(shipped_eds())
    return parser


def without(*sections: str) -> Callable[[Path], Path]:
    """A maker of the shipped EDS without ``sections`` (``1801*``: the object and its sub-indices)."""

    def make(tmp_path: Path) -> Path:
        parser = shipped_sections()
        for section in sections:
            names = [s for s in parser.sections() if s.startswith(section[:-1])] if section.endswith("*") else [section]
            assert names and all(parser.remove_section(name) for name in names), section
        out = tmp_path / "drive.eds"
        with out.open("w") as file:
            parser.write(file)
        return out

    return make


def written(content: str | bytes, name: str = "drive.eds") -> Callable[[Path], Path]:
    def make(tmp_path: Path) -> Path:
        out = tmp_path / name
        out.write_bytes(content.encode() if isinstance(content, str) else content)
        return out

    return make


def as_variable(index: str) -> Callable[[Path], Path]:
    """The shipped EDS with the record/array ``index`` declared a plain variable (ObjectType 0x7)."""

    def make(tmp_path: Path) -> Path:
        parser = shipped_sections()
        parser.set(index, "ObjectType", "0x7")
        out = tmp_path / "drive.eds"
        with out.open("w") as file:
            parser.write(file)
        return out

    return make


@pytest.mark.parametrize(
    ("make", "settings", "says"),
    [
        (written("garbage\n"), {}, "MissingSectionHeaderError"),
        (written("[FileInfo]\nFileName=x.eds\n[DeviceInfo]\nVendorName=x\n"), {}, "missing: 0x6502 supported drive modes"),
        (written("[1000]\n[1000]\n"), {}, "DuplicateSectionError"),
        (written(b"\xff\xfe[\x001\x000\x000\x000\x00]\x00", "utf16.eds"), {}, "does not read as one"),
        (written("[6041]\nParameterName=Statusword\n", "drive.txt"), {}, "a name ending in .eds or .dcf"),
        (without("6071"), {}, "missing: 0x6071 target torque"),
        (without("6502"), {}, "missing: 0x6502 supported drive modes"),
        (without("60C2sub2"), {}, "missing: 0x60C2:02 interpolation time index"),
        (without("1A00sub2"), {}, "missing: 0x1A00:02 TPDO1 mapping entry 2"),
        (without("6076"), {}, "missing: 0x6076 rated torque"),
        (without("6064"), {}, "missing: 0x6064 position actual value"),
        (without("1801*"), {}, "missing: 0x1801:01 TPDO2 COB-ID"),
        (without("1601"), {}, "sub-index sections have their index's section: none for [1601]"),
        (as_variable("1016"), {}, "missing: 0x1016:01 consumer heartbeat time"),
    ],
)
def test_an_eds_without_what_the_profile_uses_is_refused_when_loaded(
    make: Callable[[Path], Path], settings: dict[str, Any], says: str, tmp_path: Path
) -> None:
    eds = make(tmp_path)
    error = refused(eds=str(eds), **settings)
    assert error.field == "drive.cia402.eds" and error.value == str(eds)
    assert says in error.allowed


@pytest.mark.parametrize(
    ("make", "settings"),
    [
        (without(), {}),
        (without("6076"), {"rated_torque_mNm": 1500}),  # configured: 0x6076 is not read
        (without("6064"), {"position_pdo": False}),  # not mapped
        (without("1401*", "1601*"), {}),  # no RPDO2 at all
        (without("1801*", "1A01*", "6064"), {"position_pdo": False}),  # no TPDO2 at all
    ],
)
def test_an_eds_with_what_the_profile_uses_is_accepted(
    make: Callable[[Path], Path], settings: dict[str, Any], tmp_path: Path
) -> None:
    eds = make(tmp_path)
    assert load(eds=str(eds), **settings).eds == str(eds)


def test_the_shipped_eds_describes_every_object_the_profile_uses() -> None:
    for settings in ({}, {"position_pdo": False}, {"rated_torque_mNm": 1000}):
        assert load(eds=shipped_eds(), **settings).eds == shipped_eds()


@pytest.mark.parametrize("eds", [written("garbage\n"), written("[FileInfo]\nFileName=x.eds\n[DeviceInfo]\nVendorName=x\n")])
def test_a_bad_eds_exits_2_before_the_bus_is_opened(eds: Callable[[Path], Path], tmp_path: Path, run_service) -> None:
    """The documented exit for a bad config (controller_service/service/cli.py): 2, one line naming
    the key, no traceback; the bus (an interface that does not exist) is never opened."""
    path = eds(tmp_path)
    done = run_service(
        f"""
[bus]
interface = "no-such-interface-{uuid.uuid4().hex[:8]}"

[drive]
profile = "cia402"

[drive.cia402]
eds = "{path}"
"""
    )
    assert done.returncode == 2, done.stderr
    assert "config error: drive.cia402.eds" in done.stderr and "Traceback" not in done.stderr + done.stdout
    assert "bus_open_failed" not in done.stdout + done.stderr


# -- interpolation period 0x60C2 ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("period_s", "encoded"),
    [
        (0.001, (10, -4)),
        (0.002, (20, -4)),
        (0.0025, (25, -4)),
        (0.01, (100, -4)),
        (0.0255, (255, -4)),
        (0.03, (30, -3)),
        (0.255, (255, -3)),
        (0.00125, (125, -5)),
        (0.0001, (1, -4)),
        (0.00005, (50, -6)),
        (0.5, (50, -2)),
        (1.0, (100, -2)),
        (0.1 * 0.3, (30, -3)),  # 0.030000000000000002: within float rounding
    ],
)
def test_the_interpolation_period_is_encoded_exactly(period_s: float, encoded: tuple[int, int]) -> None:
    mantissa, index = Cia402Config.interpolation_period(period_s) or (0, 0)
    assert (mantissa, index) == encoded
    assert mantissa * 10.0**index == pytest.approx(period_s, rel=1e-12)
    assert Cia402Config.check_control_period(period_s) == encoded


@pytest.mark.parametrize("period_s", [0.0256, 0.256, 1 / 300, 0.0012345, 0.2555, 1e-200, 0.0, -0.001, float("nan"), float("inf")])
def test_a_period_0x60c2_cannot_carry_is_refused_naming_control_period(period_s: float) -> None:
    assert Cia402Config.interpolation_period(period_s) is None
    with pytest.raises(ValidationError) as error:
        Cia402Config.check_control_period(period_s)
    assert error.value.field == "control.period_s" and "cia402" in error.value.allowed


@pytest.mark.parametrize(("profile", "refused"), [("cia402", True), ("native", False), ("odrive", False)])
def test_the_service_config_refuses_a_period_0x60c2_cannot_carry_only_for_cia402(profile: str, refused: bool) -> None:
    """Refused with the config (exit 2 before the bus is opened), not when the drives are built."""
    data = {"control": {"period_s": 0.0256}, "safety": {"max_feedback_age_s": 0.05}, "drive": {"profile": profile}}
    if refused:
        with pytest.raises(ValidationError) as error:
            ServiceConfig.from_dict(data)
        assert error.value.field == "control.period_s"
    else:
        assert ServiceConfig.from_dict(data).control.period_s == 0.0256
