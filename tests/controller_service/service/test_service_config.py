"""ServiceConfig: the example file parses, every bad key or value is refused with the key named."""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import tomllib
from pathlib import Path

import pytest

from controller_service.law.params import AdaptiveConfig, FierroLewisConfig, KnownOffsetConfig
from controller_service.law.validation import ValidationError
from controller_service.service import toml_text
from controller_service.service.config import ServiceConfig

REPO = Path(__file__).resolve().parents[3]
EXAMPLE = REPO / "packaging" / "service.toml"
SHIPPED_EDS = REPO / "controller_service" / "service" / "drives" / "cia402_drive.eds"


def test_example_file_parses_and_sets_every_section() -> None:
    config = ServiceConfig.from_toml(EXAMPLE)
    text = EXAMPLE.read_text()
    for section in (*ServiceConfig.SECTIONS, "controller"):
        assert f"[{section}]" in text
    defaults = ServiceConfig()
    for name in ServiceConfig.SECTIONS:
        section = getattr(defaults, name)
        for f in dataclasses.fields(section):
            value = getattr(section, f.name)
            if dataclasses.is_dataclass(value):  # a sub-table, e.g. [drive.odrive]
                assert f"[{name}.{f.name}]" in text
                keys = [(f"{name}.{f.name}.{g.name}", g.name) for g in dataclasses.fields(value)]
            else:
                keys = [(f"{name}.{f.name}", f.name)]
            for dotted, key in keys:
                assert f"{key} =" in text, f"{dotted} is not documented in {EXAMPLE.name}"
    assert config.bus.interface == "socketcan"


def test_the_example_shows_the_defaults_but_where_a_comment_names_the_default() -> None:
    """packaging/service.toml: "a missing key takes the default shown here", but for the keys whose
    comment names their default (the ones a robot sets for itself)."""
    defaults = ServiceConfig().to_dict()
    differing = []
    section: list[str] = []
    for line in EXAMPLE.read_text().splitlines():
        if header := re.fullmatch(r"\[([\w.]+)\]\s*(#.*)?", line):
            section = header.group(1).split(".")
        elif key := re.match(r"(\w+) = ", line):
            path = [*section, key.group(1)]
            value = functools.reduce(lambda table, k: table[k], path, tomllib.loads(EXAMPLE.read_text()))
            default = functools.reduce(lambda table, k: table.get(k, {}), path[:-1], defaults).get(path[-1])
            equivalent = path[-1] == "gamma" and value == [1.0, 1.0, 1.0]  # the diagonal of the default identity
            if value != default and not equivalent:
                differing.append(".".join(path))
                assert "default" in line.partition("#")[2], f"{'.'.join(path)} = {value!r}, default {default!r}: say so"
    assert differing == ["bus.interface", "bus.channel", "control.reference", "controller.tau_max_Nm"]


def test_defaults_without_any_table() -> None:
    config = ServiceConfig.from_dict({})
    assert isinstance(config.controller, AdaptiveConfig)
    assert config.control.period_s == 0.001
    assert config.pose.source == "frames"


@pytest.mark.parametrize(
    ("kind", "table", "expected_type", "d_hat0"),
    [
        ("adaptive", {"d_hat0_m": 0.1}, AdaptiveConfig, 0.1),
        ("known-offset", {"d_m": 0.3}, KnownOffsetConfig, 0.3),
        ("fierro-lewis", {"d_m": 0.2, "geometry": {"r_m": 0.1}}, FierroLewisConfig, 0.2),
    ],
)
def test_controller_kinds(kind: str, table: dict, expected_type: type, d_hat0: float) -> None:
    config = ServiceConfig.from_dict({"controller": {"kind": kind, **table}})
    assert isinstance(config.controller, expected_type)
    assert config.d_hat0_m == d_hat0


@pytest.mark.parametrize(
    ("data", "bounds"),
    [
        ({}, (0.0, 0.75)),
        ({"controller": {"projection": {"d_min_m": 0.05, "d_max_m": 0.4}}}, (0.05, 0.4)),
        ({"controller": {"kind": "known-offset", "d_m": 0.3}}, (0.0, 0.75)),
        ({"pose": {"odometry_offset": "d_hat"}}, None),
        ({"pose": {"source": "odometry"}}, None),
        ({"controller": {"kind": "fierro-lewis", "d_m": 0.2}}, None),
    ],
    ids=["default", "law-bounds", "known-offset", "d_hat", "dead-reckoning", "no-bounds-of-d"],
)
def test_the_odometry_fits_d_within_the_laws_bounds(data: dict, bounds: tuple[float, float] | None) -> None:
    assert ServiceConfig.from_dict(data).odometry_offset_bounds_m == bounds


