"""Walk segments from text: the walk commands' `--segment SPEED,STEP_LENGTH,STEPS` (ros/cli_walk.py's walk and
call-walk, sim/cli.py's simulate --replan), here so that every part may parse them (docs/architecture.md)."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .walk import WalkSegment


class UsageError(ValueError):
    """A command-line value that cannot be used (one line on stderr, exit 2)."""


def parse_segment(text: str) -> WalkSegment:
    """'SPEED,STEP_LENGTH,STEPS' (m/s, m, count) -> core.walk.WalkSegment. Raises UsageError; the ranges are
    the core's (validate_walk)."""
    from .walk import WalkSegment

    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 3:
        raise UsageError(f"--segment {text!r}: expected SPEED,STEP_LENGTH,STEPS (m/s, m, count)")
    try:
        speed, step = float(parts[0]), float(parts[1])
    except ValueError:
        raise UsageError(f"--segment {text!r}: SPEED and STEP_LENGTH must be numbers") from None
    try:
        steps = int(parts[2])
    except ValueError:
        raise UsageError(f"--segment {text!r}: STEPS must be an integer") from None
    return WalkSegment(speed, step, steps)
