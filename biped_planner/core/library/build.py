"""The library build: every grid point solved cold, moved onto its gait's common mesh, then re-solved from its
verified neighbours, keeping the lowest verified objective (local optima lie within 2e-4 of each other).
Resumable: each point file is written as it comes (library.store)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from ..config import PlannerParams, RobotParams, load_planner, load_robot
from ..errors import PlannerError
from ..pool import PlannerSpec, ProgressFn, imap_unordered
from ..request import validate_request
from .store import (
    FORMAT_VERSION,
    MANIFEST,
    POINTS_DIR,
    SAME_VALUE_REL,
    GridPoint,
    LibraryEntry,
    LibraryError,
    LibraryGrid,
    config_hash,
    entry_from_plan,
    mesh_key,
    mesh_of,
    restore_entry,
    stored_common_counts,
    write_manifest,
)

if TYPE_CHECKING:
    from ..planner import Planner


# --- build (worker side) ----------------------------------------------------------------------------
@dataclass(frozen=True)
class PointJob:
    point: GridPoint
    current: LibraryEntry | None  # None: solve cold
    neighbours: tuple[LibraryEntry, ...] = ()  # verified, arrays loaded
    multipliers: bool = True
    pass_index: int = 0  # 0: cold; k: the k-th neighbour pass
    counts: tuple[int, ...] | None = None  # re-solve `current` on these interval counts (the gait's common mesh)


def one_mesh_step(point: GridPoint, entry: LibraryEntry, mesh: tuple[int, ...] | None,
                  multipliers: bool = True) -> LibraryEntry | PointJob | None:
    """What moving a verified entry onto its gait and profile's common mesh takes: None (on it already, no common
    mesh, or refused there before), the entry marked as needing more intervals than it (no solve), or the
    re-solve job (solve_point)."""
    if not entry.verified or mesh is None or entry.counts == mesh or str(mesh) in entry.own_mesh_reason:
        return None
    if any(a > b for a, b in zip(entry.counts, mesh)):
        return replace(entry.load_arrays(), own_mesh_reason=f"needs more intervals than the common {mesh}")
    return PointJob(point, entry, multipliers=multipliers, counts=mesh)


def solve_point(planner: Planner, job: PointJob) -> LibraryEntry:
    """A pool job: the cold solve of a grid point, or its re-solve from each neighbour (lowest objective kept)."""
    t0 = time.perf_counter()
    if job.current is None:
        try:
            plan = planner.plan(job.point.request(), check_reachable=False)
            return entry_from_plan(job.point, plan, "cold", time.perf_counter() - t0, job.multipliers, planner)
        except PlannerError as exc:
            request = validate_request(job.point.request(), planner.params, check_reachable=False)
            return LibraryEntry(job.point.key, request, exc.code, solve_time_s=time.perf_counter() - t0,
                                message=str(exc)[:300])
    if job.counts is not None:  # the entry's plan resampled onto the common counts, no refinement
        current = job.current.load_arrays()
        try:
            plan = planner.plan(job.point.request(), start_from=restore_entry(planner, current),
                                mesh=current.mesh.resampled(job.counts), refine_mesh=False, check_reachable=False)
        except PlannerError as exc:
            return replace(current, solve_time_s=current.solve_time_s + time.perf_counter() - t0,
                           own_mesh_reason=f"on {job.counts}: {exc}"[:300])
        moved = entry_from_plan(job.point, plan, current.source, 0.0, job.multipliers, planner)
        return replace(moved, neighbour_pass=current.neighbour_pass, found_in_pass=current.found_in_pass,
                       solve_time_s=current.solve_time_s + time.perf_counter() - t0)
    best = job.current
    for neighbour in job.neighbours:
        try:
            plan = planner.plan(job.point.request(), start_from=restore_entry(planner, neighbour),
                                check_reachable=False)
        except PlannerError:
            continue
        if best.objective is None or plan.solver.objective < best.objective - SAME_VALUE_REL * abs(best.objective):
            best = replace(entry_from_plan(job.point, plan, f"from {neighbour.key}", 0.0, job.multipliers, planner),
                           found_in_pass=job.pass_index)
    return replace(best, neighbour_pass=job.pass_index,
                   solve_time_s=job.current.solve_time_s + time.perf_counter() - t0)


# --- build (driver side) ----------------------------------------------------------------------------
@dataclass
class BuildSummary:
    """What a build did: points verified / total, solves run, wall time, per-stage cost."""

    total: int
    verified: int
    cold_solved: int  # cold solves run by this build (0 when everything was already there)
    neighbour_solved: int  # point re-solves from neighbours run by this build (all passes)
    improved: int  # points whose stored optimum came from a neighbour's start (lower, or rescued)
    wall_s: float
    cold_wall_s: float
    neighbour_wall_s: float
    per_gait: dict[str, str]
    mesh_wall_s: float = 0.0  # moving points onto their gait's common mesh
    mesh_solved: int = 0

    def line(self) -> str:
        gaits = ", ".join(f"{g} {v}" for g, v in self.per_gait.items())
        return (f"{self.verified} / {self.total} points verified ({gaits}); this build: {self.cold_solved} cold "
                f"solves ({self.cold_wall_s:.1f} s), {self.mesh_solved} moved onto their gait's common mesh "
                f"({self.mesh_wall_s:.1f} s), {self.neighbour_solved} neighbour re-solves "
                f"({self.neighbour_wall_s:.1f} s); {self.improved} points hold a neighbour's lower optimum; "
                f"{self.wall_s:.1f} s")


def check_folder(path: Path, grid: LibraryGrid, robot: RobotParams, params: PlannerParams) -> None:
    """Refuse a folder holding a library this build cannot extend: another format, or stored points that are
    not solutions of today's robot.yaml / planner.yaml. A build may add profiles or gaits to a valid library
    (its points stay valid: a profile's constraints are hashed per profile), never drop the ones it holds."""
    manifest = path / MANIFEST
    if not manifest.is_file():
        return
    m = json.loads(manifest.read_text())
    stored = LibraryGrid.from_json(m["grid"]) if "grid" in m else grid
    if m.get("format_version") != FORMAT_VERSION or m.get("config_hash") != config_hash(robot, params, stored.profiles):
        raise LibraryError(f"{path} holds a library of format {m.get('format_version')} for config "
                           f"{m.get('config_hash')}; this build is format {FORMAT_VERSION}, config "
                           f"{config_hash(robot, params, grid.profiles)}: use another folder or delete it")
    dropped = [name for name in (*stored.gaits, *stored.profiles) if name not in (*grid.gaits, *grid.profiles)]
    if dropped:
        raise LibraryError(f"{path} holds {', '.join(dropped)} entries this build would drop from its index: "
                           f"build with gaits {list(stored.gaits)} and profiles {list(stored.profiles)} (or more)")


def build_library(path: str | Path, grid: LibraryGrid, *, spec: PlannerSpec | None = None, workers: int | None = 1,
                  address: str | None = None, neighbour_passes: int = 1, multipliers: bool = True,
                  progress: Callable[[str], ProgressFn] | None = None) -> BuildSummary:
    """Solve, verify and store every grid point not stored yet (resumable: finished points are kept).

    Then up to neighbour_passes passes: pass 1 re-solves every point from each verified neighbour, pass k
    only the points next to one improved in pass k - 1, from those (a lower optimum spreads over the grid).
    progress(stage label) -> a pool progress callback (pool.progress_bar fits)."""
    spec = spec or PlannerSpec()
    robot, params = spec.robot or load_robot(), spec.params or load_planner()
    spec = replace(spec, robot=robot, params=params)
    digest = config_hash(robot, params, grid.profiles)
    path = Path(path)
    points_dir = path / POINTS_DIR
    points_dir.mkdir(parents=True, exist_ok=True)
    check_folder(path, grid, robot, params)
    write_manifest(path, grid, digest, params, {})  # claims the folder for this configuration
    t0 = time.perf_counter()
    points = grid.points(params)
    entries = {p.key: LibraryEntry.read(points_dir / f"{p.key}.npz") for p in points
               if (points_dir / f"{p.key}.npz").is_file()}
    pool = {"workers": workers, "address": address, "spec": spec}

    def run(label: str, jobs: list[PointJob]) -> float:
        t = time.perf_counter()
        bar = progress(label) if progress and jobs else None
        for _, entry in imap_unordered(solve_point, jobs, progress=bar, **pool):
            entry.write(points_dir)
            entries[entry.key] = entry
        return time.perf_counter() - t

    cold_jobs = [PointJob(p, None, multipliers=multipliers) for p in points if p.key not in entries]
    cold_wall = run("cold      ", cold_jobs)
    # One mesh per gait and profile (common_counts; an earlier build's choice is kept): a library start builds
    # no NLP. A point that kept its own mesh for another common mesh than today's is considered again.
    common = {**common_counts(entries[p.key] for p in points), **stored_common_counts(path)}

    def onto_common_mesh() -> tuple[float, int]:
        mesh_jobs = []
        for p in points:
            step = one_mesh_step(p, entries[p.key], mesh_of(common, p.gait, p.profile), multipliers)
            if isinstance(step, LibraryEntry):
                entries[p.key] = step
                step.write(points_dir)
            elif step is not None:
                mesh_jobs.append(step)
        return run("one mesh  ", mesh_jobs), len(mesh_jobs)

    mesh_wall, mesh_solved = onto_common_mesh()
    neighbour_wall, neighbour_solved = 0.0, 0
    for k in range(1, neighbour_passes + 1):
        jobs = []
        for p in points:
            near = tuple(entries[n.key] for n in grid.neighbours(p) if n.key in entries and entries[n.key].verified
                         and (k == 1 or entries[n.key].found_in_pass == k - 1))
            if entries[p.key].neighbour_pass < k and near:
                jobs.append(PointJob(p, entries[p.key], tuple(e.load_arrays() for e in near), multipliers, k))
        if not jobs:
            break
        neighbour_wall += run(f"pass {k}    ", jobs)
        neighbour_solved += len(jobs)
    # A neighbour's start can leave a point on the neighbour's mesh (refined there): back onto the common one.
    wall, solved = onto_common_mesh()
    mesh_wall, mesh_solved = mesh_wall + wall, mesh_solved + solved
    improved = sum(e.verified and e.source != "cold" for e in entries.values())
    mine = [entries[p.key] for p in points]
    per_gait = {g: f"{sum(e.verified for e in mine if e.request.gait_type == g)}/"
                   f"{sum(e.request.gait_type == g for e in mine)}" for g in grid.gaits}
    summary = BuildSummary(len(points), sum(e.verified for e in mine), len(cold_jobs), neighbour_solved, improved,
                           time.perf_counter() - t0, cold_wall, neighbour_wall, per_gait, mesh_wall, mesh_solved)
    write_manifest(path, grid, digest, params, {e.key: e for e in mine}, asdict(summary), common)
    return summary


COMMON_MESH_COVERAGE = 0.9  # a common mesh holds at least this share of its gait and profile's verified points

def common_counts(entries, coverage: float = COMMON_MESH_COVERAGE) -> dict[str, tuple[int, ...]]:
    """Per gait and profile (mesh_key), the interval counts with the fewest intervals in all that at least the
    `coverage` share of its verified entries fit in (candidates: every entry's counts and the elementwise
    maximum of every two): a few points needing much finer meshes do not make every library start dearer."""
    groups: dict[str, list[tuple[int, ...]]] = {}
    for e in entries:
        if e.verified:
            groups.setdefault(mesh_key(e.request.gait_type, e.request.profile), []).append(tuple(e.counts))
    out = {}
    for key, counts in groups.items():
        distinct = sorted(set(counts))
        candidates = {tuple(map(max, a, b)) for a in distinct for b in distinct}
        fit = {m: sum(all(a <= b for a, b in zip(c, m)) for c in counts) for m in candidates}
        out[key] = min((m for m in candidates if fit[m] >= coverage * len(counts)), key=lambda m: (sum(m), -fit[m], m))
    return out

