"""Simulated time as integer ticks (nanoseconds), so that fixed steps never drift.

The master never adds a step to a float time. Communication point n is
``t_n = start + n * step`` computed in integers, and only converted to seconds (a float) when a
component or a results file needs it. 0.030 s is exactly 30_000_000 ticks.
"""

from __future__ import annotations

import math
from decimal import Decimal, InvalidOperation

TICKS_PER_SECOND = 1_000_000_000  # 1 tick = 1 ns, as in libcosim


class TimeError(ValueError):
    """A time in seconds is not a finite whole number of ticks."""


def to_ticks(seconds: float | int) -> int:
    """The exact number of ticks in `seconds` (the shortest decimal of the float, as written).

    Raises TimeError for NaN, infinities, booleans, non-numbers and times finer than one tick
    (``to_ticks(0.03) == 30_000_000``; ``to_ticks(1e-10)`` is an error).
    """
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)):
        raise TimeError(f"a time needs a number of seconds, got {seconds!r}")
    if isinstance(seconds, float) and not math.isfinite(seconds):
        raise TimeError(f"a time must be finite, got {seconds!r}")
    try:
        exact = Decimal(repr(seconds)) * TICKS_PER_SECOND
    except InvalidOperation as error:  # pragma: no cover - repr of a finite float is a decimal
        raise TimeError(f"cannot read {seconds!r} as seconds") from error
    if exact != exact.to_integral_value():
        raise TimeError(f"{seconds!r} s is not a whole number of nanoseconds")
    return int(exact)


def to_seconds(ticks: int) -> float:
    """Ticks as seconds (the correctly rounded float of ticks / 1e9)."""
    return ticks / TICKS_PER_SECOND


def format_seconds(ticks: int) -> str:
    """Ticks as the shortest exact decimal string of seconds ("0.03", "1.5", "12")."""
    text = format(Decimal(ticks) / TICKS_PER_SECOND, "f")
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return text or "0"
