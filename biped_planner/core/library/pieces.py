"""Stored walk pieces: each periodic library entry's initiation (standing -> its toe-off state) and termination
(its toe-off state -> standing), and on request the transitions between neighbouring entries, solved once, stored
beside the entries and restored through the gate without a solve. A walk whose segments (and standing anchors) are
library entries is then assembled from stored steps.

Layout (inside a library folder):
    walk_pieces.json            format_version, config_hash (the library's), walk_hash (the walk settings the
                                pieces' NLPs depend on, PIECE_WALK_SETTINGS: not in the entries' config hash), one
                                row per piece
    walk_pieces/<key>.npz       one file per piece (LibraryEntry's point-file format; key <entry key>-<kind>)
A piece's request is exactly the one plan_walk makes for that step (walk.start_request, stop_request,
transition_requests), and its boundary states are the entries' own toe-off states, so a walk of stored pieces
equals the walk planned.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from ..config import PlannerParams, load_planner, load_robot
from ..errors import PlannerError
from ..pool import PlannerSpec, ProgressFn, imap_unordered
from ..request import PlanRequest, validate_request
from .store import (
    PIECES_DIR,
    PIECES_FORMAT,
    PIECES_MANIFEST,
    SAME_VALUE_REL,
    LibraryEntry,
    LibraryError,
    piece_key,
    pieces_manifest,
    replace_manifest,
    restore_entry,
    walk_hash,
)

if TYPE_CHECKING:
    from ..planner import Planner
    from ..solution import GaitPlan
    from ..walk import WalkRequest, WalkSegment
    from .lookup import GaitLibrary

PIECE_KINDS = ("initiation", "termination")  # built by default
ALL_PIECE_KINDS = (*PIECE_KINDS, "transition")  # transitions between neighbouring entries on request
STATE_MATCH = 1e-9  # a periodic plan is the entry's own when their toe-off states agree to this (rad, rad/s)
MAX_ROUTE_HOPS = 4  # a walk between stored gaits passes through at most 3 others to keep every transition stored


def piece_kinds(params: PlannerParams, request: PlanRequest) -> tuple[str, ...]:
    """The pieces a walk can use at this periodic gait: an initiation when a walk may start into it, a
    termination when it may stop from it (walk.max_start_stop_speed_m_s, walk.max_stop_step_length_m)."""
    limits = params.walk
    slow = request.speed_m_s <= limits.max_start_stop_speed_m_s * (1 + SAME_VALUE_REL)
    short = request.step_length_m <= limits.max_stop_step_length_m * (1 + SAME_VALUE_REL)
    return tuple(k for k, ok in zip(PIECE_KINDS, (slow, slow and short)) if ok)


# --- build (worker side) ----------------------------------------------------------------------------
@dataclass(frozen=True)
class PieceJob:
    entry: LibraryEntry  # the periodic entry (a transition: its source), arrays loaded
    kind: str  # initiation | termination | transition
    dst: LibraryEntry | None = None  # a transition's destination entry, arrays loaded

    @property
    def key(self) -> str:
        return piece_key(self.entry.key, self.kind, None if self.dst is None else self.dst.key)


def piece_request(params: PlannerParams, plan: GaitPlan, kind: str) -> PlanRequest:
    """The request plan_walk makes for this kind of step into / out of a periodic plan."""
    from ..walk import start_request, stop_request

    base = validate_request(plan.request, params, check_reachable=False)
    return start_request(base, plan) if kind == "initiation" else stop_request(params, base, plan)


def piece_requests(params: PlannerParams, kind: str, src: GaitPlan | None, dst: GaitPlan | None
                   ) -> tuple[PlanRequest, ...]:
    """The requests plan_walk makes for this kind of step between these periodic plans, in the order tried."""
    from ..walk import transition_requests

    if kind == "transition":
        base = validate_request(src.request, params, check_reachable=False)
        return tuple(transition_requests(base, src, dst))
    return (piece_request(params, dst if kind == "initiation" else src, kind),)


def piece_entry(key: str, plan: GaitPlan, source: str, solve_time_s: float) -> LibraryEntry:
    """A verified walk piece's entry (no multipliers: a piece is restored, never predicted from)."""
    return LibraryEntry(key=key, request=plan.request, status="verified", objective=float(plan.solver.objective),
                        source=source, solve_time_s=solve_time_s, iterations=plan.solver.iterations,
                        counts=tuple(plan.intervals_per_phase), mesh=plan.mesh, raw_solution=plan.raw_solution,
                        metrics={k: float(v) for k, v in plan.metrics.items() if isinstance(v, (int, float))},
                        bound_backoff=dict(plan.bound_backoff))


