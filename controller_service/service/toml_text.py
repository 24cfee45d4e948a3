"""TOML text of a configuration table (``controller-service check --print``), standard library only.

``tomllib`` reads TOML but does not write it, and the bare install adds no writer. This writes the
subset a configuration holds: nested tables, strings, booleans, integers, floats (``inf`` and
``nan`` included) and arrays of those. ``tomllib.loads(dumps(table)) == table`` for every such
table (``tests/controller_service/service/test_service_toml_text.py``). None has no TOML form: a
key whose value is None is left out (in the service's config, None is an unset key's default).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else _string(key)


def _string(text: str) -> str:
    # JSON's escapes are TOML's, but for DEL, which JSON leaves as it is and TOML wants escaped.
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _value(value: object, where: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)  # repr: the shortest text that reads back as the same float
    if isinstance(value, str):
        return _string(value)
    if isinstance(value, Sequence):
        return "[" + ", ".join(_value(v, where) for v in value) + "]"
    raise TypeError(f"{where}: {type(value).__name__} has no TOML form here")


def dumps(table: Mapping[str, Any]) -> str:
    """``table`` as a TOML document: its plain keys, then each sub-table under its dotted header."""
    lines: list[str] = []
    _table(table, (), lines)
    return "\n".join(lines).strip("\n") + "\n"


def _table(table: Mapping[str, Any], path: tuple[str, ...], lines: list[str]) -> None:
    subtables = {k: v for k, v in table.items() if isinstance(v, Mapping)}
    plain = {k: v for k, v in table.items() if k not in subtables and v is not None}
    if path and (plain or not subtables):
        lines += ["", "[" + ".".join(_key(k) for k in path) + "]"]
    lines += [f"{_key(k)} = {_value(v, '.'.join((*path, k)))}" for k, v in plain.items()]
    for key, sub in subtables.items():
        _table(sub, (*path, key), lines)
