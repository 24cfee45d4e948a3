"""toml_text: what it writes, tomllib reads back as the same table."""

from __future__ import annotations

import math
import tomllib
from typing import Any

import pytest

from controller_service.service.toml_text import dumps

TABLES: list[Any] = [
    pytest.param({}, id="empty"),
    pytest.param({"a": 1, "b": -2.5, "c": True, "d": False, "e": "text"}, id="scalars"),
    pytest.param({"f": [1e-05, 1e16, -0.0, 5e-324, 1.7976931348623157e308, math.inf, -math.inf]}, id="floats"),
    pytest.param({"g": [[1.0, 0.0], [0.0, 1.0]], "h": [], "i": ["x", "y"]}, id="arrays"),
    pytest.param({"s": 'quote " backslash \\ newline \n tab \t nul \x00 del \x7f e\u0301 \U0001f916'}, id="escapes"),
    pytest.param({"key with space": 1, "dotted.key": 2, "ünï": 3, "bare-key_1": 4}, id="keys"),
    pytest.param({"t": {"u": {"y": 2}, "x": 1, "v": {}}, "top": 1, "w": {"z": {"deep": "yes"}}}, id="nested"),
]


@pytest.mark.parametrize("table", TABLES)
def test_what_it_writes_reads_back_as_the_same_table(table: dict[str, Any]) -> None:
    assert tomllib.loads(dumps(table)) == table


def test_nan_reads_back_as_nan() -> None:
    assert math.isnan(tomllib.loads(dumps({"x": math.nan}))["x"])


def test_a_key_set_to_none_is_left_out() -> None:
    assert tomllib.loads(dumps({"a": None, "t": {"b": None, "c": 1}})) == {"t": {"c": 1}}


@pytest.mark.parametrize("value", [None, object(), {1, 2}], ids=["none-in-array", "object", "set"])
def test_a_value_without_a_toml_form_is_refused_naming_its_key(value: object) -> None:
    with pytest.raises(TypeError, match=r"t\.k"):
        dumps({"t": {"k": [value] if value is None else value}})