@pytest.mark.parametrize(
    "data",
    [
        {},
        tomllib.loads(EXAMPLE.read_text()),
        {"controller": {"kind": "known-offset", "d_m": 0.3}},
        {"controller": {"kind": "fierro-lewis", "d_m": 0.2, "geometry": {"r_m": 0.1}}},
        {"controller": {"preset": "tuned", "gains": {"k1": 3}}, "control": {"reference": "figure-eight"}},
        {"drive": {"profile": "odrive", "odrive": {"node_id_right": 3, "gear_ratio": 9.5, "direction_left": -1}}},
        {"drive": {"profile": "cia402", "cia402": {"eds": str(SHIPPED_EDS), "position_pdo": False}}},
        {"protocol": {"base_id": 0x300, "max_delta_counter": 3}, "bus": {"bitrate": 500_000}},
        {"logging": {"frame_log": "/var/log/controller-service/frames.log"}, "supervisor": {"max_posture_error": 0.5}},
        {"safety": {"feedback_timeout_s": 1}, "pose": {"source": "odometry"}},
    ],
    ids=["defaults", "example", "known-offset", "fierro-lewis", "preset", "odrive", "cia402", "protocol", "logs", "ints"],
)
def test_to_dict_written_as_toml_is_a_config_file_of_the_same_config(data: dict) -> None:
    config = ServiceConfig.from_dict(data)
    table = config.to_dict()
    assert ServiceConfig.from_dict(tomllib.loads(toml_text.dumps(table))) == config
    assert list(table) == ["controller", *ServiceConfig.SECTIONS]
    for name in ServiceConfig.SECTIONS:  # every key, defaults included; only the unset ones left out
        section = getattr(config, name)
        for f in dataclasses.fields(section):
            assert (f.name in table[name]) == (getattr(section, f.name) is not None), f"{name}.{f.name}"


def test_to_dict_writes_the_keys_that_default_to_off_as_inf() -> None:
    table = ServiceConfig().to_dict()
    assert table["controller"]["tau_max_Nm"] == math.inf and table["supervisor"]["max_posture_error"] == math.inf
    assert "inf" in toml_text.dumps(table)


def test_integer_accepted_for_float_field() -> None:
    config = ServiceConfig.from_dict({"safety": {"feedback_timeout_s": 1}})
    assert config.safety.feedback_timeout_s == 1.0 and isinstance(config.safety.feedback_timeout_s, float)


BAD = [
    ({"nonsense": {}}, "nonsense"),
    ({"bus": {"speed": 500000}}, "bus.speed"),
    ({"bus": {"bitrate": 0}}, "bus.bitrate"),
    ({"bus": {"bitrate": 2_000_000}}, "bus.bitrate"),
    ({"bus": {"bitrate": "fast"}}, "bus.bitrate"),
    ({"bus": {"channel": 0}}, "bus.channel"),
    ({"bus": "can0"}, "bus"),
    ({"protocol": {"base_id": 0x7FF}}, "protocol.base_id"),
    ({"protocol": {"base_id": -1}}, "protocol.base_id"),
    ({"protocol": {"max_delta_counter": 0}}, "protocol.max_delta_counter"),
    ({"protocol": {"max_delta_counter": 15}}, "protocol.max_delta_counter"),
    ({"control": {"period_s": 0.0}}, "control.period_s"),
    ({"control": {"period_s": -0.001}}, "control.period_s"),
    ({"control": {"period_s": math.nan}}, "control.period_s"),
    ({"control": {"period_s": math.inf}}, "control.period_s"),
    ({"control": {"period_s": True}}, "control.period_s"),
    ({"control": {"period_s": 1e-310}}, "control.period_s"),  # subnormal: would overflow the supervisor's rates
    ({"control": {"period_s": 5e-5}}, "control.period_s"),
    ({"drive": {"odrive": {"gear_ratio": 1e-310}}}, "drive.odrive.gear_ratio"),  # a zero torque times an infinite scale is NaN
    ({"drive": {"cia402": {"gear_ratio": 0.001}}}, "drive.cia402.gear_ratio"),
    ({"control": {"check_period": 1}}, "control.check_period"),
    ({"control": {"period_tolerance": 0.0}}, "control.period_tolerance"),
    ({"control": {"reference": "square"}}, "control.reference"),
    ({"control": {"heartbeat_period_s": 0.0}}, "control.heartbeat_period_s"),
    ({"control": {"rate_hz": 1000}}, "control.rate_hz"),
    ({"pose": {"source": "gps"}}, "pose.source"),
    ({"pose": {"max_propagation_s": -1.0}}, "pose.max_propagation_s"),
    ({"pose": {"odometry_offset": "true"}}, "pose.odometry_offset"),
    ({"pose": {"initial_theta_rad": math.nan}}, "pose.initial_theta_rad"),
    ({"safety": {"feedback_timeout_s": 0.0}}, "safety.feedback_timeout_s"),
    ({"safety": {"feedback_timeout_s": 0.0005}}, "safety.feedback_timeout_s"),
    ({"safety": {"max_rejected_in_window": -1}}, "safety.max_rejected_in_window"),
    ({"safety": {"max_rejected_in_window": 2.5}}, "safety.max_rejected_in_window"),
    ({"safety": {"reject_window_s": 0.0}}, "safety.reject_window_s"),
    ({"safety": {"recovery_sets": 0}}, "safety.recovery_sets"),
    ({"safety": {"allow_recovery": "yes"}}, "safety.allow_recovery"),
    ({"safety": {"send_timeout_s": 1.0}}, "safety.send_timeout_s"),
    ({"logging": {"format": "xml"}}, "logging.format"),
    ({"logging": {"level": "verbose"}}, "logging.level"),
    ({"logging": {"status_interval_s": 0.001}}, "logging.status_interval_s"),
    ({"logging": {"frame_log": "frames.txt"}}, "logging.frame_log"),
    ({"controller": {"kind": "pid"}}, "controller.kind"),
    ({"controller": "adaptive"}, "controller"),
    ({"controller": {"d_hat0_m": math.nan}}, "controller.d_hat0_m"),
    ({"controller": {"gains": {"k1": -2.0}}}, "controller.gains.k1"),
    ({"controller": {"gains": {"k7": 1.0}}}, "controller.gains.k7"),
    ({"controller": {"geometry": {"r_m": 0.0}}}, "controller.geometry.r_m"),
    ({"controller": {"kind": "known-offset", "law": {"tau_max_Nm": -1.0}}}, "controller.law.tau_max_Nm"),
    ({"controller": {"kind": "fierro-lewis", "m_kg": 0.0}}, "controller.m_kg"),
]


