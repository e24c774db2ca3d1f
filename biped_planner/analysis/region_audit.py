"""`biped-planner library audit`: the reachable region planner.yaml advertises, probed between its rows.

A profile's region is measured per step length of a grid (a run of verified speeds) and interpolated linearly
between those step lengths, so a request can be inside it and still have no plan. The audit plans points half-way
between each pair of rows, spread over the interpolated speed span, as the planning node plans them (the gait
library's nearest entry, then continuation from it, cold when both fail), and lists those that get no plan.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from ..core.errors import PlannerError
from ..core.pool import PlannerSpec, ProgressFn, imap_unordered
from ..core.request import PlanRequest, region_speed_span

# Where in each interpolated speed span to probe: near both edges and inside.
DEFAULT_FRACTIONS = (0.05, 0.3, 0.5, 0.7, 0.95)


@dataclass(frozen=True)
class AuditJob:
    gait: str
    profile: str
    step_length_m: float
    speed_m_s: float
    span_fraction: float  # 0 the region's slowest speed at this step length, 1 its fastest
    library: str = "default"  # the library_dir setting: "default", "none" or a folder


@dataclass
class AuditPoint:
    """How one probe went: planned (and how) or refused (and why)."""

    job: AuditJob
    source: str  # plan_with_library's source ("restored", "predictor", ..., "cold"); "" when refused
    code: str  # "success" or the PlannerError code
    iterations: int
    time_s: float
    message: str = ""  # why the library start fell back to cold, or why the request was refused

    @property
    def planned(self) -> bool:
        return self.code == "success"


def audit_jobs(params: Any, gait: str, profile: str, fractions: tuple[float, ...] = DEFAULT_FRACTIONS,
               library: str = "default") -> list[AuditJob]:
    """The probes of one gait and profile: per pair of neighbouring region rows, the step length half-way
    between them, at each fraction of the region's speed span there."""
    rows = params.region(gait, profile)
    jobs = []
    for below, above in zip(rows, rows[1:]):
        step = round(0.5 * (below[0] + above[0]), 4)
        span = region_speed_span(params, gait, step, profile)
        if span is None:
            continue
        for f in fractions:
            jobs.append(AuditJob(gait, profile, step, round(span[0] + f * (span[1] - span[0]), 4), f, library))
    return jobs


def audit_point(planner: Any, library: Any, job: AuditJob) -> AuditPoint:
    """Plan one probe as the node does (library start, else cold) and judge it by the gate."""
    from ..core.answer import plan_with_library

    t0 = time.perf_counter()
    request = PlanRequest(job.gait, job.speed_m_s, job.step_length_m, profile=job.profile)
    try:
        found = plan_with_library(planner, library, request)
    except PlannerError as exc:
        return AuditPoint(job, "", exc.code, -1, time.perf_counter() - t0, str(exc)[:300])
    return AuditPoint(job, found.source, "success", found.plan.solver.iterations, time.perf_counter() - t0,
                      found.fallback_reason[:300])


_worker_libraries: dict[str, Any] = {}  # per worker process: library_dir setting -> GaitLibrary (or None)


def _pool_job(planner: Any, job: AuditJob) -> AuditPoint:
    """audit_point in a pool worker: the library loaded once per worker."""
    from ..core.library.lookup import load_library

    if job.library not in _worker_libraries:
        _worker_libraries[job.library] = load_library(job.library, planner.robot, planner.params).library
    return audit_point(planner, _worker_libraries[job.library], job)


def run_audit(jobs: list[AuditJob], *, workers: int | None = None, address: str | None = None,
              max_time_s: float = 60.0, progress: ProgressFn | None = None, library: Any = None) -> list[AuditPoint]:
    """Every probe on the planning pool (see pool.imap_unordered), in job order. library: the jobs' library,
    already loaded, for a pool in this process (workers=1) to use instead of loading it again."""
    if workers == 1 and address is None and library is not None and jobs:
        _worker_libraries.setdefault(jobs[0].library, library)
    spec = PlannerSpec(ipopt_options={"ipopt.max_wall_time": max_time_s})
    out: list[AuditPoint | None] = [None] * len(jobs)
    for i, point in imap_unordered(_pool_job, jobs, workers=workers, address=address, spec=spec, progress=progress):
        out[i] = point
    return [p for p in out if p is not None]


def summary_lines(points: list[AuditPoint]) -> list[str]:
    """Per gait and profile: points planned of those probed (and how), then each refused one."""
    from ..core.answer import ANSWER_PATHS

    lines = []
    for key in sorted({(p.job.gait, p.job.profile) for p in points}):
        mine = [p for p in points if (p.job.gait, p.job.profile) == key]
        planned = [p for p in mine if p.planned]
        sources = {s: sum(p.source == s for p in planned) for s in ANSWER_PATHS}
        lines.append(f"{key[0]}/{key[1]}: {len(planned)} of {len(mine)} points inside the region planned "
                     f"({sources['predictor'] + sources['predictor_corrector']} from a library entry's prediction, "
                     f"{sources['library_start']} from a library start, {sources['restored']} grid points, "
                     f"{sources['continuation']} by continuation, {sources['objective_fallback']} at the fallback "
                     f"weight, {sources['cold']} cold)")
        for p in mine:
            if not p.planned:
                lines.append(f"  no plan at {p.job.speed_m_s:g} m/s x {p.job.step_length_m:g} m "
                             f"({p.job.span_fraction:.0%} of the span): {p.code}: {p.message}")
    return lines
