"""Library maintenance, in place on a library folder: sensitivities added, entries moved onto the common mesh
(remesh), and verified plans of other folders merged in (a continuation map's reach)."""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..config import PlannerParams, RobotParams, load_planner, load_robot
from ..errors import PlannerError
from ..pool import PlannerSpec, ProgressFn, imap_unordered
from ..request import PlanRequest
from ..sensitivity import SensitivityError
from .build import one_mesh_step, solve_point
from .store import (
    FORMAT_VERSION,
    MANIFEST,
    POINTS_DIR,
    GridPoint,
    LibraryEntry,
    LibraryError,
    LibraryGrid,
    config_hash,
    grid_distance,
    mesh_of,
    replace_manifest,
    restore_entry,
)

if TYPE_CHECKING:
    from ..planner import Planner


# --- sensitivities (format 2) -----------------------------------------------------------------------------
def sensitivity_job(planner: Planner, entry: LibraryEntry) -> LibraryEntry:
    """A pool job: an entry re-solved from its own optimum (no refinement: its mesh) for the multipliers, then
    its sensitivities. The re-solve must pass the gate; the lower objective of the two is kept as the entry's."""
    t0 = time.perf_counter()
    try:
        plan = planner.plan(entry.request, start_from=restore_entry(planner, entry), mesh=entry.mesh, refine_mesh=False,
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
    replace_manifest(path, manifest)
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
        replace_manifest(path, manifest)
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
    replace_manifest(path, manifest)
    return added

