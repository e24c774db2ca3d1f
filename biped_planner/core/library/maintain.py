"""Library maintenance, in place on a library folder: sensitivities added, entries moved onto the common mesh
(remesh), and verified plans of other folders merged in (a continuation map's reach)."""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..config import PlannerParams, RobotParams, load_planner, load_robot
from ..errors import PlannerError, VerificationError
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
    entry_from_plan,
    grid_distance,
    mesh_of,
    replace_manifest,
    restore_entry,
)

if TYPE_CHECKING:
    from ..planner import Planner
    from ..solution import GaitPlan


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



# --- refresh: entries and pieces re-judged by today's gate, re-solved from themselves where they fail ---------------
def _gated_or_start(planner: Planner, entry: LibraryEntry) -> tuple[GaitPlan | None, GaitPlan | None, str]:
    """(its plan when today's gate passes it, else None; its plan either way, a start; the failures)."""
    try:
        plan = restore_entry(planner, entry)
        return plan, plan, ""
    except VerificationError as exc:
        return None, exc.plan, "; ".join(exc.failures)


def refresh_entry_job(planner: Planner, entry: LibraryEntry) -> tuple[LibraryEntry, bool]:
    """A pool job: (the entry, unchanged) when today's gate passes it; else (it re-solved from its own plan on its
    mesh, then with refinement, with multipliers and sensitivities; or refused with both reasons, True)."""
    t0 = time.perf_counter()
    entry.load_arrays()
    passed, start, failures = _gated_or_start(planner, entry)
    if passed is not None:
        return entry, False
    r = entry.request
    point = GridPoint(r.gait_type, r.profile, r.speed_m_s, r.step_length_m)
    error: PlannerError | None = None
    for refine in (False, True):
        try:
            plan = planner.plan(r, start_from=start, mesh=entry.mesh, refine_mesh=refine, check_reachable=False)
        except PlannerError as exc:
            error = exc
            continue
        new = entry_from_plan(point, plan, entry.source, entry.solve_time_s + time.perf_counter() - t0, True, planner)
        return replace(new, neighbour_pass=entry.neighbour_pass, found_in_pass=entry.found_in_pass,
                       own_mesh_reason=entry.own_mesh_reason if new.counts == entry.counts else
                       f"refined when re-solved under today's gate ({failures})"[:300]), True
    return LibraryEntry(entry.key, r, error.code if error else "verification_failed",
                        solve_time_s=entry.solve_time_s + time.perf_counter() - t0,
                        message=f"fails today's gate ({failures}); re-solved from itself: {error}"[:300]), True


def refresh_entries(path: str | Path, *, spec: PlannerSpec | None = None, workers: int | None = 1,
                    address: str | None = None, progress: ProgressFn | None = None) -> tuple[int, int, float]:
    """Every verified entry of a library folder judged by today's gate (e.g. after a change of the NLP's rows or
    of the gate); each one that fails is re-solved from its own plan (its mesh first) and kept when the re-solve
    passes, else marked refused. In place, each result written as it comes. Returns (re-solved and verified,
    refused, wall time s). Run `refresh_pieces` after it: a piece meets its entries' own states."""
    path = Path(path)
    t0 = time.perf_counter()
    manifest = json.loads((path / MANIFEST).read_text())
    rows = {row["key"]: row for row in manifest["entries"]}
    todo = [LibraryEntry.from_meta({k: v for k, v in row.items() if k != "file"}, path / row["file"])
            for row in manifest["entries"] if row.get("status") == "verified"]
    solved = refused = 0
    for _, (entry, changed) in imap_unordered(refresh_entry_job, todo, progress=progress, workers=workers,
                                              address=address, spec=spec or PlannerSpec()):
        if not changed:
            continue
        entry.write(path / POINTS_DIR)
        rows[entry.key].update({**entry.meta(), "file": rows[entry.key]["file"]})
        replace_manifest(path, manifest)
        solved += entry.verified
        refused += not entry.verified
    return solved, refused, time.perf_counter() - t0


@dataclass(frozen=True)
class PieceRefresh:
    piece: LibraryEntry  # arrays loaded (a verified piece)
    kind: str  # initiation | termination | transition
    src: LibraryEntry | None  # the periodic entries it runs between (today's), arrays loaded
    dst: LibraryEntry | None


