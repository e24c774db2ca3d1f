"""The gait library: verified plans stored on a speed x step-length grid, the start of every request.

A request on a grid point is answered from its entry, judged again by the verification gate (no solve);
any other request starts from the nearest entry (time-scaled primal point, small barrier: Planner.plan's
start_from) and falls back to the cold path if that fails. The build solves every grid point cold, then
re-solves each point from its verified neighbours and keeps the lowest verified objective (local optima
lie within 2e-4 of each other). Format and sizes: docs/library.md.

Every entry also holds its optimum's multipliers and parametric sensitivities (core.sensitivity): a request
near an entry starts from the entry's predicted optimum (entry + sensitivity x parameter change), which is the
answer when it passes the gate, else a warm start with the smallest barrier (plan_with_library).

Layout of a library folder (format version 2):
    manifest.json         format_version, config_hash, grid, defaults, one index row per point, summary
    points/<key>.npz      one file per grid point, written atomically: meta (JSON), raw_solution,
                          mesh_<phase index> (interval fractions), lam_x / lam_g, and sens_x / sens_lam_g /
                          sens_lam_x (d/d(speed, step length), float32; `library sensitivities` adds them to a
                          library that lacks them)
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import shutil
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .config import PAPER_PROFILE, PlannerParams, ProfileParams, RobotParams, load_planner, load_robot
from .continuation import RUNTIME_MIN_STEPS, ContinuationError, binding, continue_to
from .errors import PlannerError, SolverFailedError, SolverTimeoutError, VerificationError
from .gaits import GAIT_TYPES
from .pool import PlannerSpec, ProgressFn, imap_unordered
from .request import PlanRequest, fallback_points, validate_request
from .sensitivity import PrimalDual, Sensitivity, SensitivityError, check_active_set, predict
from .transcription import Mesh

FORMAT_VERSION = 2  # 2: multipliers and sensitivities in every verified entry
MANIFEST = "manifest.json"
POINTS_DIR = "points"
DEFAULT_SPACING = 0.04  # relative grid spacing: every request within ~2 % of an entry (issue 12)
# Parameters that change neither the NLP of a stored mesh nor the gate's verdict on it (how a plan is found,
# which requests are accepted): a library survives their edits. Everything else is in the config hash.
UNHASHED_PARAMS = ("reachable_step_length_m", "reachable_speed_m_s", "reachable_step_period_s",
                   "reachable_clearance_height_m", "reachable_region", "reachable_profile_regions",
                   "paper_step_length_m", "paper_speed_m_s", "intervals_per_phase", "mesh", "solver",
                   "default_profile", "profiles", "walk", "reachable_refused", "fallback_weights")
SAME_VALUE_REL = 1e-9  # a request is "on" a grid point when speed and step length agree to this
PREFER_COMMON_MESH_WITHIN = 1.0  # grid steps: a start from the common mesh rather than build another NLP
RESTORED_CACHE_SIZE = 256  # restored start plans kept per library (a restore costs one gate check)
# A predicted optimum is IPOPT's start when its constraint violation is below this many times the entry's own
# at the request (measured: 1.2x still cut 22 iterations to 6, 3.4x saved nothing, 23x cost more; benchmark.md)
PREDICTION_START_RATIO = 2.0
SEED_WITHIN_STEPS = 1.0  # continuation map seeds: a point this many library grid steps from an entry starts from it
MAP_PATH_TIME_S = 90.0  # continuation map: time limit of one continuation path (s)


def default_library_dir() -> Path | None:
    """The library shipped with the package (source tree `library/`, or share/biped_planner/library), if any."""
    import sys

    here = Path(__file__).resolve().parent
    for candidate in (here.parents[1] / "library", Path(sys.prefix) / "share" / "biped_planner" / "library"):
        if (candidate / MANIFEST).is_file():
            return candidate
    return None


class LibraryError(Exception):
    """A library folder that cannot be used: missing, another format version, other parameters."""


def library_path(setting: str) -> Path | None:
    """A library_dir setting (the node's parameter, the CLI's --library): "default" the shipped library, "" or
    "none" no library, else a folder."""
    if setting.strip().lower() in ("", "none"):
        return None
    return default_library_dir() if setting == "default" else Path(setting).expanduser()


def config_hash(robot: RobotParams, params: PlannerParams, profiles: tuple[str, ...] = (PAPER_PROFILE,)) -> str:
    """SHA-256 (first 16 hex digits) of every robot.yaml / planner.yaml value that shapes a solution of these
    profiles. A profile's constraints count only when it adds some (the paper profile adds none), so adding a
    profile to planner.yaml leaves the libraries of the others valid."""
    planner_values = {k: v for k, v in asdict(params).items() if k not in UNHASHED_PARAMS}
    added = {name: asdict(params.profile(name)) for name in sorted(profiles)
             if name in params.profile_names and params.profile(name) != ProfileParams()}
    if added:
        planner_values["profile_constraints"] = added
    text = json.dumps({"robot": asdict(robot), "planner": planner_values}, sort_keys=True, default=list)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def geometric_values(lo: float, hi: float, spacing: float) -> tuple[float, ...]:
    """Values from lo to hi, evenly spaced in log, consecutive ratios at most 1 + spacing."""
    n = max(1, math.ceil(math.log(hi / lo) / math.log1p(spacing) - 1e-9)) if hi > lo else 0
    return tuple(float(v) for v in np.round(np.geomspace(lo, hi, n + 1), 6))


@dataclass(frozen=True)
class GridPoint:
    """One grid point of one gait and profile."""

    gait: str
    profile: str
    speed_m_s: float
    step_length_m: float

    @property
    def key(self) -> str:
        """File name stem: values, not indices, so a refined grid reuses the points it shares."""
        return f"{self.gait}-{self.profile}-v{self.speed_m_s:.6f}-L{self.step_length_m:.6f}"

    def request(self) -> PlanRequest:
        return PlanRequest(self.gait, self.speed_m_s, self.step_length_m, profile=self.profile)


@dataclass(frozen=True)
class LibraryGrid:
    """Speeds x step lengths per gait and profile; points outside the reachable region are left out."""

    speeds_m_s: tuple[float, ...]
    step_lengths_m: tuple[float, ...]
    gaits: tuple[str, ...] = GAIT_TYPES
    profiles: tuple[str, ...] = ("paper",)

    @staticmethod
    def spaced(params: PlannerParams, spacing: float = DEFAULT_SPACING, gaits: tuple[str, ...] = GAIT_TYPES,
               profiles: tuple[str, ...] = ("paper",)) -> LibraryGrid:
        """A geometric grid over the configured reachable box, `spacing` apart (relative) on both axes."""
        return LibraryGrid(geometric_values(*params.reachable_speed_m_s, spacing),
                           geometric_values(*params.reachable_step_length_m, spacing), tuple(gaits), tuple(profiles))

    def points(self, params: PlannerParams) -> list[GridPoint]:
        """The grid points inside the reachable box, step-period range and measured region of each gait."""
        out = []
        for gait in self.gaits:
            for profile in self.profiles:
                for step in self.step_lengths_m:
                    for speed in self.speeds_m_s:
                        point = GridPoint(gait, profile, speed, step)
                        try:
                            validate_request(point.request(), params)
                        except PlannerError:
                            continue
                        out.append(point)
        return out

    def neighbours(self, point: GridPoint) -> list[GridPoint]:
        """The grid points one step away in speed or step length (same gait and profile)."""
        i, j = self.speeds_m_s.index(point.speed_m_s), self.step_lengths_m.index(point.step_length_m)
        out = []
        for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            if 0 <= i + di < len(self.speeds_m_s) and 0 <= j + dj < len(self.step_lengths_m):
                out.append(replace(point, speed_m_s=self.speeds_m_s[i + di], step_length_m=self.step_lengths_m[j + dj]))
        return out

    def log_steps(self) -> tuple[float, float]:
        """Mean log-ratio between neighbouring speeds and step lengths (the distance unit of nearest())."""
        def step(values: tuple[float, ...]) -> float:
            if len(values) < 2:
                return math.log1p(DEFAULT_SPACING)
            return math.log(values[-1] / values[0]) / (len(values) - 1)

        return step(self.speeds_m_s), step(self.step_lengths_m)

    def to_json(self) -> dict:
        return {k: list(v) for k, v in asdict(self).items()}

    @staticmethod
    def from_json(d: dict) -> LibraryGrid:
        return LibraryGrid(**{k: tuple(v) for k, v in d.items()})


@dataclass
class LibraryEntry:
    """One grid point's outcome: a verified plan's data, or why there is none."""

    key: str
    request: PlanRequest  # validated: weight, clearance and profile filled in
    status: str  # "verified" or a PlannerError code
    objective: float | None = None
    source: str = "cold"  # how the stored optimum was found: "cold" or "from <neighbour key>"
    neighbour_pass: int = 0  # neighbour passes done for this point
    found_in_pass: int = 0  # the pass that found the stored optimum (0: the cold solve)
    solve_time_s: float = 0.0  # wall time of every solve of this point, all stages
    iterations: int = 0  # of the stored plan's solve
    counts: tuple[int, ...] = ()
    message: str = ""
    own_mesh_reason: str = ""  # why it is not on its gait's common mesh (needs finer, or that re-solve failed)
    tried: tuple[str, ...] = ()  # continuation map: the neighbour keys this point was continued from
    binding: str = ""  # continuation map: the constraint that binds where the point stays refused
    metrics: dict[str, float] = field(default_factory=dict)  # the plan's metrics (what the gate's pass computes)
    bound_backoff: dict[str, float] = field(default_factory=dict)  # the NLP rows its solve tightened (GaitPlan's)
    mesh: Mesh | None = field(default=None, repr=False)
    raw_solution: np.ndarray | None = field(default=None, repr=False)
    raw_multipliers: dict[str, np.ndarray] | None = field(default=None, repr=False)
    sensitivity: Sensitivity | None = field(default=None, repr=False)
    path: Path | None = field(default=None, repr=False)  # its point file (arrays loaded on first use)

    @property
    def verified(self) -> bool:
        return self.status == "verified"

    def meta(self) -> dict:
        """The JSON-able part (manifest row and the point file's meta)."""
        return {"key": self.key, "request": asdict(self.request), "status": self.status, "objective": self.objective,
                "source": self.source, "neighbour_pass": self.neighbour_pass, "found_in_pass": self.found_in_pass,
                "solve_time_s": self.solve_time_s,
                "iterations": self.iterations, "counts": list(self.counts), "message": self.message,
                "own_mesh_reason": self.own_mesh_reason, "metrics": self.metrics, "tried": list(self.tried),
                "binding": self.binding, **({"bound_backoff": self.bound_backoff} if self.bound_backoff else {})}

    @staticmethod
    def from_meta(meta: dict, path: Path | None = None) -> LibraryEntry:
        return LibraryEntry(**{**meta, "request": PlanRequest(**meta["request"]), "counts": tuple(meta["counts"]),
                               "tried": tuple(meta.get("tried", ())), "path": path})

    def load_arrays(self) -> LibraryEntry:
        """Read the solution, mesh and multipliers from the point file (once)."""
        if self.raw_solution is None and self.verified and self.path is not None:
            with np.load(self.path) as z:
                self.raw_solution = z["raw_solution"]
                self.mesh = Mesh(tuple(z[f"mesh_{i}"] for i in range(len(self.counts))))
                self.raw_multipliers = {k: z[k] for k in ("lam_x", "lam_g") if k in z} or None
                self.sensitivity = Sensitivity.from_arrays(z)
        return self

    def primal_dual(self) -> PrimalDual | None:
        """The stored optimum with its multipliers (None when they are not stored)."""
        self.load_arrays()
        if not self.raw_multipliers or "lam_g" not in self.raw_multipliers:
            return None
        return PrimalDual(self.raw_solution, self.raw_multipliers["lam_g"], self.raw_multipliers["lam_x"])

    def write(self, folder: Path) -> Path:
        """Write the point file atomically (temporary file, fsync, rename)."""
        arrays: dict[str, Any] = {"meta": np.array(json.dumps(self.meta()))}
        if self.verified:
            arrays["raw_solution"] = self.raw_solution
            arrays.update({f"mesh_{i}": f for i, f in enumerate(self.mesh.fractions)})
            arrays.update(self.raw_multipliers or {})
            arrays.update(self.sensitivity.arrays() if self.sensitivity is not None else {})
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)
        path = folder / f"{self.key}.npz"
        tmp = folder / f".{self.key}.{os.getpid()}.tmp"
        with open(tmp, "wb") as f:
            f.write(buffer.getvalue())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        self.path = path
        return path

    @staticmethod
    def read(path: Path) -> LibraryEntry:
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
        return LibraryEntry.from_meta(meta, path)


