"""Argument checks for the client commands (`call`, `replay`, the walk client): argparse `type=` functions that
hold a value to the interface's type and range before any message field sees it, and a parser whose errors are
one line on stderr with exit status 2.

    p.add_argument("--seed", type=for_field(PlanGait.Goal, "seed"))            # uint32 from the interface
    p.add_argument("--speed", type=for_field(PlanGait.Goal, "speed", above=0.0))
    p.add_argument("--wait", type=seconds())
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from typing import NoReturn

# ROS interface integer types -> (min, max); floats are checked finite (float32 also within its range)
INTEGER_RANGES = {f"{sign}int{bits}": ((0, 2**bits - 1) if sign else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1))
                  for sign in ("", "u") for bits in (8, 16, 32, 64)}
INTEGER_RANGES.update({"byte": (0, 255), "char": (0, 255), "octet": (0, 255)})
FLOAT32_MAX = 3.4028234663852886e38
FLOAT_TYPES = {"double": None, "float64": None, "float": FLOAT32_MAX, "float32": FLOAT32_MAX}
# A ROS Duration / rclpy timeout holds int64 nanoseconds; time.sleep has the same limit.
MAX_SECONDS = (2**63 - 1) // 10**9


def integer(minimum: int | None = None, maximum: int | None = None, what: str = "an integer") -> Callable[[str], int]:
    """A decimal integer in [minimum, maximum]."""
    span = _span(minimum, maximum, "[", "]")

    def check(text: str) -> int:
        try:
            value = int(text.strip(), 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}{span}, got {text!r}") from None
        if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"expected {what}{span}, got {text!r}")
        return value

    check.__name__ = what
    return check


def number(minimum: float | None = None, maximum: float | None = None, above: float | None = None,
           what: str = "a finite number") -> Callable[[str], float]:
    """A finite float in [minimum, maximum] (and > above, if given); NaN, inf and overflow are refused."""
    low = ("(", above) if above is not None else ("[", minimum)
    span = _span(low[1], maximum, low[0], "]")

    def check(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}{span}, got {text!r}") from None
        if (not math.isfinite(value) or (minimum is not None and value < minimum)
                or (above is not None and value <= above) or (maximum is not None and value > maximum)):
            raise argparse.ArgumentTypeError(f"expected {what}{span}, got {text!r}")
        return value

    check.__name__ = what
    return check


def seconds(above: float | None = None) -> Callable[[str], float]:
    """A duration in seconds: finite, >= 0 (or > above), at most what a ROS Duration holds."""
    return number(minimum=None if above is not None else 0.0, above=above, maximum=float(MAX_SECONDS),
                  what="a duration in seconds")


def for_field(msg_class: type, field: str, minimum: float | None = None, maximum: float | None = None,
              above: float | None = None) -> Callable[[str], int | float]:
    """The check for one field of an interface message: its type's range (uint32: [0, 4294967295]; float64:
    finite; float32: finite and within float32), narrowed by the interface's documented bounds given here."""
    field_type = msg_class.get_fields_and_field_types()[field]
    if field_type in INTEGER_RANGES:
        lo, hi = INTEGER_RANGES[field_type]
        if minimum is not None:
            lo = max(lo, math.ceil(minimum))
        if above is not None:
            lo = max(lo, math.floor(above) + 1)
        if maximum is not None:
            hi = min(hi, math.floor(maximum))
        return integer(lo, hi, what=f"a {field_type}")
    if field_type in FLOAT_TYPES:
        limit = FLOAT_TYPES[field_type]
        if limit is not None:
            maximum = limit if maximum is None else min(limit, maximum)
            if minimum is None and above is None:
                minimum = -limit
        return number(minimum, maximum, above, what=f"a finite {field_type}")
    raise TypeError(f"{msg_class.__name__}.{field}: {field_type} is not a numeric field")


def _span(low: float | None, high: float | None, left: str, right: str) -> str:
    if low is None and high is None:
        return ""
    return f" in {left}{'-inf' if low is None else _num(low)}, {'inf' if high is None else _num(high)}{right}"


def _num(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def one_line_errors(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Make `parser` answer a bad or missing argument with one line on stderr (no usage block) and exit 2."""

    def error(message: str) -> NoReturn:
        print(f"{parser.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)

    parser.error = error  # type: ignore[method-assign]
    return parser