def solve_piece(planner: Planner, job: PieceJob) -> LibraryEntry:
    """A pool job: a walk piece, planned as plan_walk plans that step (walk.solve_transient)."""
    from ..walk import TransientJob, solve_transient

    t0 = time.perf_counter()
    key = job.key
    try:
        periodic = restore_entry(planner, job.entry)
        target = None if job.dst is None else restore_entry(planner, job.dst)
    except PlannerError as exc:  # an entry fails today's gate: no walk is served from it, nor a piece
        return LibraryEntry(key, job.entry.request, exc.code, solve_time_s=time.perf_counter() - t0,
                            message=f"a periodic entry: {exc}"[:300])
    if job.kind == "transition":
        src, dst = periodic, target
    else:
        src, dst = (None, periodic) if job.kind == "initiation" else (periodic, None)
    requests = piece_requests(planner.params, job.kind, src, dst)
    try:
        plan, _ = solve_transient(planner, TransientJob(job.kind, 0, 0, requests, src, dst))
    except PlannerError as exc:
        return LibraryEntry(key, requests[0], exc.code, solve_time_s=time.perf_counter() - t0,
                            message=str(exc)[:300])
    return piece_entry(key, plan, job.entry.key, time.perf_counter() - t0)


# --- build (driver side) ----------------------------------------------------------------------------
@dataclass
class PiecesSummary:
    total: int
    verified: int
    solved: int  # by this build
    wall_s: float
    solve_s: float  # sum of the solves' own wall times (this build)
    per_kind: dict[str, str]

    def line(self) -> str:
        kinds = ", ".join(f"{k} {v}" for k, v in self.per_kind.items())
        return (f"{self.verified} / {self.total} walk pieces verified ({kinds}); this build: {self.solved} solved, "
                f"{self.solve_s:.1f} s of solves in {self.wall_s:.1f} s")


def neighbour_pairs(library: GaitLibrary, entries: list[LibraryEntry]) -> list[tuple[LibraryEntry, LibraryEntry]]:
    """(source, destination) of every transition between grid entries at most one grid step apart in speed and
    in step length (same gait, profile, weight and clearance), each entry to itself included."""
    speeds, steps = np.log(library.grid.speeds_m_s), np.log(library.grid.step_lengths_m)

    def cell(e: LibraryEntry) -> tuple[int, int] | None:
        i, j = (int(np.argmin(np.abs(grid - np.log(v)))) for grid, v in
                ((speeds, e.request.speed_m_s), (steps, e.request.step_length_m)))
        on = (abs(np.log(e.request.speed_m_s) - speeds[i]) < 1e-6
              and abs(np.log(e.request.step_length_m) - steps[j]) < 1e-6)
        return (i, j) if on else None

    def group(e: LibraryEntry) -> tuple:
        r = e.request
        return r.gait_type, r.profile, round(r.weight, 9), round(r.clearance_height_m, 9)

    cells = {e.key: cell(e) for e in entries}
    on_grid = [e for e in entries if cells[e.key] is not None]
    return [(a, b) for a in on_grid for b in on_grid if group(a) == group(b)
            and max(abs(x - y) for x, y in zip(cells[a.key], cells[b.key])) <= 1]