def _entry_from_plan(point: GridPoint, plan: Any, source: str, solve_time_s: float, multipliers: bool,
                     planner: Any = None) -> LibraryEntry:
    """An entry of a verified plan; with multipliers (and a planner) also its sensitivities."""
    sensitivity = None
    if multipliers and planner is not None:
        try:
            sensitivity = planner.sensitivity(plan)
        except SensitivityError:
            pass  # a singular KKT matrix: this entry is a plain library start
    return LibraryEntry(key=point.key, request=plan.request, status="verified", objective=float(plan.solver.objective),
                        source=source, solve_time_s=solve_time_s, iterations=plan.solver.iterations,
                        counts=tuple(plan.intervals_per_phase), mesh=plan.mesh, raw_solution=plan.raw_solution,
                        metrics={k: float(v) for k, v in plan.metrics.items() if isinstance(v, (int, float))},
                        raw_multipliers=dict(plan.raw_multipliers) if multipliers else None, sensitivity=sensitivity,
                        bound_backoff=dict(plan.bound_backoff))


def _restore(planner: Any, entry: LibraryEntry) -> Any:
    """An entry as a GaitPlan (one gate check, no solve)."""
    entry.load_arrays()
    return planner.restore(entry.request, entry.mesh, entry.raw_solution, entry.objective, entry.raw_multipliers,
                           metrics=entry.metrics, bound_backoff=entry.bound_backoff)


