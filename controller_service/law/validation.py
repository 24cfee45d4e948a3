"""One way to validate a parameter: one error type, one message format, one range check, one key check.

Standard library only, so that every layer may use it: the law's params, the service config,
the HIL's drive emulator and the simulation's scenario. (``fmu_plant/model.py`` ships inside the
FMU and imports nothing of the project; it keeps its own checks in the same message format.)

Every refusal is a :class:`ValidationError` carrying the ``field`` (a dotted path such as
``controller.gains.k1``, indices as ``phi_hat0[1]``), the offending ``value`` and what is
``allowed``; its message is always ``<field> = <value> is out of range: allowed <allowed>``.
A nested parser prefixes the path of the table it parsed (:meth:`ValidationError.within`), so
the caller never has to recover the key from the text.
"""

from __future__ import annotations

import math
import reprlib
from collections.abc import Iterable, Mapping
from typing import Any

_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxstring = 60
_REPR.maxlong = 40
_REPR.maxother = 60
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = 6


def show(value: object) -> str:
    """``repr(value)``, shortened (a 400-digit integer or a 5000-deep list stays one short line)."""
    try:
        return _REPR.repr(value)
    except (RecursionError, ValueError):  # ValueError: int too large for str() (sys.set_int_max_str_digits)
        return f"<{type(value).__name__}>"


def format_error(field: str, value: object, allowed: str) -> str:
    """The one message format: ``<field> = <value> is out of range: allowed <allowed>``."""
    return f"{field} = {show(value)} is out of range: allowed {allowed}"


class ValidationError(ValueError):
    """A refused value: ``field`` (dotted path), the offending ``value``, what is ``allowed``."""

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field, self.value, self.allowed = field, value, allowed
        super().__init__(format_error(field, value, allowed))

    def within(self, prefix: str) -> ValidationError:
        """The same error with ``prefix`` (a table's path) in front of its field."""
        sep = "" if self.field.startswith("[") else "."
        return ValidationError(f"{prefix}{sep}{self.field}", self.value, self.allowed)

    def __reduce__(self) -> tuple[type[ValidationError], tuple[str, object, str]]:
        return type(self), (self.field, self.value, self.allowed)


def check(field: str, value: object, ok: bool, allowed: str) -> None:
    """Raise :class:`ValidationError` unless ``ok``."""
    if not ok:
        raise ValidationError(field, value, allowed)


def describe_range(lo: float, hi: float, lo_open: bool, hi_open: bool, integer: bool, allow_inf: bool) -> str:
    """Text of an allowed range, e.g. ``(0, 1]``, ``> 0 (inf = off)``, ``an integer in [1, 14]``."""

    def bound(x: float) -> str:  # every digit of an integer bound (4294967295, not 4.29497e+09)
        return str(int(x)) if integer else f"{x:.15g}"

    if lo == -math.inf and hi == math.inf:
        text = "any"
    elif hi == math.inf:
        text = f"{'>' if lo_open else '>='} {bound(lo)}"
    elif lo == -math.inf:
        text = f"{'<' if hi_open else '<='} {bound(hi)}"
    else:
        text = f"{'(' if lo_open else '['}{bound(lo)}, {bound(hi)}{')' if hi_open else ']'}"
    if integer:
        return "an integer" if text == "any" else f"an integer {'in ' if text[0] in '[(' else ''}{text}"
    suffix = " (inf = off)" if allow_inf else ""
    return ("a finite number" if text == "any" else f"a finite number {'in ' if text[0] in '[(' else ''}{text}") + suffix


def check_real(
    field: str,
    value: object,
    lo: float = -math.inf,
    hi: float = math.inf,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    integer: bool = False,
    allow_inf: bool = False,
) -> Any:
    """The one range check: ``value`` as a float (an int with ``integer``) within the bounds.

    Refuses booleans (TOML ``true`` is not 1), non-numbers, NaN, infinities (unless
    ``allow_inf``: +inf means "off" for limits), integers too large for a float, and values
    outside [lo, hi] (open ends with ``lo_open``/``hi_open``). Returns the normalized value.
    """
    allowed = describe_range(lo, hi, lo_open, hi_open, integer, allow_inf)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (integer and not isinstance(value, int)):
        raise ValidationError(field, value, allowed)
    if integer:
        x: float = value  # exact comparison of Python ints with float bounds: no overflow
        normalized: int | float = value
    else:
        try:
            x = float(value)
        except OverflowError:
            raise ValidationError(field, value, allowed) from None
        if math.isnan(x) or (math.isinf(x) and not (allow_inf and x > 0.0)):
            raise ValidationError(field, value, allowed)
        normalized = x
    inside_lo = x > lo if lo_open else x >= lo
    inside_hi = x < hi if hi_open else x <= hi
    if not (inside_lo and (inside_hi or (allow_inf and x == math.inf))):
        raise ValidationError(field, value, allowed)
    return normalized


def check_vector(field: str, value: object, n: int = 3) -> tuple[float, ...]:
    """``value`` as a tuple of ``n`` finite floats (elements are checked as ``field[i]``)."""
    ok = isinstance(value, (list, tuple)) and len(value) == n
    check(field, value, ok, f"a sequence of {n} finite numbers")
    assert isinstance(value, (list, tuple))
    return tuple(float(check_real(f"{field}[{i}]", x)) for i, x in enumerate(value))


def check_choice(field: str, value: object, choices: Iterable[object]) -> None:
    """Refuse ``value`` unless it equals one of ``choices`` (unhashable values are refused too)."""
    options = tuple(choices)
    ok = any(type(value) is type(c) and value == c for c in options)
    check(field, value, ok, "one of " + ", ".join(repr(c) for c in options))


def check_table(field: str, value: object) -> Mapping[str, Any]:
    """``value`` as a table (a mapping with string keys), else :class:`ValidationError`."""
    if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
        raise ValidationError(field, value, "a table")
    return value


def check_keys(data: Mapping[str, Any], known: Iterable[str], prefix: str = "") -> None:
    """The one unknown-key check: the first key of ``data`` not in ``known`` is refused, by its path."""
    names = tuple(known)
    for key in data:
        if key not in names:
            path = f"{prefix}.{key}" if prefix else str(key)
            raise ValidationError(path, data[key], "one of the known keys " + ", ".join(names))
