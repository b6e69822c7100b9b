"""One validation style for the project's inputs: the run configuration
(:class:`hil.core.config.ConfigError`), fault schedules
(:class:`hil.core.faults.schedule.FaultScheduleError`) and bus specs
(:class:`hil.core.bus.BusConfigError`).

Every refusal is a :class:`ValidationError` carrying where the value came from, the
field, the value and what is allowed, with a message of one shape::

    <where>: <field> = <value!r>: expected <allowed>

The typed coercion helpers (:func:`int_in`, :func:`number`, :func:`choice`, …) check one
value and return it typed; each takes the error class to raise, so a module's own
subclass reaches its callers (called with the keywords ``where``, ``field_name``,
``value`` and ``allowed``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence


class ValidationError(ValueError):
    """A value that cannot be used: where it came from, the field, the value and what is
    allowed (``allowed`` reads after "expected")."""

    def __init__(self, where: str, field_name: str, value: object, allowed: str) -> None:
        self.where = where
        self.field = field_name
        self.value = value
        self.allowed = allowed
        super().__init__(f"{where}: {field_name} = {value!r}: expected {allowed}")

    def __reduce__(self) -> tuple[type, tuple[object, ...]]:
        # picklable with its four fields (multiprocessing, concurrent.futures)
        return type(self), (self.where, self.field, self.value, self.allowed)


def _fail(
    error: type[ValidationError], where: str, field_name: str, value: object, allowed: str
) -> ValidationError:
    # by keyword: subclasses may order their parameters differently (ConfigError does)
    return error(where=where, field_name=field_name, value=value, allowed=allowed)


def _range_text(lo: float | None, hi: float | None) -> str:
    return f"{'-inf' if lo is None else lo}..{'inf' if hi is None else hi}"


def int_in(
    where: str,
    field_name: str,
    value: object,
    lo: int | None = None,
    hi: int | None = None,
    error: type[ValidationError] = ValidationError,
) -> int:
    """``value`` if it is an integer (not a bool) in ``lo..hi`` (inclusive, None: open)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise _fail(error, where, field_name, value, "an integer")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise _fail(error, where, field_name, value, f"an integer in {_range_text(lo, hi)}")
    return value


def number(
    where: str,
    field_name: str,
    value: object,
    lo: float = 0.0,
    hi: float | None = None,
    open_lo: bool = False,
    error: type[ValidationError] = ValidationError,
) -> float:
    """``value`` as a float if it is a number (not a bool, not NaN) ``>= lo`` (``> lo``
    with ``open_lo``) and ``<= hi``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _fail(error, where, field_name, value, "a number")
    x = float(value)
    if math.isnan(x) or (x <= lo if open_lo else x < lo) or (hi is not None and x > hi):
        bound = f"{'>' if open_lo else '>='} {lo}" + (f" and <= {hi}" if hi is not None else "")
        raise _fail(error, where, field_name, value, f"a number {bound}")
    return x


def choice(
    where: str,
    field_name: str,
    value: object,
    allowed: Sequence[str],
    error: type[ValidationError] = ValidationError,
) -> str:
    """``value`` if it is one of ``allowed``."""
    if value not in allowed:
        raise _fail(error, where, field_name, value, f"one of {', '.join(allowed)}")
    return str(value)


def int_list(
    where: str,
    field_name: str,
    value: object,
    lo: int | None = None,
    hi: int | None = None,
    error: type[ValidationError] = ValidationError,
) -> tuple[int, ...]:
    """``value`` as a tuple if it is a non-empty list of integers in ``lo..hi``."""
    if not isinstance(value, list | tuple) or not value:
        raise _fail(error, where, field_name, value, "a non-empty list of integers")
    return tuple(int_in(where, field_name, x, lo, hi, error) for x in value)


def boolean(
    where: str,
    field_name: str,
    value: object,
    error: type[ValidationError] = ValidationError,
) -> bool:
    """``value`` if it is a bool, or one of the words true/false/1/0/yes/no."""
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
        return value.lower() in ("true", "1", "yes")
    raise _fail(error, where, field_name, value, "true or false")
