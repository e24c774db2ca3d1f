"""The continuation map (issue 23): every point of a grid planned by continuation from its verified neighbours
(seeded from a library), the far round, and the edge probes; stored in a folder as a gait library
(library.store). analysis/feasibility.py renders it."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..answer import fallback_weights, plan_with_library
from ..config import PlannerParams, load_planner, load_robot
from ..continuation import binding, continue_to
from ..errors import PlannerError
from ..pool import PlannerSpec, ProgressFn, imap_unordered
from ..request import PlanRequest, validate_request
from .lookup import GaitLibrary, load_library
from .store import (
    POINTS_DIR,
    GridPoint,
    LibraryEntry,
    LibraryGrid,
    config_hash,
    entry_from_plan,
    restore_entry,
    write_manifest,
)

if TYPE_CHECKING:
    from ..planner import Planner
    from ..solution import GaitPlan

SEED_WITHIN_STEPS = 1.0  # continuation map seeds: a point this many library grid steps from an entry starts from it
MAP_PATH_TIME_S = 90.0  # continuation map: time limit of one continuation path (s)


# --- the continuation map (issue 23) ------------------------------------------------------------------
@dataclass(frozen=True)
class MapJob:
    """One point of the map and where to start it from: a library entry / neighbours (tried in order), or
    cold when there are none."""

    point: GridPoint
    current: LibraryEntry | None  # its entry so far (None: never attempted)
    starts: tuple[LibraryEntry, ...] = ()  # verified LibraryEntry (arrays loaded): neighbours, or a library seed
    seed: bool = False  # the starts are library entries (not grid neighbours: not recorded as tried)
    max_path_s: float = MAP_PATH_TIME_S  # time limit of one continuation path (s)
    # Points verified in an earlier render (GridPoint): planned here through the shipped library, then starts.
    start_points: tuple[GridPoint, ...] = ()
    # The default weight was refused already (an earlier render, with this binding): only the fallback weights.
    earlier_binding: str = ""


# The shipped library, loaded once per process (map jobs of start_points).
_WORKER_LIBRARY: dict[str, GaitLibrary | None] = {}


def _shipped_library(planner: Planner) -> GaitLibrary | None:
    if "default" not in _WORKER_LIBRARY:
        _WORKER_LIBRARY["default"] = load_library("default", planner.robot, planner.params).library
    return _WORKER_LIBRARY["default"]


def map_point(planner: Planner, job: MapJob) -> LibraryEntry:
    """A pool job: plan the point from each start in turn by continuation (cold when there is none) until one
    verifies, at the configured objective weight, then at each of objective.fallback_weights (from the same
    starts); record the starts tried and, when it stays refused, the binding constraint."""
    t0 = time.perf_counter()
    request = job.point.request()
    prior = job.current
    tried = tuple(prior.tried) if prior is not None else ()
    spent = prior.solve_time_s if prior is not None else 0.0
    errors: list[tuple[PlannerError, GaitPlan | None, float | None]] = []  # (error, the start it came from, its weight)
    fallback_only = bool(job.earlier_binding)
    if not job.starts and not job.start_points and not fallback_only:
        try:
            plan = planner.plan(request, check_reachable=False)
            return replace(entry_from_plan(job.point, plan, "cold", spent + time.perf_counter() - t0, True),
                           tried=tried)
        except PlannerError as exc:
            errors.append((exc, None, None))
    restored: dict[str, GaitPlan] = {}

    def starts(weight: float | None):
        """(key, plan) of each start in turn: the entries restored, then the earlier render's points, each planned
        through the shipped library at this weight when its turn comes."""
        for start in job.starts:
            if start.key not in restored:
                restored[start.key] = restore_entry(planner, start)
            yield start.key, restored[start.key]
        for point in job.start_points:
            r = point.request() if weight is None else replace(point.request(), weight=weight)
            try:
                yield point.key, plan_with_library(planner, _shipped_library(planner), r, check_reachable=False).plan
            except PlannerError as exc:
                errors.append((exc, None, weight))

    weights = (() if fallback_only else (None,)) + fallback_weights(request, planner.params)
    for weight in weights:
        target = request if weight is None else replace(request, weight=weight)
        for key, start_plan in starts(weight):
            try:
                found = continue_to(planner, start_plan, target, deadline_s=job.max_path_s)
            except PlannerError as exc:
                errors.append((exc, start_plan, weight))
                if not job.seed and key not in tried:
                    tried += (key,)
                continue
            source = (f"{'library entry' if job.seed else 'continuation from'} {key} in {found.solves} "
                      f"solve{'s' if found.solves > 1 else ''}" + ("" if weight is None else
                                                                     f" at objective weight {weight:g}"))
            entry = entry_from_plan(job.point, found.plan, source, spent + time.perf_counter() - t0, True)
            return replace(entry, tried=tried + (() if job.seed or key in tried else (key,)))
    # Refused: why, from the attempt that got closest (a ContinuationError's fraction of the way): at the default
    # weight (what the node is asked), then at the fallback weights.
    validated = validate_request(request, planner.params, check_reachable=False)

    def closest(weight_errors: list) -> tuple[PlannerError, str] | None:
        if not weight_errors:
            return None
        exc, start_plan, _ = max(weight_errors, key=lambda e: getattr(e[0], "fraction", -1.0))
        return exc, binding(planner, exc, start_plan)

    default = closest([e for e in errors if e[2] is None])
    fallback = closest([e for e in errors if e[2] is not None])
    first = default or fallback
    if first is None:
        return LibraryEntry(job.point.key, validated, "solver_failed", solve_time_s=spent + time.perf_counter() - t0,
                            message="no start to continue from", tried=tried, binding=job.earlier_binding,
                            source="refused")
    why = job.earlier_binding or (default[1] if default else "")
    if fallback is not None:
        tried_weights = "/".join(f"{w:g}" for w in weights if w is not None)
        why = (f"{why}; " if why else "") + f"at objective weight {tried_weights}: {fallback[1]}"
    return LibraryEntry(job.point.key, validated, first[0].code, solve_time_s=spent + time.perf_counter() - t0,
                        message=str(first[0])[:400], tried=tried, binding=why[:400], source="refused")


@dataclass
class MapSummary:
    """What a map run did: verified / total per gait, solves run, rounds, wall time."""

    per_gait: dict[str, str]
    jobs: int
    rounds: int
    wall_s: float

    def line(self) -> str:
        gaits = ", ".join(f"{g} {v}" for g, v in self.per_gait.items())
        return f"{gaits} verified; {self.jobs} jobs in {self.rounds} rounds, {self.wall_s:.1f} s"


def run_map(path: str | Path, grid: LibraryGrid, *, library: GaitLibrary | None = None,
            spec: PlannerSpec | None = None, workers: int | None = 1,
            address: str | None = None, max_path_s: float = MAP_PATH_TIME_S, cold_seeds: bool = False,
            far: bool = False, progress: Callable[[str], ProgressFn] | None = None,
            log: Callable[[str], None] | None = None,
            retry: list[tuple[GridPoint, tuple[GridPoint, ...], str]] | None = None,
            seed_profiles: tuple[str, ...] = ()) -> MapSummary:
    """The continuation map over `grid` (library.LibraryGrid, every point, the reachable region ignored), stored
    in `path` as a gait library (points/<key>.npz with multipliers, manifest.json): resumable, each result
    written as it comes; a rerun solves only what is left.

    Seeds: each point within SEED_WITHIN_STEPS library grid steps of an entry of `library` starts from it
    (cold when no library is given, or for every point with cold_seeds); seed_profiles: the profiles whose
    entries seed, the first with one near enough wins (default: the point's own). A plan of a tighter profile
    is a feasible start for a looser one (robust adds the landing cone to paper). Then rounds until nothing changes:
    every point not verified is re-solved by continuation from each verified grid neighbour it has not been
    tried from (both directions along both axes). far: then each refused point that no verified grid neighbour
    reaches (diagonals, the slow corner, points only ever tried cold) is tried once from the nearest verified
    point of its gait and profile (far_starts), and the rounds go on from what verifies. A refused point keeps
    its binding constraint.

    retry: (point, start points, binding) of points an earlier map refused at the default weight (analysis.
    feasibility.retry_points): only they are mapped, each at objective.fallback_weights from those start points
    (verified there, planned here through the shipped library), then from each other as they verify."""
    spec = spec or PlannerSpec()
    robot, params = spec.robot or load_robot(), spec.params or load_planner()
    spec = replace(spec, robot=robot, params=params)
    path = Path(path)
    points_dir = path / POINTS_DIR
    points_dir.mkdir(parents=True, exist_ok=True)
    digest = config_hash(robot, params, grid.profiles)
    points = [p for g in grid.gaits for pr in grid.profiles for p in grid_points(grid, g, pr)]
    earlier = {p.key: (starts, why) for p, starts, why in retry or ()}
    if retry is not None:
        points, far = [p for p, _, _ in retry], False
    entries = {p.key: LibraryEntry.read(points_dir / f"{p.key}.npz") for p in points
               if (points_dir / f"{p.key}.npz").is_file()}
    t0, n_jobs, rounds = time.perf_counter(), 0, 0
    say = log or (lambda _s: None)

    def run(label: str, jobs: list[MapJob]) -> int:
        bar = progress(label) if progress and jobs else None
        changed = 0
        for _, entry in imap_unordered(map_point, jobs, workers=workers, address=address, spec=spec, progress=bar):
            entry.write(points_dir)
            changed += entry.verified
            entries[entry.key] = entry
            say(f"{entry.key}: {entry.status} ({entry.solve_time_s:.1f} s) {entry.source or ''} {entry.binding}")
            write_manifest(path, grid, digest, params, {p.key: entries[p.key] for p in points if p.key in entries})
        return changed

    # Seeds.
    seeds = []
    for p in points:
        if p.key in entries:
            continue
        found = None
        for profile in (seed_profiles or (p.profile,)) if library is not None else ():
            found = library.nearest(replace(_validated(p, params), profile=profile))
            if found is not None and found[1] <= SEED_WITHIN_STEPS:
                break
        if p.key in earlier:
            seeds.append(MapJob(p, None, start_points=earlier[p.key][0], earlier_binding=earlier[p.key][1],
                                max_path_s=max_path_s))
        elif cold_seeds or library is None:
            seeds.append(MapJob(p, None, max_path_s=max_path_s))
        elif found is not None and found[1] <= SEED_WITHIN_STEPS:
            seeds.append(MapJob(p, None, (found[0].load_arrays(),), seed=True, max_path_s=max_path_s))
    n_jobs += len(seeds)
    run("seeds     ", seeds)
    # Continuation rounds until no point has a verified neighbour it was not tried from (then, with far, one
    # round from the nearest verified points, and the neighbour rounds again while it verifies any).
    while True:
        jobs = []
        for p in points:
            e = entries.get(p.key)
            if (e is not None and e.verified) or p.speed_m_s not in grid.speeds_m_s:
                continue  # verified, or an edge probe (retried once from its row's grid points, not in the rounds)
            tried = set(e.tried) if e is not None else set()
            near = [entries[n.key] for n in grid.neighbours(p)
                    if n.key in entries and entries[n.key].verified and n.key not in tried]
            if near:
                jobs.append(MapJob(p, e, tuple(n.load_arrays() for n in near), max_path_s=max_path_s,
                                   earlier_binding=earlier.get(p.key, ((), ""))[1]))
        label = f"round {rounds + 1:<3d} "
        if not jobs and far:
            jobs = [MapJob(p, entries.get(p.key), (start.load_arrays(),), max_path_s=max_path_s)
                    for p, start in far_starts(grid, points, entries)]
            label = f"far {rounds + 1:<5d} "
            far = False  # once per run: what it verifies is followed by the neighbour rounds
        if not jobs:
            break
        rounds += 1
        n_jobs += len(jobs)
        run(label, jobs)
    mine = [entries[p.key] for p in points if p.key in entries]
    per_gait = {f"{g}/{pr}": f"{sum(e.verified for e in mine if (e.request.gait_type, e.request.profile) == (g, pr))}"
                             f"/{sum(1 for p in points if (p.gait, p.profile) == (g, pr))}"
                for g in grid.gaits for pr in grid.profiles}
    summary = MapSummary(per_gait, n_jobs, rounds, time.perf_counter() - t0)
    write_manifest(path, grid, digest, params, {e.key: e for e in mine}, {"map": asdict(summary)})
    if n_jobs or not (path / "map_summary.json").is_file():  # a rerun with nothing to do keeps the last run's
        (path / "map_summary.json").write_text(json.dumps(asdict(summary), indent=1))
    return summary


def far_starts(grid: LibraryGrid, points: list[GridPoint], entries: dict[str, LibraryEntry]
               ) -> list[tuple[GridPoint, LibraryEntry]]:
    """run_map's far round: (point, start) for each refused point without a verified grid neighbour, from the
    verified point of its gait and profile nearest in grid steps (log speed, log step length), unless tried from
    it already."""
    unit = np.array(grid.log_steps())
    verified = [entries[p.key] for p in points if p.key in entries and entries[p.key].verified]
    out = []
    for p in points:
        e = entries.get(p.key)
        if e is None or e.verified:
            continue
        if any(n.key in entries and entries[n.key].verified for n in grid.neighbours(p)):
            continue  # the neighbour rounds have tried it from those
        mine = [v for v in verified if (v.request.gait_type, v.request.profile) == (p.gait, p.profile)]
        if not mine:
            continue
        here = np.log([p.speed_m_s, p.step_length_m])
        start = min(mine, key=lambda v: float(np.hypot(*((np.log([v.request.speed_m_s, v.request.step_length_m])
                                                           - here) / unit))))
        if start.key not in e.tried:
            out.append((p, start))
    return out


EDGE_FACTOR = 1.15  # edge probes: a row's slowest / fastest verified speed divided / multiplied by this, per probe
EDGE_PROBES = 2  # probes per edge at most (each from the previous one, stopped at the first refusal)


def longest_run(flags: list[bool]) -> list[int]:
    """The indices of the longest run of consecutive True values (the first of equal ones; [] when none)."""
    runs, current = [], []
    for i, flag in enumerate(flags):
        if flag:
            current.append(i)
        elif current:
            runs.append(current)
            current = []
    if current:
        runs.append(current)
    return max(runs, key=len) if runs else []


def edge_points(path: str | Path, grid: LibraryGrid) -> list[GridPoint]:
    """The edge probes stored in a map folder: its point files that are not grid points (library.run_edges)."""
    keys = {p.key for g in grid.gaits for pr in grid.profiles for p in grid_points(grid, g, pr)}
    out = []
    for file in sorted((Path(path) / POINTS_DIR).glob("*.npz")):
        if file.stem not in keys:
            e = LibraryEntry.read(file)
            r = e.request
            if r.gait_type in grid.gaits and r.profile in grid.profiles and r.step_length_m in grid.step_lengths_m:
                out.append(GridPoint(r.gait_type, r.profile, r.speed_m_s, r.step_length_m))
    return out


def run_edges(path: str | Path, grid: LibraryGrid, *, spec: PlannerSpec | None = None, workers: int | None = 1,
              address: str | None = None, max_path_s: float = MAP_PATH_TIME_S, sides: tuple[str, ...] = ("low",),
              probes: int = EDGE_PROBES, log: Callable[[str], None] | None = None) -> int:
    """Measure the edges of a finished map more finely than its grid: per gait, profile and step length, from the
    slowest ("low") / fastest ("high") verified speed of the longest verified run, continue toward the refused
    grid neighbour beyond it in steps of EDGE_FACTOR (at most `probes`, each from the last verified one, none at
    or beyond that neighbour). Each probe is stored like a grid point (resumable); the region rows then end at
    the last verified probe. Returns the number of probes solved."""
    spec = spec or PlannerSpec()
    robot, params = spec.robot or load_robot(), spec.params or load_planner()
    spec = replace(spec, robot=robot, params=params)
    points_dir = Path(path) / POINTS_DIR
    say = log or (lambda _s: None)

    def stored(point: GridPoint) -> LibraryEntry | None:
        file = points_dir / f"{point.key}.npz"
        return LibraryEntry.read(file) if file.is_file() else None

    frontier: list[tuple[GridPoint, float, str]] = []  # (last verified point, limit speed, side)
    for gait in grid.gaits:
        for profile in grid.profiles:
            for step in grid.step_lengths_m:
                column = [(v, stored(GridPoint(gait, profile, v, step))) for v in grid.speeds_m_s]
                best = longest_run([e is not None and e.verified for _, e in column])
                if not best:
                    continue
                for side, i, j in (("low", best[0], best[0] - 1), ("high", best[-1], best[-1] + 1)):
                    if side in sides and 0 <= j < len(column):
                        frontier.append((GridPoint(gait, profile, column[i][0], step), column[j][0], side))
    solved = 0
    for _ in range(probes):
        jobs, limits = [], []
        for point, limit, side in frontier:
            speed = round(point.speed_m_s / EDGE_FACTOR if side == "low" else point.speed_m_s * EDGE_FACTOR, 4)
            if (side == "low" and speed <= limit) or (side == "high" and speed >= limit):
                continue
            probe = replace(point, speed_m_s=speed)
            done = stored(probe)
            if done is not None:  # resumed: follow it without solving
                if done.verified:
                    limits.append((probe, limit, side))
                continue
            jobs.append(MapJob(probe, None, (stored(point).load_arrays(),), max_path_s=max_path_s))
            limits.append((probe, limit, side))
        for _, entry in imap_unordered(map_point, jobs, workers=workers, address=address, spec=spec):
            entry.write(points_dir)
            solved += 1
            say(f"edge {entry.key}: {entry.status} ({entry.solve_time_s:.1f} s) {entry.source} {entry.binding}")
        frontier = [(p, lim, side) for p, lim, side in limits if (stored(p) or LibraryEntry("", None, "")).verified]
    return solved


def _validated(point: GridPoint, params: PlannerParams) -> PlanRequest:
    return validate_request(point.request(), params, check_reachable=False)


def grid_points(grid: LibraryGrid, gait: str, profile: str) -> list[GridPoint]:
    """Every point of the grid of one gait and profile (the map ignores the reachable region)."""
    return [GridPoint(gait, profile, v, s) for s in grid.step_lengths_m for v in grid.speeds_m_s]