def build_pieces(library: GaitLibrary, *, spec: PlannerSpec | None = None, workers: int | None = 1,
                 address: str | None = None, profiles: tuple[str, ...] | None = None,
                 gaits: tuple[str, ...] | None = None, kinds: tuple[str, ...] = PIECE_KINDS,
                 box: tuple[float, float, float, float] | None = None,
                 progress: ProgressFn | None = None) -> PiecesSummary:
    """Solve and store the walk pieces of every verified entry (of these profiles and gaits; box: speed min, max,
    step length min, max) not stored yet: initiations and terminations where walks may start and stop, and
    (kind "transition") the transitions between neighbouring entries. Resumable: each piece file is written as
    it comes. Refuses a folder whose pieces were built for other walk settings."""
    spec = spec or PlannerSpec()
    robot, params = spec.robot or load_robot(), spec.params or load_planner()
    spec = replace(spec, robot=robot, params=params)
    path = library.path
    folder = path / PIECES_DIR
    folder.mkdir(exist_ok=True)
    digest = walk_hash(params)
    old = pieces_manifest(path)
    if old and (old.get("walk_hash") != digest or old.get("config_hash") != library.manifest.get("config_hash")):
        raise LibraryError(f"{path / PIECES_MANIFEST}: pieces built for walk section {old.get('walk_hash')} and "
                           f"library {old.get('config_hash')}; today {digest} / {library.manifest.get('config_hash')}:"
                           f" delete {folder} and {PIECES_MANIFEST} to rebuild")
    t0 = time.perf_counter()
    chosen = [e for e in library.entries
              if (profiles is None or e.request.profile in profiles) and (gaits is None or e.request.gait_type in gaits)
              and (box is None or (box[0] <= e.request.speed_m_s <= box[1] and box[2] <= e.request.step_length_m
                                   <= box[3]))]
    wanted = [PieceJob(e, k) for e in chosen for k in piece_kinds(params, e.request) if k in kinds]
    if "transition" in kinds:
        wanted += [PieceJob(a, "transition", b) for a, b in neighbour_pairs(library, chosen)]
    pieces = {p.name[:-4]: LibraryEntry.read(p) for p in folder.glob("*.npz")}
    centre = np.log([params.paper_speed_m_s, params.paper_step_length_m])  # the most asked-for gaits first
    jobs = sorted((replace(j, entry=j.entry.load_arrays(), dst=None if j.dst is None else j.dst.load_arrays())
                   for j in wanted if j.key not in pieces),
                  key=lambda j: float(np.abs(np.log([j.entry.request.speed_m_s, j.entry.request.step_length_m])
                                             - centre).sum()))
    solve_s = 0.0

    def write_index() -> None:
        rows = [{**p.meta(), "file": f"{PIECES_DIR}/{key}.npz"} for key, p in sorted(pieces.items())]
        replace_manifest(path, {"format_version": PIECES_FORMAT, "config_hash": library.manifest.get("config_hash"),
                                "walk_hash": digest, "pieces": rows}, PIECES_MANIFEST)

    for _, piece in imap_unordered(solve_piece, jobs, progress=progress, workers=workers, address=address, spec=spec):
        piece.write(folder)
        pieces[piece.key] = piece
        solve_s += piece.solve_time_s
        write_index()
    write_index()
    mine = [pieces[j.key] for j in wanted if j.key in pieces]
    per_kind = {k: f"{sum(p.verified for p in mine if p.request.step_kind == k)}/"
                   f"{sum(j.kind == k for j in wanted)}" for k in kinds}
    return PiecesSummary(len(wanted), sum(p.verified for p in mine), len(jobs), time.perf_counter() - t0, solve_s,
                         per_kind)