def refresh_piece_job(planner: Planner, job: PieceRefresh) -> tuple[LibraryEntry, bool]:
    """A pool job: (the piece, unchanged) when today's gate passes it and it meets its entries' plans; else (it
    planned again between them: from its own plan on its mesh, then as the pieces build plans it; True). A piece
    the build could not plan (refused, infeasible, timed out) is planned again as the build plans it."""
    from ..walk import TransientJob, solve_transient
    from .pieces import PieceJob, piece_entry, piece_requests, solve_piece

    t0 = time.perf_counter()
    piece, kind = job.piece, job.kind
    if not piece.verified:  # between today's plans of its entries, as the build tried it
        periodic_entry = job.dst if kind == "initiation" else job.src
        return solve_piece(planner, PieceJob(periodic_entry, kind, job.dst if kind == "transition" else None)), True
    try:
        src = None if job.src is None else restore_entry(planner, job.src)
        dst = None if job.dst is None else restore_entry(planner, job.dst)
    except PlannerError as exc:
        return LibraryEntry(piece.key, piece.request, exc.code, solve_time_s=time.perf_counter() - t0,
                            message=f"a periodic entry: {exc}"[:300]), True
    requests = piece_requests(planner.params, kind, src, dst)
    old = piece.request
    same_timing = [q for q in requests if np.isclose(q.speed_m_s, old.speed_m_s, rtol=1e-9)
                   and np.isclose(q.step_length_m, old.step_length_m, rtol=1e-9)]
    request = (same_timing or list(requests))[0]
    passed, start, _ = _gated_or_start(planner, piece)
    meets = all(np.array_equal(np.asarray(a if a is not None else ()), np.asarray(b if b is not None else ()))
                for a, b in ((old.start_state, request.start_state), (old.end_state, request.end_state)))
    if passed is not None and meets:
        return piece, False
    limits = planner.params.walk
    try:
        plan = planner.plan(request, start_from=start, mesh=piece.mesh, check_reachable=False,
                            max_iterations=limits.transient_iteration_cap(kind),
                            stall_iterations=limits.transient_stall_iterations)
    except PlannerError:
        try:
            plan, _ = solve_transient(planner, TransientJob(kind, 0, 0, (request, *[q for q in requests
                                                                                  if q is not request]), src, dst))
        except PlannerError as exc:
            return LibraryEntry(piece.key, request, exc.code, solve_time_s=time.perf_counter() - t0,
                                message=str(exc)[:300]), True
    return piece_entry(piece.key, plan, piece.source, time.perf_counter() - t0), True


def piece_ends(key: str) -> tuple[str, str, str | None]:
    """(kind, the periodic entry's key, a transition's destination key) of a piece key (store.piece_key)."""
    stem, kind = key.rsplit("-", 1)
    if kind != "transition":
        return kind, stem, None
    source, _, middle = stem.partition("-to-")
    return kind, source, "-".join(source.split("-")[:2]) + "-" + middle


def refresh_pieces(path: str | Path, *, spec: PlannerSpec | None = None, workers: int | None = 1,
                   address: str | None = None, progress: ProgressFn | None = None) -> tuple[int, int, float]:
    """Every verified walk piece of a library folder judged by today's gate and against its entries' plans today
    (after refresh_entries); each one that fails, or no longer meets them, planned again. In place. Returns
    (planned again and verified, refused, wall time s)."""
    from .lookup import GaitLibrary
    from .store import PIECES_DIR, PIECES_MANIFEST, pieces_manifest

    path = Path(path)
    t0 = time.perf_counter()
    spec = spec or PlannerSpec()
    library = GaitLibrary.load(path, spec.robot, spec.params)
    index = pieces_manifest(path)
    rows = {row["key"]: row for row in index.get("pieces", [])}
    by_key = {e.key: e for e in library.entries}
    todo = []
    for key, row in rows.items():
        piece = LibraryEntry.from_meta({k: v for k, v in row.items() if k != "file"}, path / row["file"])
        kind, source_key, dst_key = piece_ends(key)
        source = by_key.get(source_key)
        if kind == "transition":
            pair = needed = (source, by_key.get(dst_key))
        else:
            pair, needed = ((None, source) if kind == "initiation" else (source, None)), (source,)
        if any(e is None for e in needed):
            continue  # an entry it runs between is not verified: the piece is not served
        todo.append(PieceRefresh(piece.load_arrays() if piece.verified else piece, kind,
                                 *(None if e is None else e.load_arrays() for e in pair)))
    solved = refused = 0
    for _, (piece, changed) in imap_unordered(refresh_piece_job, todo, progress=progress, workers=workers,
                                              address=address, spec=spec):
        if not changed:
            continue
        piece.write(path / PIECES_DIR)
        rows[piece.key] = {**piece.meta(), "file": rows[piece.key]["file"]}
        index["pieces"] = [rows[k] for k in sorted(rows)]
        replace_manifest(path, index, PIECES_MANIFEST)
        solved += piece.verified
        refused += not piece.verified
    return solved, refused, time.perf_counter() - t0
