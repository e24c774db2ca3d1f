"""Plans for the simulation commands: a request from command-line values, and planning as the node does."""

from __future__ import annotations

import dataclasses
import sys
from typing import Any


def make_request(gait: str, speed: float, step_length: float, profile: str | None = None, **extra: object):
    """A PlanRequest; `profile` is passed on when the planner has profiles, else refused if set."""
    from ..core.request import PlanRequest

    if profile is not None:
        if "profile" not in {f.name for f in dataclasses.fields(PlanRequest)}:
            raise ValueError("this planner has no profiles (PlanRequest has no 'profile' field)")
        extra["profile"] = profile
    return PlanRequest(gait, speed, step_length, **extra)


class NodeLikePlanner:
    """Plans as the planning node does: from the gait library (`library_dir` setting: "default" the shipped
    one, "none" none, or a folder) when it holds the request's gait and profile, else cold."""

    def __init__(self, library_setting: str = "default") -> None:
        from ..core.library.lookup import load_library
        from ..core.planner import Planner

        self.planner = Planner()
        loaded = load_library(library_setting, self.planner.robot, self.planner.params)
        if loaded.refused:
            print(loaded.message, file=sys.stderr)
        self.library = loaded.library

    def plan(self, request: Any) -> tuple[Any, str]:
        """The plan (a GaitPlan) and how it was found: 'grid point' (restored), 'library (d)' (a start from the
        entry d grid steps away) or 'cold'."""
        from ..core.answer import plan_with_library

        found = plan_with_library(self.planner, self.library, request)
        how = {"restored": "grid point", "library_start": f"library ({found.distance or 0.0:.2f})"}.get(found.source,
                                                                                                       "cold")
        return found.plan, how