# --- use --------------------------------------------------------------------------------------------
class LibrarySteps:
    """walk.StoredSteps on a gait library: its entries' stored walk pieces, restored through the gate (kept once
    restored), the standing anchors and start / stop gaits they cover, and the nearest entry within a tolerance."""

    def __init__(self, planner: Planner, library: GaitLibrary, gait: str, profile: str,
                 weight: float, clearance_height_m: float) -> None:
        self.planner, self.library = planner, library
        self.gait, self.profile, self.weight, self.clearance = gait, profile, weight, clearance_height_m

    def _covered(self, kind: str | None = None) -> list[LibraryEntry]:
        """This walk's gait's entries (same profile, weight, clearance), with a stored piece of `kind`."""
        def same(a: float, b: float) -> bool:
            return abs(a - b) <= SAME_VALUE_REL * max(abs(a), abs(b), 1.0)

        return [e for e in self.library.entries
                if (e.request.gait_type, e.request.profile) == (self.gait, self.profile)
                and same(e.request.weight, self.weight) and same(e.request.clearance_height_m, self.clearance)
                and (kind is None or piece_key(e.key, kind) in self.library.pieces)]

    def _nearest(self, entries: list[LibraryEntry], speed: float, step: float) -> LibraryEntry | None:
        if not entries:
            return None
        d = self.library.distances_to(PlanRequest(self.gait, speed, step),
                                      [(e.request.speed_m_s, e.request.step_length_m) for e in entries])
        return entries[int(np.argmin(d))]

    def snap(self, segment: WalkSegment, tolerance: float) -> WalkSegment:
        e = self._nearest(self._covered(), segment.speed_m_s, segment.step_length_m)
        if e is None or abs(e.request.speed_m_s / segment.speed_m_s - 1) > tolerance \
                or abs(e.request.step_length_m / segment.step_length_m - 1) > tolerance:
            return segment
        return replace(segment, speed_m_s=e.request.speed_m_s, step_length_m=e.request.step_length_m)

    def anchor(self, default: WalkSegment, stop: bool) -> WalkSegment:
        limits = self.planner.params.walk
        vmax, lmax = limits.max_start_stop_speed_m_s, limits.max_stop_step_length_m if stop else np.inf
        fits = [e for e in self._covered("termination" if stop else "initiation")
                if e.request.speed_m_s <= vmax * (1 + SAME_VALUE_REL)
                and e.request.step_length_m <= lmax * (1 + SAME_VALUE_REL)]
        e = self._nearest(fits, default.speed_m_s, default.step_length_m)
        return default if e is None else replace(default, speed_m_s=e.request.speed_m_s,
                                                 step_length_m=e.request.step_length_m)

    def via(self, segment: WalkSegment, stop: bool) -> WalkSegment | None:
        kind = "termination" if stop else "initiation"
        if self._entry_of(segment.speed_m_s, segment.step_length_m, kind) is not None:
            return None  # stored itself
        near = self.anchor(replace(segment, steps=0), stop)
        tol = self.planner.params.walk.max_grid_tolerance
        if self._entry_of(near.speed_m_s, near.step_length_m, kind) is None \
                or abs(near.speed_m_s / segment.speed_m_s - 1) > tol \
                or abs(near.step_length_m / segment.step_length_m - 1) > tol:
            return None
        return near

    def route(self, a: WalkSegment, b: WalkSegment) -> tuple[WalkSegment, ...] | None:
        """The stored gaits to pass through from gait a to gait b so that every transition on the way is stored:
        () when a -> b is stored itself, None when a or b is not an entry or no route of at most MAX_ROUTE_HOPS
        stored transitions joins them (the shortest, breadth first)."""
        from ..walk import WalkSegment

        entries = self._covered()
        start, goal = (self._entry_of(seg.speed_m_s, seg.step_length_m, None, entries) for seg in (a, b))
        if start is None or goal is None or start.key == goal.key:
            return None
        by_key = {e.key: e for e in entries}
        paths = {start.key: (start.key,)}
        frontier = [start.key]
        for _ in range(MAX_ROUTE_HOPS):
            grown = []
            for key in frontier:
                for other in by_key:
                    if other not in paths and piece_key(key, "transition", other) in self.library.pieces:
                        paths[other] = paths[key] + (other,)
                        grown.append(other)
            if goal.key in paths:
                return tuple(WalkSegment(by_key[k].request.speed_m_s, by_key[k].request.step_length_m, 0)
                             for k in paths[goal.key][1:-1])
            frontier = grown
        return None

    def _entry_of(self, speed: float, step: float, kind: str | None,
                  entries: list[LibraryEntry] | None = None) -> LibraryEntry | None:
        """The entry at exactly this gait with a stored piece of this kind (None: any entry, of `entries`)."""
        e = self._nearest(self._covered(kind) if entries is None else entries, speed, step)
        same = e is not None and abs(e.request.speed_m_s - speed) <= SAME_VALUE_REL * speed \
            and abs(e.request.step_length_m - step) <= SAME_VALUE_REL * step
        return e if same else None

    def transient(self, request: PlanRequest, src: GaitPlan | None, dst: GaitPlan | None) -> GaitPlan | None:
        piece = self._piece(self.library.pieces, request, src, dst)
        if piece is None:
            return None
        try:
            return self.library.piece_plan(self.planner, piece)
        except PlannerError:
            return None  # fails today's gate: planned instead

    def infeasible(self, request: PlanRequest, src: GaitPlan | None, dst: GaitPlan | None) -> bool:
        return self._piece(self.library.infeasible, request, src, dst) is not None

    def _piece(self, pieces: dict[str, LibraryEntry], request: PlanRequest, src: GaitPlan | None,
               dst: GaitPlan | None) -> LibraryEntry | None:
        """The piece of `pieces` that is this transient step: between the entries' own plans (toe-off states equal
        to STATE_MATCH), at its timing (a transition: either end's), landing and weight."""
        from ..walk import toe_off_state

        kind = request.step_kind
        ends = {"initiation": (None, dst), "termination": (src, None), "transition": (src, dst)}.get(kind)
        if ends is None or (kind == "initiation" and request.start_state is not None):  # a walk continued from a state
            return None
        wanted = [p for p in ends if p is not None]
        if len(wanted) != (2 if kind == "transition" else 1):
            return None
        entries = [self.library.exact(p.request) for p in wanted]
        if None in entries:
            return None
        keys = [e.key for e in entries]
        piece = pieces.get(piece_key(keys[0], kind, keys[1] if kind == "transition" else None))
        if piece is None:
            return None
        for p, stored in zip(ends, (piece.request.start_state, piece.request.end_state)):
            if p is not None:  # the walk's periodic step is the entry's own solution (not, e.g., re-solved)
                state = np.asarray(toe_off_state(p))
                if stored is None or np.asarray(stored).shape != state.shape \
                        or np.max(np.abs(np.asarray(stored) - state)) > STATE_MATCH:
                    return None
        timings = [request] if kind != "transition" else [  # a transition: at either end's timing
            replace(request, speed_m_s=p.request.speed_m_s, step_length_m=p.request.step_length_m) for p in wanted]
        bare = replace(piece.request, start_state=None, end_state=None)
        if all(bare != replace(r, start_state=None, end_state=None) for r in timings):
            return None  # asked with another timing, landing or weight than the piece was solved for
        return piece


def library_steps(planner: Planner, library: GaitLibrary | None, request: WalkRequest) -> LibrarySteps | None:
    """The stored steps a walk request can use from this library (None: no library, or a request plan_walk will
    refuse anyway)."""
    from ..errors import InvalidRequestError

    if library is None or not request.segments:
        return None
    try:
        base = validate_request(request.periodic_request(0), planner.params, check_reachable=False)
    except (InvalidRequestError, TypeError, ValueError):
        return None
    return LibrarySteps(planner, library, base.gait_type, base.profile, base.weight, base.clearance_height_m)
