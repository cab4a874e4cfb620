"""Range checks for config dataclasses: one error type and a few helpers, so that every
component validates its own config with the same one-line message naming the field,
the value and what is allowed. Used by the components' ``validate_*_config`` functions
(which take the dotted path of the config, e.g. ``"supervisor"``) and by
:func:`rcm_drake.scenario.validate_scenario`, which calls them."""

from __future__ import annotations

import math
import numbers
from typing import NoReturn

__all__ = ["ScenarioError", "bad", "is_finite", "is_number", "positive", "nonneg", "in_range",
           "one_of", "vec3", "vec", "boolean", "integer", "sample_period", "whole_multiple"]


class ScenarioError(ValueError):
    """A scenario file, override or config value that cannot be used; the message names
    the field and what is allowed (the CLI prints it on one line and exits 2)."""


def bad(where: str, value, allowed: str) -> NoReturn:
    raise ScenarioError(f"{where} = {value!r} is not allowed; allowed: {allowed}")


def is_number(v) -> bool:
    """An int or float (numpy scalars included), not a bool."""
    if isinstance(v, bool):
        return False
    if isinstance(v, (int, float)):
        return True
    return getattr(getattr(v, "dtype", None), "kind", "") in ("i", "u", "f") and getattr(v, "ndim", 1) == 0


def _sequence(v) -> bool:
    """A list or tuple, or a 1-D numpy array."""
    return isinstance(v, (list, tuple)) or getattr(v, "ndim", 0) == 1


def is_finite(v) -> bool:
    return is_number(v) and math.isfinite(v)


def positive(where: str, v, allow_inf: bool = False) -> None:
    """v > 0, finite (or +inf with ``allow_inf``)."""
    if allow_inf:
        if not (is_number(v) and v > 0):  # NaN fails the comparison
            bad(where, v, "a number > 0 (.inf: no limit)")
    elif not (is_finite(v) and v > 0):
        bad(where, v, "a finite number > 0")


def nonneg(where: str, v, allow_inf: bool = False) -> None:
    """v >= 0, finite (or +inf with ``allow_inf``)."""
    if allow_inf:
        if not (is_number(v) and v >= 0):
            bad(where, v, "a number >= 0 (.inf: never)")
    elif not (is_finite(v) and v >= 0):
        bad(where, v, "a finite number >= 0")


def in_range(where: str, v, lo: float, hi: float, unit: str = "", open_lo: bool = False,
             open_hi: bool = False) -> None:
    """lo <= v <= hi (``open_lo`` / ``open_hi``: strict), finite."""
    ok = is_finite(v) and (v > lo if open_lo else v >= lo) and (v < hi if open_hi else v <= hi)
    if not ok:
        interval = f"{'(' if open_lo else '['}{lo:g}, {hi:g}{')' if open_hi else ']'}"
        bad(where, v, f"a number in {interval}{' ' + unit if unit else ''}")


def one_of(where: str, v, allowed) -> None:
    if not isinstance(v, str) or v not in allowed:
        bad(where, v, " | ".join(map(str, allowed)))


def boolean(where: str, v) -> None:
    if not isinstance(v, bool):
        bad(where, v, "true | false")


def integer(where: str, v, lo: int = 0, hi: int | None = None, what: str = "") -> None:
    """An int (not a bool) in [lo, hi] (``hi`` None: no upper bound); ``what`` is
    added to the message (e.g. where a range comes from)."""
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < lo or (hi is not None and v > hi):
        allowed = f"an integer >= {lo}" if hi is None else f"an integer in [{lo}, {hi}]"
        bad(where, v, allowed + (f" {what}" if what else ""))


def sample_period(where: str, v) -> float:
    """A sample period: a finite number > 0 (s). Returns it as a float."""
    if not (is_finite(v) and v > 0):
        bad(where, v, "a finite number > 0 s")
    return float(v)


def whole_multiple(where: str, v, step: float, step_name: str, allow_zero: bool = False) -> int:
    """``v`` = k ``step`` for a whole k >= 1 (k >= 0 with ``allow_zero``), to 1e-9
    relative; ``step_name`` names the step in the message (e.g. ``plant.time_step``).
    Returns k."""
    k = v / step if is_finite(v) and is_finite(step) and step > 0 else math.nan
    if not (math.isfinite(k) and abs(k - round(k)) <= 1e-9 * max(1.0, abs(k))
            and round(k) >= (0 if allow_zero else 1)):
        bad(where, v, f"{'0 or ' if allow_zero else ''}a whole multiple of {step_name} ({step:g})")
    return int(round(k))


def vec(where: str, v, n: int, lo: float | None = None, strict: bool = False,
        allow_inf: bool = False, what: str = "") -> None:
    """n numbers, each finite (or +inf with ``allow_inf``) and >= lo (> lo: ``strict``)."""
    def ok(x):
        if not is_number(x) or math.isnan(x) or (not allow_inf and math.isinf(x)):
            return False
        return lo is None or (x > lo if strict else x >= lo)
    if not _sequence(v) or len(v) != n or not all(ok(x) for x in v):
        bound = "" if lo is None else f" {'>' if strict else '>='} {lo:g}"
        kind = " (.inf allowed)" if allow_inf else " finite"
        bad(where, v, f"{n}{kind} numbers{bound}{' ' + what if what else ''}")


def vec3(where: str, v, nonzero: bool = False, allow_empty: bool = False) -> None:
    if allow_empty and _sequence(v) and len(v) == 0:
        return
    if not _sequence(v) or len(v) != 3 or not all(is_finite(x) for x in v):
        bad(where, v, "3 finite numbers" + (" (or empty for the default)" if allow_empty else ""))
    if nonzero and math.sqrt(sum(x * x for x in v)) < 1e-9:
        bad(where, v, "a non-zero vector")