# --- build (worker side) ----------------------------------------------------------------------------
@dataclass(frozen=True)
class _PointJob:
    point: GridPoint
    current: LibraryEntry | None  # None: solve cold
    neighbours: tuple[LibraryEntry, ...] = ()  # verified, arrays loaded
    multipliers: bool = True
    pass_index: int = 0  # 0: cold; k: the k-th neighbour pass
    counts: tuple[int, ...] | None = None  # re-solve `current` on these interval counts (the gait's common mesh)


def one_mesh_step(point: GridPoint, entry: LibraryEntry, mesh: tuple[int, ...] | None,
                  multipliers: bool = True) -> LibraryEntry | _PointJob | None:
    """What moving a verified entry onto its gait and profile's common mesh takes: None (on it already, no common
    mesh, or refused there before), the entry marked as needing more intervals than it (no solve), or the
    re-solve job (solve_point)."""
    if not entry.verified or mesh is None or entry.counts == mesh or str(mesh) in entry.own_mesh_reason:
        return None
    if any(a > b for a, b in zip(entry.counts, mesh)):
        return replace(entry.load_arrays(), own_mesh_reason=f"needs more intervals than the common {mesh}")
    return _PointJob(point, entry, multipliers=multipliers, counts=mesh)


def solve_point(planner: Any, job: _PointJob) -> LibraryEntry:
    """A pool job: the cold solve of a grid point, or its re-solve from each neighbour (lowest objective kept)."""
    t0 = time.perf_counter()
    if job.current is None:
        try:
            plan = planner.plan(job.point.request(), check_reachable=False)
            return _entry_from_plan(job.point, plan, "cold", time.perf_counter() - t0, job.multipliers, planner)
        except PlannerError as exc:
            request = validate_request(job.point.request(), planner.params, check_reachable=False)
            return LibraryEntry(job.point.key, request, exc.code, solve_time_s=time.perf_counter() - t0,
                                message=str(exc)[:300])
    if job.counts is not None:  # the entry's plan resampled onto the common counts, no refinement
        current = job.current.load_arrays()
        try:
            plan = planner.plan(job.point.request(), start_from=_restore(planner, current),
                                mesh=current.mesh.resampled(job.counts), refine_mesh=False, check_reachable=False)
        except PlannerError as exc:
            return replace(current, solve_time_s=current.solve_time_s + time.perf_counter() - t0,
                           own_mesh_reason=f"on {job.counts}: {exc}"[:300])
        moved = _entry_from_plan(job.point, plan, current.source, 0.0, job.multipliers, planner)
        return replace(moved, neighbour_pass=current.neighbour_pass, found_in_pass=current.found_in_pass,
                       solve_time_s=current.solve_time_s + time.perf_counter() - t0)
    best = job.current
    for neighbour in job.neighbours:
        try:
            plan = planner.plan(job.point.request(), start_from=_restore(planner, neighbour), check_reachable=False)
        except PlannerError:
            continue
        if best.objective is None or plan.solver.objective < best.objective - SAME_VALUE_REL * abs(best.objective):
            best = replace(_entry_from_plan(job.point, plan, f"from {neighbour.key}", 0.0, job.multipliers, planner),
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


def _check_folder(path: Path, grid: LibraryGrid, robot: RobotParams, params: PlannerParams) -> None:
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
    _check_folder(path, grid, robot, params)
    _write_manifest(path, grid, digest, params, {})  # claims the folder for this configuration
    t0 = time.perf_counter()
    points = grid.points(params)
    entries = {p.key: LibraryEntry.read(points_dir / f"{p.key}.npz") for p in points
               if (points_dir / f"{p.key}.npz").is_file()}
    pool = {"workers": workers, "address": address, "spec": spec}

    def run(label: str, jobs: list[_PointJob]) -> float:
        t = time.perf_counter()
        bar = progress(label) if progress and jobs else None
        for _, entry in imap_unordered(solve_point, jobs, progress=bar, **pool):
            entry.write(points_dir)
            entries[entry.key] = entry
        return time.perf_counter() - t

    cold_jobs = [_PointJob(p, None, multipliers=multipliers) for p in points if p.key not in entries]
    cold_wall = run("cold      ", cold_jobs)
    # One mesh per gait and profile (common_counts; an earlier build's choice is kept): a library start builds
    # no NLP. A point that kept its own mesh for another common mesh than today's is considered again.
    common = {**common_counts(entries[p.key] for p in points), **_stored_common_counts(path)}
    mesh_jobs = []
    for p in points:
        step = one_mesh_step(p, entries[p.key], mesh_of(common, p.gait, p.profile), multipliers)
        if isinstance(step, LibraryEntry):
            entries[p.key] = step
            step.write(points_dir)
        elif step is not None:
            mesh_jobs.append(step)
    mesh_wall = run("one mesh  ", mesh_jobs)
    neighbour_wall, neighbour_solved = 0.0, 0
    for k in range(1, neighbour_passes + 1):
        jobs = []
        for p in points:
            near = tuple(entries[n.key] for n in grid.neighbours(p) if n.key in entries and entries[n.key].verified
                         and (k == 1 or entries[n.key].found_in_pass == k - 1))
            if entries[p.key].neighbour_pass < k and near:
                jobs.append(_PointJob(p, entries[p.key], tuple(e.load_arrays() for e in near), multipliers, k))
        if not jobs:
            break
        neighbour_wall += run(f"pass {k}    ", jobs)
        neighbour_solved += len(jobs)
    improved = sum(e.verified and e.source != "cold" for e in entries.values())
    mine = [entries[p.key] for p in points]
    per_gait = {g: f"{sum(e.verified for e in mine if e.request.gait_type == g)}/"
                   f"{sum(e.request.gait_type == g for e in mine)}" for g in grid.gaits}
    summary = BuildSummary(len(points), sum(e.verified for e in mine), len(cold_jobs), neighbour_solved, improved,
                           time.perf_counter() - t0, cold_wall, neighbour_wall, per_gait, mesh_wall, len(mesh_jobs))
    _write_manifest(path, grid, digest, params, {e.key: e for e in mine}, asdict(summary), common)
    return summary


COMMON_MESH_COVERAGE = 0.9  # a common mesh holds at least this share of its gait and profile's verified points


def mesh_key(gait: str, profile: str) -> str:
    """The key of a gait and profile's common mesh in manifest.json's common_counts."""
    return f"{gait}/{profile}"


def mesh_of(common: dict[str, tuple[int, ...]], gait: str, profile: str) -> tuple[int, ...] | None:
    """A gait and profile's common mesh; a key of the gait alone (libraries of round 4) serves every profile."""
    return common.get(mesh_key(gait, profile)) or common.get(gait)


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


def _stored_common_counts(path: Path) -> dict[str, tuple[int, ...]]:
    """The common meshes an earlier build of this folder chose (kept, so a resumed build does not churn)."""
    try:
        stored = json.loads((path / MANIFEST).read_text()).get("common_counts") or {}
    except (OSError, ValueError):
        return {}
    return {g: tuple(c) for g, c in stored.items()}


def _replace_manifest(path: Path, manifest: dict) -> None:
    """Write a library folder's manifest atomically (a temporary file renamed over it)."""
    tmp = path / f".{MANIFEST}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, path / MANIFEST)


def _write_manifest(path: Path, grid: LibraryGrid, digest: str, params: PlannerParams,
                    entries: dict[str, LibraryEntry], summary: dict | None = None,
                    common: dict[str, tuple[int, ...]] | None = None) -> None:
    old = json.loads((path / MANIFEST).read_text()) if (path / MANIFEST).is_file() else {}
    manifest = {"format_version": FORMAT_VERSION, "config_hash": digest, "grid": grid.to_json(),
                "defaults": {"weight": params.weight, "clearance_height_m": params.clearance_height_m,
                             "intervals_per_phase": params.intervals_per_phase},
                "common_counts": {g: list(c) for g, c in (common or {}).items()} or old.get("common_counts", {}),
                "entries": [{**e.meta(), "file": f"{POINTS_DIR}/{e.key}.npz"} for e in entries.values()]
                or old.get("entries", []),
                "summary": summary or old.get("summary")}
    _replace_manifest(path, manifest)


# --- the continuation map (issue 23) ------------------------------------------------------------------
@dataclass(frozen=True)
class MapJob:
    """One point of the map and where to start it from: a library entry / neighbours (tried in order), or
    cold when there are none."""

    point: Any  # library.GridPoint
    current: Any  # its LibraryEntry so far (None: never attempted)
    starts: tuple[Any, ...] = ()  # verified LibraryEntry (arrays loaded): neighbours, or a library seed
    seed: bool = False  # the starts are library entries (not grid neighbours: not recorded as tried)
    max_path_s: float = MAP_PATH_TIME_S  # time limit of one continuation path (s)
    # Points verified in an earlier render (GridPoint): planned here through the shipped library, then starts.
    start_points: tuple[Any, ...] = ()
    # The default weight was refused already (an earlier render, with this binding): only the fallback weights.
    earlier_binding: str = ""


_WORKER_LIBRARY: dict[str, Any] = {}  # the shipped library, loaded once per process (map jobs of start_points)


def _shipped_library(planner: Any) -> Any:
    if "default" not in _WORKER_LIBRARY:
        _WORKER_LIBRARY["default"] = load_library("default", planner.robot, planner.params).library
    return _WORKER_LIBRARY["default"]


def map_point(planner: Any, job: MapJob) -> Any:
    """A pool job: plan the point from each start in turn by continuation (cold when there is none) until one
    verifies, at the configured objective weight, then at each of objective.fallback_weights (from the same
    starts); record the starts tried and, when it stays refused, the binding constraint."""
    t0 = time.perf_counter()
    request = job.point.request()
    prior = job.current
    tried = tuple(prior.tried) if prior is not None else ()
    spent = prior.solve_time_s if prior is not None else 0.0
    errors: list[tuple[PlannerError, Any, float | None]] = []  # (error, the start it came from, its weight)
    fallback_only = bool(job.earlier_binding)
    if not job.starts and not job.start_points and not fallback_only:
        try:
            plan = planner.plan(request, check_reachable=False)
            return replace(_entry_from_plan(job.point, plan, "cold", spent + time.perf_counter() - t0, True),
                           tried=tried)
        except PlannerError as exc:
            errors.append((exc, None, None))
    restored: dict[str, Any] = {}

    def starts(weight: float | None):
        """(key, plan) of each start in turn: the entries restored, then the earlier render's points, each planned
        through the shipped library at this weight when its turn comes."""
        for start in job.starts:
            if start.key not in restored:
                restored[start.key] = _restore(planner, start)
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
            entry = _entry_from_plan(job.point, found.plan, source, spent + time.perf_counter() - t0, True)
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


def run_map(path: str | Path, grid: Any, *, library: Any = None, spec: Any = None, workers: int | None = 1,
            address: str | None = None, max_path_s: float = MAP_PATH_TIME_S, cold_seeds: bool = False,
            far: bool = False, progress: Callable[[str], Any] | None = None,
            log: Callable[[str], None] | None = None, retry: list[tuple[Any, tuple[Any, ...], str]] | None = None,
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
    points = [p for g in grid.gaits for pr in grid.profiles for p in _grid_points(grid, g, pr)]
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
            _write_manifest(path, grid, digest, params, {p.key: entries[p.key] for p in points if p.key in entries})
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
    _write_manifest(path, grid, digest, params, {e.key: e for e in mine}, {"map": asdict(summary)})
    if n_jobs or not (path / "map_summary.json").is_file():  # a rerun with nothing to do keeps the last run's
        (path / "map_summary.json").write_text(json.dumps(asdict(summary), indent=1))
    return summary


def far_starts(grid: Any, points: list[Any], entries: dict[str, Any]) -> list[tuple[Any, Any]]:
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
    keys = {p.key for g in grid.gaits for pr in grid.profiles for p in _grid_points(grid, g, pr)}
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


def _grid_points(grid: Any, gait: str, profile: str) -> list[Any]:
    """Every point of the grid of one gait and profile (the map ignores the reachable region)."""
    return [GridPoint(gait, profile, v, s) for s in grid.step_lengths_m for v in grid.speeds_m_s]


# --- sensitivities (format 2) -----------------------------------------------------------------------------
def sensitivity_job(planner: Any, entry: LibraryEntry) -> LibraryEntry:
    """A pool job: an entry re-solved from its own optimum (no refinement: its mesh) for the multipliers, then
    its sensitivities. The re-solve must pass the gate; the lower objective of the two is kept as the entry's."""
    t0 = time.perf_counter()
    try:
        plan = planner.plan(entry.request, start_from=_restore(planner, entry), mesh=entry.mesh, refine_mesh=False,
                            check_reachable=False)
        sensitivity = planner.sensitivity(plan)
    except (PlannerError, SensitivityError) as exc:
        return replace(entry, message=f"no sensitivities: {exc}"[:300])
    return replace(entry, raw_solution=plan.raw_solution, raw_multipliers=dict(plan.raw_multipliers),
                   sensitivity=sensitivity, objective=float(plan.solver.objective),
                   solve_time_s=entry.solve_time_s + time.perf_counter() - t0)


def add_sensitivities(path: str | Path, *, spec: PlannerSpec | None = None, workers: int | None = 1,
                      address: str | None = None, progress: ProgressFn | None = None) -> tuple[int, int, float]:
    """Give every verified entry of a library folder (format 1 or 2) its multipliers and sensitivities, in
    place (resumable: entries that have them are skipped); the manifest becomes format 2. Returns (entries
    given sensitivities, verified entries without them after the run, wall time s)."""
    path = Path(path)
    t0 = time.perf_counter()
    manifest = json.loads((path / MANIFEST).read_text())
    entries = [LibraryEntry.from_meta({k: v for k, v in row.items() if k != "file"}, path / row["file"])
               for row in manifest["entries"]]
    todo = []
    for entry in entries:
        if entry.verified:
            entry.load_arrays()
            if entry.sensitivity is None:
                todo.append(entry)
    done = {}
    for _, entry in imap_unordered(sensitivity_job, todo, progress=progress, workers=workers, address=address,
                                   spec=spec or PlannerSpec()):
        if entry.sensitivity is not None:
            entry.write(path / POINTS_DIR)
            done[entry.key] = entry
    rows = {row["key"]: row for row in manifest["entries"]}
    for key, entry in done.items():
        rows[key].update({k: v for k, v in entry.meta().items() if k in ("objective", "solve_time_s")})
    missing = sum(e.verified and e.sensitivity is None and e.key not in done for e in entries)
    manifest["format_version"] = FORMAT_VERSION  # an entry without sensitivities is a plain library start
    _replace_manifest(path, manifest)
    return len(done), missing, time.perf_counter() - t0


def remesh_entries(path: str | Path, *, spec: PlannerSpec | None = None, workers: int | None = 1,
                   address: str | None = None, progress: ProgressFn | None = None) -> tuple[int, int, float]:
    """The build's one-mesh stage over every verified entry of a library folder, merged ones included: each entry
    off its gait and profile's common mesh (manifest common_counts) and not finer than it is re-solved there from
    its own plan (no refinement; kept only when it passes the gate), so that a start from it builds no NLP; an
    entry that fails there, or needs more intervals, keeps its own mesh with the reason. In place, each result
    written as it comes (resumable); returns (entries moved, entries left on their own mesh, wall time s)."""
    path = Path(path)
    t0 = time.perf_counter()
    manifest = json.loads((path / MANIFEST).read_text())
    common = {k: tuple(v) for k, v in (manifest.get("common_counts") or {}).items()}
    rows = {row["key"]: row for row in manifest["entries"]}
    jobs, changed = [], {}

    def keep(entry: LibraryEntry) -> None:  # point file, then its manifest row: each result survives a stop
        entry.write(path / POINTS_DIR)
        rows[entry.key].update({**entry.meta(), "file": rows[entry.key]["file"]})
        _replace_manifest(path, manifest)
        changed[entry.key] = entry

    for row in manifest["entries"]:
        entry = LibraryEntry.from_meta({k: v for k, v in row.items() if k != "file"}, path / row["file"])
        r = entry.request
        point = GridPoint(r.gait_type, r.profile, r.speed_m_s, r.step_length_m)
        step = one_mesh_step(point, entry, mesh_of(common, r.gait_type, r.profile))
        if isinstance(step, LibraryEntry):
            keep(step)
        elif step is not None:
            jobs.append(step)
    for _, entry in imap_unordered(solve_point, jobs, progress=progress, workers=workers, address=address,
                                   spec=spec or PlannerSpec()):
        keep(entry)
    moved = sum(e.counts == mesh_of(common, e.request.gait_type, e.request.profile) for e in changed.values())
    return moved, len(changed) - moved, time.perf_counter() - t0


def grid_distance(logs: np.ndarray, unit: np.ndarray, request: PlanRequest) -> np.ndarray:
    """Distances in library grid steps from rows of (log speed, log step length) to a request (nearest()'s)."""
    return np.hypot(*((logs - np.log([request.speed_m_s, request.step_length_m])) / unit).T)


def merge_entries(path: str | Path, sources: list[str | Path], *, robot: RobotParams | None = None,
                  params: PlannerParams | None = None, farther_than: float | None = None,
                  region_ends: bool = False) -> list[str]:
    """Add to the library folder at `path` the verified plans of other library folders built for the same config
    (`library map` folders are libraries): those at the library's own weight and clearance, of its gaits and
    profiles, under keys it does not hold. A map verifies points beyond the library's grid (shorter steps, faster
    edges), so a request there starts from a plan of its own neighbourhood. farther_than: only plans more than
    this many library grid steps (nearest()'s distance) from every verified entry of their gait and profile held
    so far (the library's, then those added), so that a dense map adds its new reach, not its density; region_ends:
    a plan at either end of a region row of its gait and profile (planner.yaml reachable) is added all the same
    (a request near the region's edge then has the edge's own plans to start from). The point
    files are copied as they are; `library sensitivities` adds sensitivities to those without. Returns the keys
    added, in order."""
    path = Path(path)
    robot, params = robot or load_robot(), params or load_planner()
    manifest = json.loads((path / MANIFEST).read_text())
    grid = LibraryGrid.from_json(manifest["grid"])
    digest = config_hash(robot, params, tuple(grid.profiles))
    if manifest.get("config_hash") != digest:
        raise LibraryError(f"{path}: built for config {manifest.get('config_hash')}, not today's {digest}")
    defaults, held = manifest["defaults"], {row["key"] for row in manifest["entries"]}
    unit = np.array(grid.log_steps())
    reach: dict[tuple[str, str], list[np.ndarray]] = {}  # (gait, profile) -> log (speed, step length) held
    for row in manifest["entries"]:
        if row.get("status") == "verified":
            r = row["request"]
            reach.setdefault((r["gait_type"], r["profile"]), []).append(
                np.log([r["speed_m_s"], r["step_length_m"]]))

    def at_region_end(r: PlanRequest) -> bool:
        return region_ends and any(abs(r.step_length_m - step) < 1e-6 and min(abs(r.speed_m_s - lo),
                                                                            abs(r.speed_m_s - hi)) < 1e-6
                                   for step, lo, hi in params.region(r.gait_type, r.profile))

    def near_held(r: PlanRequest) -> bool:
        if at_region_end(r):
            return False
        mine = reach.get((r.gait_type, r.profile))
        if farther_than is None or not mine:
            return False
        return bool(np.min(grid_distance(np.array(mine), unit, r)) <= farther_than)

    added: list[str] = []
    for source in map(Path, sources):
        try:
            theirs = json.loads((source / MANIFEST).read_text())
        except (OSError, ValueError) as exc:
            raise LibraryError(f"{source}: no readable library manifest ({exc})") from exc
        expected = config_hash(robot, params, tuple(LibraryGrid.from_json(theirs["grid"]).profiles))
        if theirs.get("config_hash") != expected:
            raise LibraryError(f"{source}: built for config {theirs.get('config_hash')}, not today's {expected}")
        for file in sorted((source / POINTS_DIR).glob("*.npz")):
            entry = LibraryEntry.read(file)
            r = entry.request
            if (not entry.verified or entry.key in held or r.gait_type not in grid.gaits
                    or r.profile not in grid.profiles or r.weight != defaults["weight"]
                    or r.clearance_height_m != defaults["clearance_height_m"] or near_held(r)):
                continue
            tmp = path / POINTS_DIR / f".{entry.key}.{os.getpid()}.tmp"
            shutil.copyfile(file, tmp)
            os.replace(tmp, path / POINTS_DIR / f"{entry.key}.npz")
            manifest["entries"].append({**entry.meta(), "file": f"{POINTS_DIR}/{entry.key}.npz"})
            held.add(entry.key)
            reach.setdefault((r.gait_type, r.profile), []).append(np.log([r.speed_m_s, r.step_length_m]))
            added.append(entry.key)
    _replace_manifest(path, manifest)
    return added


# --- use ---------------------------------------------------------------------------------------------
class GaitLibrary:
    """A loaded library: its verified entries, nearest-entry look-up, restored start plans (cached)."""

    def __init__(self, path: Path, manifest: dict, entries: list[LibraryEntry]) -> None:
        self.path, self.manifest = path, manifest
        self.grid = LibraryGrid.from_json(manifest["grid"])
        self.entries = [e for e in entries if e.verified]
        self._index: dict[tuple[str, str], tuple[list[LibraryEntry], np.ndarray]] = {}
        for gait, profile in {(e.request.gait_type, e.request.profile) for e in self.entries}:
            mine = [e for e in self.entries if (e.request.gait_type, e.request.profile) == (gait, profile)]
            logs = np.log([[e.request.speed_m_s, e.request.step_length_m] for e in mine])
            self._index[(gait, profile)] = (mine, logs)
        self._unit = np.array(self.grid.log_steps())
        self.meshes: dict[tuple[str, str], tuple[int, ...]] = self._common_meshes()
        self._restored: OrderedDict[tuple[int, str], Any] = OrderedDict()
        self._lock = threading.Lock()

    @staticmethod
    def load(path: str | Path, robot: RobotParams | None = None, params: PlannerParams | None = None) -> GaitLibrary:
        """Read a library folder; refuses another format version or a library built for other parameters."""
        path = Path(path)
        try:
            manifest = json.loads((path / MANIFEST).read_text())
        except (OSError, ValueError) as exc:
            raise LibraryError(f"{path}: no readable gait library ({exc})") from exc
        if manifest.get("format_version") != FORMAT_VERSION:
            raise LibraryError(f"{path}: library format {manifest.get('format_version')}, this code reads "
                               f"{FORMAT_VERSION}: rebuild it (biped-planner library build)")
        digest = config_hash(robot or load_robot(), params or load_planner(),
                             tuple(LibraryGrid.from_json(manifest["grid"]).profiles))
        if manifest.get("config_hash") != digest:
            raise LibraryError(f"{path}: built for config {manifest.get('config_hash')}, robot.yaml + planner.yaml "
                               f"now hash to {digest}: rebuild it (biped-planner library build --out {path})")
        entries = [LibraryEntry.from_meta({k: v for k, v in row.items() if k != "file"}, path / row["file"])
                   for row in manifest["entries"]]
        return GaitLibrary(path, manifest, entries)

    def __len__(self) -> int:
        return len(self.entries)

    @property
    def profiles(self) -> tuple[str, ...]:
        """The profiles of the verified entries, in the grid's order."""
        held = {e.request.profile for e in self.entries}
        return tuple(p for p in self.grid.profiles if p in held)

    def _common_meshes(self) -> dict[tuple[str, str], tuple[int, ...]]:
        """Per (gait, profile), the build's common mesh (else the counts most of its entries use): the node
        builds these."""
        stored = {k: tuple(c) for k, c in self.manifest.get("common_counts", {}).items()}
        out = {}
        for gait, profile in sorted({(e.request.gait_type, e.request.profile) for e in self.entries}):
            counts = [e.counts for e in self.entries if (e.request.gait_type, e.request.profile) == (gait, profile)]
            out[(gait, profile)] = mesh_of(stored, gait, profile) or max(set(counts), key=counts.count)
        return out

    def meshes_of(self, profile: str) -> dict[str, tuple[int, ...]]:
        """Per gait, the common mesh of a profile's entries (Planner.warm_up's start_meshes)."""
        return {g: c for (g, p), c in self.meshes.items() if p == profile}

    def nearest(self, request: PlanRequest, on_common_mesh_within: float | None = None
                ) -> tuple[LibraryEntry, float] | None:
        """The entry of the same gait and profile nearest in (log speed, log step length), and the distance in
        grid steps; None when the library holds none. The request must be validated (profile filled in).
        on_common_mesh_within: prefer the nearest entry on the gait's common mesh (its NLP is built at
        start-up) when it is at most this many grid steps farther than the nearest of all."""
        found = self._distances(request)
        if found is None:
            return None
        mine, d = found
        i = int(np.argmin(d))
        if on_common_mesh_within is not None:
            common = self.meshes.get((request.gait_type, request.profile))
            on = np.array([e.counts == common for e in mine])
            if on.any():
                j = int(np.argmin(np.where(on, d, np.inf)))
                if d[j] <= d[i] + on_common_mesh_within:
                    i = j
        return mine[i], float(d[i])

    def nearest_k(self, request: PlanRequest, k: int) -> list[tuple[LibraryEntry, float]]:
        """The k entries of the same gait and profile nearest in (log speed, log step length), nearest first, with
        their distances in grid steps (whatever their meshes)."""
        found = self._distances(request)
        if found is None:
            return []
        mine, d = found
        return [(mine[i], float(d[i])) for i in np.argsort(d, kind="stable")[:k]]

    def _distances(self, request: PlanRequest) -> tuple[list[LibraryEntry], np.ndarray] | None:
        """The entries of the request's gait and profile and their distances from it in grid steps (None: none)."""
        found = self._index.get((request.gait_type, request.profile))
        if found is None:
            return None
        mine, logs = found
        return mine, grid_distance(logs, self._unit, request)

    def distances_to(self, request: PlanRequest, points: list[tuple[float, float]]) -> np.ndarray:
        """Distances in grid steps (nearest()'s) from (speed (m/s), step length (m)) points to a request."""
        return grid_distance(np.log(np.asarray(points, dtype=float).reshape(-1, 2)), self._unit, request)

    def exact(self, request: PlanRequest, found: tuple[LibraryEntry, float] | None = None) -> LibraryEntry | None:
        """The entry whose request equals this validated one (same point, weight and clearance), if any.
        found: nearest(request), when the caller has it already."""
        found = found or self.nearest(request)
        if found is None:
            return None
        r = found[0].request

        def same(a: float, b: float) -> bool:
            return abs(a - b) <= SAME_VALUE_REL * max(abs(a), abs(b), 1.0)

        fields = ("speed_m_s", "step_length_m", "weight", "clearance_height_m")
        return found[0] if all(same(getattr(r, f), getattr(request, f)) for f in fields) else None

    def start_plan(self, planner: Any, entry: LibraryEntry, fresh: bool = False) -> Any:
        """The entry restored as a GaitPlan for this planner, kept for the next use (fresh: gate it again)."""
        key = (id(planner), entry.key)
        with self._lock:
            if key in self._restored and not fresh:
                self._restored.move_to_end(key)
                return self._restored[key]
        plan = _restore(planner, entry)
        with self._lock:
            self._restored[key] = plan
            while len(self._restored) > RESTORED_CACHE_SIZE:
                self._restored.popitem(last=False)
        return plan

    def warm_up(self, planner: Any, gait_types: tuple[str, ...] = GAIT_TYPES) -> int:
        """Build the NLPs and start solvers of every mesh the entries use (one start per mesh: a few
        iterations), so no request pays a build; the number of meshes warmed."""
        meshes: dict[tuple[str, tuple[int, ...], str], LibraryEntry] = {}
        for entry in self.entries:
            if entry.request.gait_type in gait_types:
                meshes.setdefault((entry.request.gait_type, entry.counts, entry.request.profile), entry)
        for entry in meshes.values():
            try:
                planner.plan(entry.request, start_from=self.start_plan(planner, entry), check_reachable=False)
            except PlannerError:
                pass  # the NLP is built all the same; the request will fall back if it fails again
        return len(meshes)

    def restore_all(self, planner: Any, gait_types: tuple[str, ...] = GAIT_TYPES,
                    lock: AbstractContextManager | None = None, first_profile: str | None = None,
                    profiles: tuple[str, ...] | None = None) -> int:
        """Restore and gate every entry once and keep it, so that a request on a grid point costs no gate
        check; the number that pass. An entry that fails is judged again when requested (then refused).
        lock: held for each entry, not for the whole pass (a request waits for one restore at most).
        first_profile: that profile's entries go first (the node's default). profiles: only these (default
        all); the others are restored when first requested."""
        passed = 0
        for entry in sorted(self.entries, key=lambda e: e.request.profile != first_profile):
            if entry.request.gait_type in gait_types and (profiles is None or entry.request.profile in profiles):
                with lock or nullcontext():
                    try:
                        self.start_plan(planner, entry)
                        passed += 1
                    except PlannerError:
                        pass
        return passed

    def size_bytes(self) -> int:
        """Bytes on disk: manifest and point files."""
        return sum(f.stat().st_size for f in self.path.rglob("*") if f.is_file())


@dataclass(frozen=True)
class LibraryLoad:
    """load_library's answer: the library (None: none configured, or refused) and a sentence for the log."""

    library: GaitLibrary | None
    message: str
    refused: bool = False  # a library was configured but cannot be used (plans go cold): worth a warning


def load_library(setting: str, robot: RobotParams, params: PlannerParams) -> LibraryLoad:
    """The gait library of a library_dir setting (see library_path) for this robot and these parameters."""
    path = library_path(setting)
    if path is None:
        return LibraryLoad(None, "no gait library: every plan starts from the default guess")
    try:
        library = GaitLibrary.load(path, robot, params)
    except LibraryError as exc:
        return LibraryLoad(None, f"gait library not used, plans go cold: {exc}", refused=True)
    return LibraryLoad(library, f"gait library {path}: {len(library)} verified plans")


LIBRARY_SOURCES = ("restored", "predictor", "predictor_corrector", "library_start", "continuation",
                   "objective_fallback", "cold")


def source_of_message(message: str) -> str:
    """The LIBRARY_SOURCES name of the path a response message (LibraryPlan.describe) names."""
    for phrase, source in (("planned at objective weight", "objective_fallback"),  # before "continuation from ..."
                           ("answered from library entry", "restored"), ("by its sensitivities, no solve", "predictor"),
                           ("then corrected by IPOPT", "predictor_corrector"),
                           ("started from library entry", "library_start"),
                           ("continuation from library entry", "continuation")):
        if phrase in message:
            return source
    return "cold"


@dataclass
class LibraryPlan:
    """plan_with_library's answer: the plan and how it was found."""

    plan: Any  # GaitPlan
    # "restored" (grid point, no solve) | "predictor" (the entry's predicted optimum passed the gate, no solve)
    # | "predictor_corrector" (IPOPT from the predicted optimum) | "library_start" (from the nearest entry)
    # | "continuation" (from the nearest entry in steps, after the direct start failed) | "objective_fallback"
    # (continuation at objective.fallback_weights, after the default weight failed: the plan's request has it) | "cold"
    source: str
    entry_key: str | None = None
    distance: float | None = None  # grid steps from the entry used
    fallback_reason: str = ""  # why the library start was not used, when source is "continuation" or "cold"
    solves: int = 1  # planner.plan calls of the path that answered (continuation: its steps; restored: 0)
    prediction: str = ""  # the predictor's figures when it was tried (violation, active set, why not used)
    weight_hint: str = ""  # why the weight was tried before the default one (map_weight_hint), when it answered

    def describe(self) -> str:
        """How the plan was found, in one phrase (for a response message or a log)."""
        if self.source == "restored":
            return f"answered from library entry {self.entry_key} (no solve)"
        if self.source == "predictor":
            return (f"predicted from library entry {self.entry_key} ({self.distance:.2f} grid steps away) by its "
                    f"sensitivities, no solve ({self.prediction})")
        if self.source == "predictor_corrector":
            return (f"predicted from library entry {self.entry_key} ({self.distance:.2f} grid steps away) by its "
                    f"sensitivities, then corrected by IPOPT ({self.prediction})")
        if self.source == "library_start":
            return (f"started from library entry {self.entry_key} ({self.distance:.2f} grid steps away)"
                    + (f"; predictor not used: {self.prediction}" if self.prediction else ""))
        if self.source == "continuation":
            return (f"continuation from library entry {self.entry_key} ({self.distance:.2f} grid steps away) in "
                    f"{self.solves} steps, after the direct start failed ({self.fallback_reason[:120]})")
        if self.source == "objective_fallback" and self.weight_hint:
            return (f"planned at objective weight {self.plan.request.weight:g} by continuation from library entry "
                    f"{self.entry_key} in {self.solves} steps after the library start failed, that weight before the "
                    f"default's continuation: {self.weight_hint} ({self.fallback_reason[:120]})")
        if self.source == "objective_fallback":
            return (f"planned at objective weight {self.plan.request.weight:g} by continuation from library entry "
                    f"{self.entry_key} in {self.solves} steps: no plan at the default weight passed the gate "
                    f"({self.fallback_reason[:120]})")
        return "cold start" + (f" (library start failed: {self.fallback_reason[:120]})" if self.fallback_reason else "")


@dataclass(frozen=True)
class Prediction:
    """The predicted optimum of a request from an entry, and whether to start from it."""

    point: PrimalDual
    objective: float
    violation: float  # largest NLP constraint or bound violation at the collocation points
    entry_violation: float  # the same of the entry's own optimum at the request (what a library start begins at)
    active_set: str

    @property
    def worth_starting(self) -> bool:
        return self.violation < PREDICTION_START_RATIO * self.entry_violation

    def phrase(self) -> str:
        return f"predicted violation {self.violation:.1e}, the entry's {self.entry_violation:.1e}; {self.active_set}"


def predict_from_entry(planner: Any, entry: LibraryEntry, request: PlanRequest) -> Prediction | None:
    """The entry's tangential prediction at a validated request on the entry's mesh (None: the entry holds no
    sensitivities, or its NLP is not built: the answer path never builds one)."""
    point = entry.primal_dual()
    if point is None or entry.sensitivity is None:
        return None
    predicted = predict(point, entry.sensitivity, entry.request, request)
    try:
        _, entry_violation, _, (lbg, ubg, lbx, ubx) = planner.evaluate(request, entry.mesh, point.x)
        # inside the box bounds: a fixed variable (a two-phase step's phase durations) is then exactly its bound
        inside = replace(predicted, x=np.clip(predicted.x, lbx, ubx))
        objective, violation, g, _ = planner.evaluate(request, entry.mesh, inside.x)
    except KeyError:
        return None
    check = check_active_set(point, predicted, g, lbg, ubg, lbx, ubx, planner.params.verification.collocation_violation)
    return Prediction(inside, objective, violation, entry_violation, check.phrase())


# Run-time continuation: the nearest entries it starts from in turn (at a region's edge the nearest plan can fail the
# gate where the next one, a grid step along the edge, passes: docs/library.md, audit).
CONTINUATION_STARTS = 2


def plan_with_library(planner: Any, library: GaitLibrary | None, request: PlanRequest, *,
                      continuation: bool = True, predictor: bool = True, **plan_kwargs: Any) -> LibraryPlan:
    """Answer from the library: a grid point restored (no solve); else the nearest entry's predicted optimum
    (predictor: entry + sensitivities x parameter change), the answer when it passes the gate, else IPOPT's start
    when it is not far less feasible than the entry itself; else a start from the nearest entry (one on the common
    mesh when at most PREFER_COMMON_MESH_WITHIN grid steps farther: no NLP to build); else (continuation, issue 23)
    from each of the CONTINUATION_STARTS nearest entries in turn, whatever their meshes, in small steps toward the
    request (continuation.continue_to), then the same at each fallback weight; else the cold path. For a request
    that names no weight and lies nearer a map point verified only at a fallback weight than any entry
    (map_weight_hint), the continuation at that weight comes right after the library start, before the default
    weight's continuation.
    plan_kwargs go to Planner.plan (progress, cancel, check_reachable, ...); a request the planner refuses
    (invalid, unreachable) or a cancel raises as from plan()."""
    validated = validate_request(request, planner.params, plan_kwargs.get("check_reachable", True))
    found = library.nearest(validated) if library is not None else None
    reason = "no library entry of this gait and profile" if found is None else ""
    if found is not None:
        entry, distance = found
        if library.exact(validated, found) is entry:  # judged by this process's gate once (kept), no solve
            try:
                return LibraryPlan(library.start_plan(planner, entry), "restored", entry.key, distance, solves=0)
            except VerificationError as exc:
                reason = f"{type(exc).__name__}: {exc}"[:300]
        try:
            entry, distance = library.nearest(validated, on_common_mesh_within=PREFER_COMMON_MESH_WITHIN)
            prediction = predict_from_entry(planner, entry, validated) if predictor else None
            if prediction is not None and prediction.violation <= planner.params.verification.collocation_violation:
                try:
                    plan = planner.restore(validated, entry.mesh, prediction.point.x, prediction.objective,
                                           {"lam_x": prediction.point.lam_x, "lam_g": prediction.point.lam_g})
                    return LibraryPlan(plan, "predictor", entry.key, distance, solves=0,
                                       prediction=prediction.phrase())
                except VerificationError:
                    pass  # the dense check failed: correct it
            phrase = prediction.phrase() if prediction is not None else ""
            if prediction is not None and prediction.worth_starting:
                try:
                    plan = planner.plan(request, initial_point=prediction.point, mesh=entry.mesh, **plan_kwargs)
                    return LibraryPlan(plan, "predictor_corrector", entry.key, distance, prediction=phrase)
                except (SolverFailedError, SolverTimeoutError, VerificationError) as exc:
                    phrase += f"; the corrector stopped: {type(exc).__name__}: {exc}"[:200]  # the plain start below
            plan = planner.plan(request, start_from=library.start_plan(planner, entry), **plan_kwargs)
            return LibraryPlan(plan, "library_start", entry.key, distance, prediction=phrase)
        except (SolverFailedError, SolverTimeoutError, VerificationError) as exc:
            reason = "; ".join(filter(None, (reason, f"{type(exc).__name__}: {exc}"[:300])))
        if continuation:  # the library start failed: continuation, the map's weight first where it has one
            starts = library.nearest_k(validated, CONTINUATION_STARTS)
            weights: list[float | None] = [None, *fallback_weights(request, planner.params)]
            hint = map_weight_hint(library, planner.params, request, validated, found[1])
            if hint is not None:  # where the map verified only a fallback weight: its continuation before the default's
                weights.remove(hint[0])
                answer, reason = _continue_from(planner, library, starts, validated, hint[0], reason, plan_kwargs)
                if answer is not None:
                    return replace(answer, weight_hint=hint[1])
            for weight in weights:
                answer, reason = _continue_from(planner, library, starts, validated, weight, reason, plan_kwargs)
                if answer is not None:
                    return answer
    return LibraryPlan(planner.plan(request, **plan_kwargs), "cold", fallback_reason=reason)


def _continue_from(planner: Any, library: GaitLibrary, starts: list[tuple[LibraryEntry, float]],
                   validated: PlanRequest, weight: float | None, reason: str, plan_kwargs: dict
                   ) -> tuple[LibraryPlan | None, str]:
    """Continuation toward the request (at a fallback weight, or None: its own) from each start in turn: the first
    answer (source continuation, or objective_fallback), else None; and `reason` with each failure added."""
    target = validated if weight is None else replace(validated, weight=weight)
    for entry, distance in starts:
        try:
            path = continue_to(planner, library.start_plan(planner, entry), target, min_steps=RUNTIME_MIN_STEPS,
                               **plan_kwargs)
            return LibraryPlan(path.plan, "continuation" if weight is None else "objective_fallback",
                               entry.key, distance, reason, path.solves), reason
        except (SolverFailedError, SolverTimeoutError, VerificationError, ContinuationError) as exc:
            at = "continuation" if weight is None else f"at weight {weight:g}"
            reason = f"{reason}; {at} from {entry.key}: {exc}"[:900]
    return None, reason


def map_weight_hint(library: GaitLibrary, params: PlannerParams, request: PlanRequest, validated: PlanRequest,
                    entry_distance: float) -> tuple[float, str] | None:
    """For a request that names no weight: (weight, why) when the continuation map's point nearest the request
    verified only at that fallback weight (planner.yaml reachable.fallback_by_profile) and is nearer than the
    nearest library entry (entry_distance, grid steps; the entries are the default weight's plans), so that the
    default weight would most likely fail there too; else None."""
    allowed = fallback_weights(request, params)
    points = [p for p in fallback_points(params, validated.gait_type, validated.profile) if p[2] in allowed]
    if not points:
        return None
    d = library.distances_to(validated, [(v, s) for s, v, _ in points])
    i = int(np.argmin(d))
    if d[i] >= entry_distance:
        return None
    s, v, w = points[i]
    return w, (f"the map verified only that weight at {v:g} m/s x {s:g} m, {d[i]:.2f} grid steps away (the "
               f"nearest library entry: {entry_distance:.2f})")


def fallback_weights(request: PlanRequest, params: PlannerParams) -> tuple[float, ...]:
    """The objective weights to try after the configured one fails (planner.yaml objective.fallback_weights):
    only for a request that names no weight of its own."""
    return params.fallback_weights if request.weight is None else ()