@pytest.mark.parametrize(("data", "key"), BAD, ids=[key for _, key in BAD])
def test_bad_config_names_the_key(data: dict, key: str) -> None:
    with pytest.raises(ValidationError) as info:
        ServiceConfig.from_dict(data)
    assert info.value.field == key
    assert str(info.value).startswith(f"{key} = ")


@pytest.mark.parametrize(
    ("data", "value", "allowed"),
    [
        ({"control": {"period_s": 2.0}}, 2.0, "a finite number in [0.0001, 1]"),
        ({"bus": {"bitrate": 0}}, 0, "an integer in [1, 1000000]"),  # every digit of an integer bound
        ({"drive": {"cia402": {"rated_torque_mNm": 1 << 32}}}, 1 << 32, "an integer in [0, 4294967295]"),
        ({"logging": {"status_interval_s": 0.001}}, 0.001, "0 (off) or a finite number in [0.01, 86400]"),
        ({"drive": {"odrive": {"gear_ratio": 0.0}}}, 0.0, "a finite number in [0.01, 1000]"),
        # A value of the wrong type is told the range too, as the range check words it:
        ({"control": {"period_s": "fast"}}, "fast", "a finite number in [0.0001, 1]"),
        ({"bus": {"bitrate": "1M"}}, "1M", "an integer in [1, 1000000]"),
        ({"safety": {"max_rejected_in_window": 2.5}}, 2.5, "an integer in [0, 1000000]"),
        ({"logging": {"frame_log_max_bytes": "1G"}}, "1G", "0 (no rotation) or an integer in [4096, 2**40]"),
        ({"drive": {"odrive": {"direction_left": "-1"}}}, "-1", "1 or -1"),
        ({"control": {"check_period": 1}}, 1, "true or false"),
        ({"control": {"period_s": math.nan}}, math.nan, "a finite number in [0.0001, 1]"),  # not "(inf = off)"
        ({"pose": {"max_propagation_s": -math.inf}}, -math.inf, "a finite number in [0, 3600]"),
    ],
)
def test_error_names_value_and_allowed_range(data: dict, value: object, allowed: str) -> None:
    with pytest.raises(ValidationError) as info:
        ServiceConfig.from_dict(data)
    assert info.value.value == value or (math.isnan(value) and math.isnan(info.value.value))
    assert info.value.allowed == allowed


@pytest.mark.parametrize(
    ("text", "fragment"),
    [("[control\nperiod_s = 1", "valid TOML"), (None, "readable")],
)
def test_unreadable_or_malformed_file(tmp_path: Path, text: str | None, fragment: str) -> None:
    path = tmp_path / "service.toml"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ValidationError, match=fragment):
        ServiceConfig.from_toml(path)
