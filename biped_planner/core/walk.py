"""Walks: from standing (or a previous walk's end) through segments of periodic steps to standing (or walking on).

A walk is a sequence of steps, each a GaitPlan through the verification gate:
    initiation (standing -> segment 0's periodic state at toe-off)
    segment 0's periodic step x n0
    transition(s) (one segment's periodic toe-off state -> the next one's; two when the change is large)
    ...
    termination (the last segment's periodic state -> standing: feet side by side, at rest)
A transient step is a gait of its own kind (gaits.make_gait("GAIT/KIND")): the same phases, model, contacts,
ZMP, friction, clearance, joint limits and landing cone as the periodic NLP, with boundary states (equality
constraints to the neighbouring periodic plans' toe-off state) in place of periodicity. Every step's frame is
its support heel; the legs swap at every heel strike.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from .config import PlannerParams
from .errors import InvalidRequestError, PlannerError, UnreachableRequestError
from .gaits import GAIT_TYPES
from .guess import GuessBuilder, standing_posture
from .multistep import SteppedSamples, concatenate_steps
from .request import PlanRequest, validate_request
from .solution import GaitPlan
from .transcription import GaitTranscription, Mesh, stand_duration_bounds

if TYPE_CHECKING:
    from .planner import Planner

STARTS = ("standing", "walking")
ENDS = ("standing", "walking")
STATE_SIZE = 14  # q (7 link angles, rad) and qd (rad/s) at toe-off, in the step's support-heel frame


@dataclass(frozen=True)
class WalkSegment:
    """Steps at one periodic gait: speed (m/s), step length (m), number of periodic steps."""

    speed_m_s: float
    step_length_m: float
    steps: int


@dataclass(frozen=True)
class WalkRequest:
    """What to walk. start "walking" continues from `start_state` (a previous walk's end_state, ended "walking")."""

    gait_type: str
    segments: tuple[WalkSegment, ...]
    start: str = "standing"
    end: str = "standing"
    start_state: tuple[float, ...] | None = None
    weight: float | None = None
    clearance_height_m: float | None = None
    profile: str | None = None
    # Relative tolerance (0: off) within which a segment is walked at the nearest stored gait (speed and step
    # length each): a walk the stored pieces cover is assembled without a solve.
    grid_tolerance: float = 0.0

    def periodic_request(self, i: int) -> PlanRequest:
        seg = self.segments[i]
        return PlanRequest(self.gait_type, seg.speed_m_s, seg.step_length_m, weight=self.weight,
                           clearance_height_m=self.clearance_height_m, profile=self.profile)


def _segment_error(i: int, name: str, reason: str, unreachable: bool = False) -> InvalidRequestError:
    cls = UnreachableRequestError if unreachable else InvalidRequestError
    return cls(f"segments[{i}].{name}", reason)


def validate_walk(request: WalkRequest, params: PlannerParams) -> WalkRequest:
    """Check every field before any solve; a bad segment is named by its index and field. Raises
    InvalidRequestError (UnreachableRequestError for a segment outside the reachable region)."""
    if not isinstance(request.gait_type, str) or request.gait_type not in GAIT_TYPES:
        raise InvalidRequestError("gait_type", f"unknown gait type {str(request.gait_type)[:40]!r}; "
                                               f"expected one of {GAIT_TYPES}")
    limits = params.walk
    segments = tuple(request.segments)
    if not segments:
        raise InvalidRequestError("segments", "a walk needs at least one segment")
    if len(segments) > limits.max_segments:
        raise InvalidRequestError("segments", f"{len(segments)} segments; at most {limits.max_segments}")
    if request.start not in STARTS:
        raise InvalidRequestError("start", f"unknown start {str(request.start)[:40]!r}; expected one of {STARTS}")
    if request.end not in ENDS:
        raise InvalidRequestError("end", f"unknown end {str(request.end)[:40]!r}; expected one of {ENDS}")
    if request.start == "walking":
        state = request.start_state
        if state is None or len(state) != STATE_SIZE or not all(math.isfinite(float(v)) for v in state):
            raise InvalidRequestError("start_state", f"start 'walking' needs the {STATE_SIZE} values of a previous "
                                                     "walk's end_state (q, qd), finite")
    elif request.start_state is not None and len(request.start_state) > 0:
        raise InvalidRequestError("start_state", "only a start 'walking' takes a start state")
    tol = request.grid_tolerance
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not 0.0 <= tol <= limits.max_grid_tolerance:
        raise InvalidRequestError("grid_tolerance", f"{tol!r}: a relative tolerance in [0, "
                                                    f"{limits.max_grid_tolerance:g}] (0: walk the segments as asked)")
    checked = []
    for i, seg in enumerate(segments):
        steps = seg.steps
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)):
            raise _segment_error(i, "steps", f"must be an integer, got {steps!r}")
        if not 1 <= steps <= limits.max_steps_per_segment:
            raise _segment_error(i, "steps", f"{steps} steps; a segment has 1..{limits.max_steps_per_segment}")
        try:
            validate_request(PlanRequest(request.gait_type, seg.speed_m_s, seg.step_length_m, weight=request.weight,
                                         clearance_height_m=request.clearance_height_m, profile=request.profile),
                             params)
        except InvalidRequestError as exc:
            if exc.field in ("speed_m_s", "step_length_m") or exc.field.startswith("step_period_s"):
                raise _segment_error(i, exc.field, exc.reason, exc.code == "unreachable") from None
            raise
        checked.append(WalkSegment(float(seg.speed_m_s), float(seg.step_length_m), int(steps)))
    return replace(request, segments=tuple(checked), grid_tolerance=float(tol),
                   start_state=None if request.start != "walking" else tuple(map(float, request.start_state)))


@dataclass
class WalkStep:
    """One step of a walk: its kind, the segment it belongs to (a transition: the one it leads into)."""

    kind: str  # initiation | periodic | transition | termination
    segment: int
    plan: GaitPlan
    plan_time_s: float  # wall time spent planning it (0 for a repeat of a segment's periodic step)
    # a periodic step: the path that answered (core.answer ANSWER_PATHS); a transient step: "transient" (planned)
    # or "stored" (a stored walk piece, restored through the gate)
    answer_path: str = ""


@dataclass
class WalkProgress:
    """Progress of plan_walk: which step is being planned, and the solver's latest iteration (if any)."""

    step: int  # index of the step (transient) or segment (periodic) being planned
    total: int
    kind: str
    solver: Any = None  # planner.SolveProgress


@dataclass
class WalkPlan:
    """A planned walk: every step verified; sample it with samples()."""

    request: WalkRequest
    steps: list[WalkStep]
    periodic_plans: list[GaitPlan]
    end_state: tuple[float, ...] | None  # ended "walking": the state the next walk starts from
    timings_s: dict[str, float] = field(default_factory=dict)  # transient, periodic, total

    @property
    def duration_s(self) -> float:
        return float(sum(s.plan.period_s for s in self.steps))

    def samples(self, rate_hz: float, joint_names: list[str], first_support_leg: str = "left") -> SteppedSamples:
        """The whole walk on one time grid (each step cut into ceil(T rate) equal intervals)."""
        return concatenate_steps([s.plan for s in self.steps], rate_hz, joint_names, first_support_leg)

    def summary(self) -> dict[str, Any]:
        """JSON-able: per step its kind, segment, timing and gate figures."""
        return {
            "gait": self.request.gait_type, "start": self.request.start, "end": self.request.end,
            "duration_s": self.duration_s, "timings_s": self.timings_s,
            "steps": [{"index": k, "kind": s.kind, "segment": s.segment, "period_s": s.plan.period_s,
                       "speed_m_s": s.plan.request.speed_m_s, "landing_m": s.plan.request.landing_distance_m,
                       "plan_time_s": s.plan_time_s, "iterations": s.plan.solver.iterations,
                       "answer_path": s.answer_path,
                       "intervals_per_phase": list(s.plan.intervals_per_phase),
                       "verification": dict(s.plan.verification), "metrics": dict(s.plan.metrics)}
                      for k, s in enumerate(self.steps)],
            "end_state": None if self.end_state is None else list(self.end_state),
        }


def toe_off_state(plan: GaitPlan) -> tuple[float, ...]:
    """A periodic plan's state at its start (toe-off, SSP start): q then qd, in its support-heel frame."""
    first = plan.phases[0]
    return tuple(float(v) for v in np.concatenate([first.q[:, 0], first.qd[:, 0]]))


def _resampled(plan: GaitPlan, tr: GaitTranscription, mesh: Mesh, phase_name: str,
               i: int) -> dict[str, np.ndarray] | None:
    """A plan's phase of this name resampled on the mesh of phase i of tr (None: the plan has no such phase)."""
    old = next((ph for ph in plan.phases if ph.phase.name == phase_name), None)
    if old is None:
        return None
    v = old.interpolate(mesh.point_fractions(i) * old.duration)
    return {"q": v["q"], "qd": v["qd"], "qdd": v["qdd"], "u": v["u"], "lam": v["forces"] / tr.model.body_weight_n}


def transient_guess(source: GaitPlan | None, target: GaitPlan | None) -> Callable:
    """The cold start of a transient step: its step phases blended over the step from the source plan's to the
    target plan's (standing where there is none: an initiation starts from the standing posture, a termination
    ends in it), its standing phase at the standing posture with static forces."""

    def build(guesses: GuessBuilder, mesh: Mesh, lbx: np.ndarray, ubx: np.ndarray) -> np.ndarray:
        tr = guesses.tr
        x0 = np.zeros(tr.layout.size)
        stand_q = standing_posture(tr.model)
        step_phases = [ph for ph in tr.gait.phases if ph.group != "stand"]
        ref = target if target is not None else source

        def standing(i: int, ph_name: str) -> dict[str, np.ndarray]:
            npts = 2 * mesh.counts[i] + 1
            q = np.repeat(stand_q[:, None], npts, axis=1)
            u, lam = guesses.static_forces(ph_name, stand_q)
            return {"q": q, "qd": np.zeros_like(q), "qdd": np.zeros_like(q),
                    "u": np.repeat(u[:, None], npts, axis=1), "lam": np.repeat(lam[:, None], npts, axis=1)}

        for i, ph in enumerate(tr.gait.phases):
            if ph.group == "stand":
                parts = standing(i, ph.name)
                duration = float(np.mean(stand_duration_bounds(tr.gait, ph, tr.params)))
            else:
                j = step_phases.index(ph)
                a = _resampled(source, tr, mesh, ph.name, i) if source is not None else None
                b = _resampled(target, tr, mesh, ph.name, i) if target is not None else None
                a = a or standing(i, ph.name)
                b = b or standing(i, ph.name)
                s = np.clip((j + mesh.point_fractions(i)) / len(step_phases), 0.0, 1.0)
                parts = {k: (1 - s) * a[k] + s * b[k] for k in a}
                duration = next(p.duration for p in ref.phases if p.phase.name == ph.name)
            for name, value in parts.items():
                tr.layout.put(x0, f"{ph.name}.{name}", value)
            tr.layout.put(x0, f"{ph.name}.duration", duration)
        return x0

    return build


def transient_mesh(planner: Planner, gait_key: str, source: GaitPlan | None, target: GaitPlan | None) -> Mesh:
    """A transient step's first mesh: its swing on the source plan's single-support mesh, its double support on
    the target's (the boundary states come from those plans, refined where they needed it: on the uniform first
    mesh a transition between two neighbouring plans, or a plan to itself, could be infeasible), a standing phase
    uniform."""
    from .gaits import make_gait

    counts = planner.base_counts(gait_key)
    out = []
    for i, ph in enumerate(make_gait(gait_key, planner.params.dsp1_fraction_bounds).phases):
        ref = (source or target) if ph.group == "ssp" else (target or source)
        old = None if ph.group == "stand" or ref is None else next(
            (p for p in ref.phases if p.phase.name == ph.name), None)
        out.append(np.asarray(old.fractions, float) if old is not None else np.full(counts[i], 1.0 / counts[i]))
    return Mesh(tuple(out))


def _transient_request(base: PlanRequest, kind: str, speed: float, step: float, landing: float,
                       start: tuple[float, ...] | None, end: tuple[float, ...] | None) -> PlanRequest:
    return replace(base, gait_type=f"{base.base_gait}/{kind}", speed_m_s=speed, step_length_m=step,
                   landing_m=landing, start_state=start, end_state=end)


def start_request(base: PlanRequest, into: GaitPlan, kind: str = "initiation",
                  start_state: tuple[float, ...] | None = None) -> PlanRequest:
    """The request of a walk's first transient step into a periodic plan: an initiation from standing (or a
    transition from start_state) at that plan's timing, ending in its toe-off state."""
    r = into.request
    return _transient_request(base, kind, r.speed_m_s, r.step_length_m, r.step_length_m, start_state,
                              toe_off_state(into))


def transition_requests(base: PlanRequest, src: GaitPlan, dst: GaitPlan) -> tuple[PlanRequest, PlanRequest]:
    """The requests of a transition from one periodic plan's toe-off state to another's, in the order tried: at
    the destination's timing, then at the source's (landing where the destination's steps land)."""
    return tuple(_transient_request(base, "transition", t.request.speed_m_s, t.request.step_length_m,
                                    dst.request.step_length_m, toe_off_state(src), toe_off_state(dst))
                 for t in (dst, src))


def stop_request(params: PlannerParams, base: PlanRequest, out_of: GaitPlan) -> PlanRequest:
    """The request of a walk's termination out of a periodic plan (from its toe-off state to standing)."""
    r = out_of.request
    return _transient_request(base, "termination", r.speed_m_s, r.step_length_m,
                              params.walk.termination_step_fraction * r.step_length_m, toe_off_state(out_of), None)


class StoredSteps(Protocol):
    """Where a walk's steps may be found instead of planned (core.library.pieces: the gait library's stored walk
    pieces). Every answer is a plan through the gate; None: not stored, plan it."""

    def snap(self, segment: WalkSegment, tolerance: float) -> WalkSegment:
        """The stored gait within `tolerance` (relative, speed and step length) of the segment, else the segment."""

    def anchor(self, default: WalkSegment, stop: bool) -> WalkSegment:
        """A standing anchor (a start into, or stop from, a slower gait) the store covers, else `default`."""

    def via(self, segment: WalkSegment, stop: bool) -> WalkSegment | None:
        """The stored gait near a segment that is not stored itself, for a walk to start into (stop from) and
        reach the segment by a transition (None: the segment is stored, or no stored gait is near)."""

    def transient(self, request: PlanRequest, src: GaitPlan | None, dst: GaitPlan | None) -> GaitPlan | None:
        """The stored transient step of this request between these periodic plans."""

    def route(self, a: WalkSegment, b: WalkSegment) -> tuple[WalkSegment, ...] | None:
        """The stored gaits (0 steps each) to pass through from gait a to gait b so that every transition on the
        way is stored (): a -> b is; None: no such route, plan the transition)."""

    def infeasible(self, request: PlanRequest, src: GaitPlan | None, dst: GaitPlan | None) -> bool:
        """The store's build tried this transient step between these periodic plans at every timing and mesh, and
        the solver failed on each: a transition is split at once."""


def _blend(a: WalkSegment, b: WalkSegment, s: float) -> tuple[float, float]:
    """Speed and step length a fraction s of the way from a to b (geometric)."""
    return (a.speed_m_s ** (1 - s) * b.speed_m_s ** s, a.step_length_m ** (1 - s) * b.step_length_m ** s)


def _standing_anchor(params: PlannerParams, gait: str, seg: WalkSegment, profile: str | None,
                     stop: bool = False) -> WalkSegment | None:
    """The periodic gait a walk starts from standing into (stop: stops into standing from) when `seg` is faster
    than walk.max_start_stop_speed_m_s (a stop: or its steps longer than walk.max_stop_step_length_m): the slower
    speed at the step length nearest seg's (a stop: at most that long) inside the reachable region (None: seg
    itself is slow and short enough, or no such step length is in the region)."""
    from .request import region_speed_span

    vmax = params.walk.max_start_stop_speed_m_s
    lmax = params.walk.max_stop_step_length_m if stop else math.inf
    if seg.speed_m_s <= vmax and seg.step_length_m <= lmax:
        return None
    speed = min(seg.speed_m_s, vmax)
    lengths = np.linspace(params.reachable_step_length_m[0], params.reachable_step_length_m[1], 101)
    wanted = min(seg.step_length_m, lmax)
    spans = [(float(s), region_speed_span(params, gait, float(s), profile)) for s in (wanted, *lengths)
             if s <= lmax + 1e-12]
    inside = [s for s, span in spans if span is not None and span[0] <= speed <= span[1]]
    if not inside:
        return None
    step = min(inside, key=lambda s: abs(s - wanted))
    return WalkSegment(speed, round(float(step), 4), 0)


@dataclass
class TransientJob:
    """One transient step to plan: the timings to try in turn (a transition: the destination's, then the source's),
    each first on the neighbours' meshes, then on the uniform first mesh. Sent to a planner process as it is
    (its plans without their model: strip_model)."""

    kind: str
    segment: int
    index: int  # the transient step's number in the walk (error messages)
    requests: tuple[PlanRequest, ...]
    src: GaitPlan | None
    dst: GaitPlan | None
    splittable: bool = False  # a transition: every timing failing asks for a split (None), not an error


def strip_model(plan: GaitPlan | None) -> GaitPlan | None:
    """A plan without its model (CasADi functions: not sent between processes); the receiver puts its own back."""
    return None if plan is None else replace(plan, model=None)


def solve_transient(planner: Planner, job: TransientJob, progress: Callable | None = None,
                    cancel: Any = None) -> tuple[GaitPlan | None, float]:
    """Plan one transient step -> (plan, wall time); (None, time) when a splittable transition fails every timing.
    Raises a PlannerError naming the step. Module-level: a planner process runs it (core.pool.PlannerProcesses)."""
    from .errors import PlanCancelledError, SolverFailedError, VerificationError

    t0 = time.perf_counter()
    name = f"walk step {job.index} ({job.kind} into segment {job.segment})"
    last: PlannerError | None = None
    # Each timing on the neighbours' meshes, then on the uniform first mesh (all timings on the neighbours' meshes
    # first helped one three-phase walk and hurt two others: docs/benchmark.md, lever 16).
    attempts = [(r, mesh) for r in job.requests for mesh in (transient_mesh(planner, r.gait_type, job.src, job.dst),
                                                              Mesh.uniform(planner.base_counts(r.gait_type)))]
    for r, mesh in attempts:
        if cancel is not None and cancel.is_set():
            raise PlanCancelledError(0, time.perf_counter() - t0)
        try:
            return planner.plan(r, guess=transient_guess(job.src, job.dst), progress=progress, cancel=cancel,
                                check_reachable=False, mesh=mesh,
                                max_iterations=planner.params.walk.transient_iteration_cap(job.kind),
                                stall_iterations=planner.params.walk.transient_stall_iterations
                                ), time.perf_counter() - t0
        except (SolverFailedError, VerificationError) as exc:
            last = exc
        except PlannerError as exc:
            exc.args = (f"{name}: {exc}",) + exc.args[1:]
            raise
    if job.splittable:
        return None, time.perf_counter() - t0
    assert last is not None
    last.args = (f"{name}: {last}",) + last.args[1:]
    raise last


def solve_stripped(planner: Planner, job: TransientJob, cancel: Any = None,
                   report: Callable | None = None) -> tuple[GaitPlan | None, float]:
    """solve_transient in a planner process (report: its solver progress): the plan goes back without its model."""
    plan, wall = solve_transient(planner, job, report, cancel)
    return strip_model(plan), wall


def build_transient_nlps(planner: Planner, job: tuple[str, dict[str, tuple[int, ...]]], cancel: Any = None,
                         report: Callable | None = None) -> float:
    """Build the transient steps' NLPs and cold-start solvers a walk between periodic plans on these meshes needs
    (job: profile, {gait: interval counts}, e.g. a gait library's common meshes): a planner process's warm-up
    (core.pool.PlannerProcesses.on_every_process). Returns the build time (s)."""
    from .gaits import make_gait

    t0 = time.perf_counter()
    profile, meshes = job
    for gait, counts in meshes.items():
        periodic_counts = dict(zip((ph.name for ph in make_gait(gait, planner.params.dsp1_fraction_bounds).phases),
                                   counts))
        for kind in ("initiation", "transition", "termination"):
            key = f"{gait}/{kind}"
            base = planner.base_counts(key)
            phases = make_gait(key, planner.params.dsp1_fraction_bounds).phases
            step_counts = tuple(base[i] if ph.group == "stand" else periodic_counts.get(ph.name, base[i])
                                for i, ph in enumerate(phases))
            planner.solver_for(key, step_counts, profile).variant("cold")
    return time.perf_counter() - t0


class _Slot:
    """A place in the walk's step sequence: periodic steps (known at once) or a transient step (pending)."""

    def __init__(self, steps: list[WalkStep] | None = None, job: TransientJob | None = None, depth: int = 0) -> None:
        self.steps, self.job, self.depth = steps, job, depth
        self.future: Any = None


def plan_walk(planner: Planner, request: WalkRequest, *,
              periodic: Callable[[PlanRequest], tuple[GaitPlan, str]] | None = None,  # (plan, its answer path)
              progress: Callable[[WalkProgress], None] | None = None,
              cancel: threading.Event | None = None, pool: Any = None,
              on_steps: Callable[[list[WalkStep]], None] | None = None,
              stored: StoredSteps | None = None) -> WalkPlan:
    """Plan a walk: the periodic steps (through `periodic`, e.g. the gait library; default a cold Planner.plan),
    then every transient step between them. The periodic plans are the walk's anchors: each segment's, one
    half-way between two segments that differ by more than walk.max_change_per_transition, and one at
    walk.max_start_stop_speed_m_s before a stop from (after a start into) a faster segment, and at most
    walk.max_stop_step_length_m before a stop from longer steps; an anchor without
    steps of its own is only the state where one transient step ends and the next begins. Raises what
    Planner.plan raises (a PlannerError naming the step that failed); nothing partial is returned.

    Order (with a pool or on_steps; else every periodic plan first): the first anchor's periodic plan, then the
    start's transient step, then each further anchor's plan followed by the transition into it, the termination
    last. pool (core.pool.PlannerProcesses): the transient
    steps are solved there, side by side and beside the periodic plans here (each depends only on its two
    neighbouring periodic plans); a pool that cannot take a job leaves the rest to this process. on_steps(prefix):
    called each time the walk's leading steps that are all planned (each through the gate) grow, with those steps.
    stored: where transient steps may be found instead of planned (answer_path "stored"); it also picks the
    standing anchors it covers and, with the request's grid_tolerance, the stored gait nearest each segment; between
    two stored gaits whose transition is not stored, the stored gaits whose stored transitions join them (anchors
    without steps of their own)."""
    from .errors import PlanCancelledError

    request = validate_walk(request, planner.params)
    if stored is not None and request.grid_tolerance > 0:
        request = replace(request, segments=tuple(stored.snap(seg, request.grid_tolerance)
                                                  for seg in request.segments))
    t_walk = time.perf_counter()
    params, limits = planner.params, planner.params.walk
    base = validate_request(request.periodic_request(0), params)

    def plan_periodic(seg: WalkSegment) -> tuple[GaitPlan, str]:
        r = replace(request.periodic_request(0), speed_m_s=seg.speed_m_s, step_length_m=seg.step_length_m)
        if periodic is not None:
            return periodic(r)
        return planner.plan(r, cancel=cancel), "cold"

    # Anchors: (segment, index of the request's segment it belongs to, periodic steps there).
    anchors: list[tuple[WalkSegment, int, int]] = []
    first = _standing_anchor(params, request.gait_type, request.segments[0], request.profile)
    if stored is not None and request.start == "standing":  # a start the store holds (its initiation restored)
        first = stored.anchor(first, stop=False) if first is not None else (
            stored.via(request.segments[0], stop=False) if limits.start_stop_via_stored_gait else None)
    if request.start == "standing" and first is not None:
        anchors.append((first, 0, 0))

    def route(a: WalkSegment, b: WalkSegment) -> tuple[WalkSegment, ...] | None:
        """Between two stored gaits: the stored gaits whose stored transitions join them (StoredSteps.route)."""
        return None if stored is None else stored.route(a, b)

    for i, seg in enumerate(request.segments):
        if anchors:
            a = anchors[-1][0]
            change = max(abs(a.speed_m_s - seg.speed_m_s) / max(a.speed_m_s, seg.speed_m_s),
                         abs(a.step_length_m - seg.step_length_m) / max(a.step_length_m, seg.step_length_m))
            via_store = route(a, seg)
            if via_store is not None:
                anchors += [(mid, i, 0) for mid in via_store]
            elif change > limits.max_change_per_transition:
                v, L = _blend(a, seg, 0.5)
                anchors.append((WalkSegment(round(v, 6), round(L, 6), 0), i, 0))
        anchors.append((seg, i, seg.steps))
    last = _standing_anchor(params, request.gait_type, request.segments[-1], request.profile, stop=True)
    if stored is not None and request.end == "standing":  # a stop the store holds (its termination restored)
        last = stored.anchor(last, stop=True) if last is not None else (
            stored.via(request.segments[-1], stop=True) if limits.start_stop_via_stored_gait else None)
    if request.end == "standing" and last is not None:
        anchors += [(mid, len(request.segments) - 1, 0) for mid in route(request.segments[-1], last) or ()]
        anchors.append((last, len(request.segments) - 1, 0))

    slots: list[_Slot] = []  # the walk's steps in order
    pending: list[_Slot] = []  # transient steps in the pool
    transient_times: list[float] = []
    published = [0]  # steps handed to on_steps so far
    counter = [0]  # transient steps so far
    in_pool = [pool]  # None once the pool failed to take a job

    def stopped() -> None:
        if cancel is not None and cancel.is_set():
            raise PlanCancelledError(0, time.perf_counter() - t_walk)

    def submit(slot: _Slot) -> None:
        """Start a transient step: in the pool, or here and now (a stored one is there already)."""
        stopped()
        if slot.steps is not None:
            return
        job = slot.job
        if job.splittable and stored is not None and stored.infeasible(job.requests[0], job.src, job.dst):
            resolve(slot, None, 0.0)  # known to fail at both timings (the store's build): split at once
            return
        if progress is not None:
            progress(WalkProgress(job.index, job.index + 1, job.kind))
        if in_pool[0] is not None:
            try:
                slot.future = in_pool[0].submit(solve_stripped, replace(
                    job, src=strip_model(job.src), dst=strip_model(job.dst)), (job.index, job.kind))
                pending.append(slot)
                return
            except Exception:  # noqa: BLE001  a broken pool: this process plans the rest
                in_pool[0] = None
        report = None
        if progress is not None:
            def report(sp, job=job):
                progress(WalkProgress(job.index, job.index + 1, job.kind, sp))
        resolve(slot, *solve_transient(planner, job, report, cancel))

    def resolve(slot: _Slot, plan: GaitPlan | None, wall: float) -> None:
        """A transient step's answer: its step, or (a transition failing every timing) a split half-way."""
        job = slot.job
        transient_times.append(wall)  # a split transition's failed timings too
        if plan is not None:
            if plan.model is None:
                plan.model = planner.model
            slot.steps = [WalkStep(job.kind, job.segment, plan, wall, "transient")]
            return
        src, dst = job.src, job.dst
        v, L = _blend(WalkSegment(src.request.speed_m_s, src.request.step_length_m, 0),
                      WalkSegment(dst.request.speed_m_s, dst.request.step_length_m, 0), 0.5)
        mid, _ = plan_periodic(WalkSegment(round(v, 6), round(L, 6), 0))
        left, right = bridge(src, mid, job.segment, slot.depth + 1), bridge(mid, dst, job.segment, slot.depth + 1)
        i = slots.index(slot)
        slots[i:i + 1] = [left, right]
        submit(left)
        submit(right)

    def bridge(src: GaitPlan, dst: GaitPlan, seg: int, depth: int = 0) -> _Slot:
        """The transition from one periodic plan's toe-off state to another's: one step at the destination's
        timing, else at the source's; one that fails both ways is split at a periodic state half-way, up to
        walk.max_transition_splits times."""
        requests = transition_requests(base, src, dst)
        counter[0] += 1
        return found(_Slot(job=TransientJob("transition", seg, counter[0] - 1, requests, src, dst,
                                            splittable=depth < limits.max_transition_splits), depth=depth))

    def transient_slot(kind: str, seg: int, r: PlanRequest, src: GaitPlan | None, dst: GaitPlan | None) -> _Slot:
        counter[0] += 1
        return found(_Slot(job=TransientJob(kind, seg, counter[0] - 1, (r,), src, dst)))

    def found(slot: _Slot) -> _Slot:
        """A transient step the store holds: its step at once (submit leaves it alone)."""
        job = slot.job
        plan = None if stored is None else stored.transient(job.requests[0], job.src, job.dst)
        if plan is not None:
            slot.steps = [WalkStep(job.kind, job.segment, plan, 0.0, "stored")]
        return slot

    def collect(block: bool) -> None:
        """Take the pool's finished steps (block: until none is left); hand on the grown prefix."""
        from concurrent.futures import FIRST_COMPLETED, wait

        while pending:
            stopped()
            done, _ = wait([s.future for s in pending], timeout=0.05 if block else 0, return_when=FIRST_COMPLETED)
            for (index, kind), sp in in_pool[0].reports() if in_pool[0] is not None else ():
                if progress is not None:  # the pool's solver progress, as the steps planned here report theirs
                    progress(WalkProgress(index, index + 1, kind, sp))
            if not done:
                if block:
                    continue
                break
            for slot in [s for s in pending if s.future in done]:
                pending.remove(slot)
                try:
                    answer = slot.future.result()
                except PlannerError:
                    raise
                except Exception:  # noqa: BLE001  the pool broke (a process died): this process plans it and the rest
                    in_pool[0] = None
                    answer = solve_transient(planner, slot.job, None, cancel)
                resolve(slot, *answer)
            publish()
        publish()

    def publish() -> None:
        if on_steps is None:
            return
        prefix: list[WalkStep] = []
        for slot in slots:
            if slot.steps is None:
                break
            prefix += slot.steps
        if len(prefix) > published[0]:
            published[0] = len(prefix)
            on_steps(prefix)

    plans, answer_paths, times = [], [], []
    early = pool is not None or on_steps is not None  # each transient step as soon as its neighbours are planned

    def plan_anchor(k: int) -> None:
        seg, index, _ = anchors[k]
        if progress is not None:
            progress(WalkProgress(k, len(anchors), "periodic"))
        stopped()
        t0 = time.perf_counter()
        try:
            plan, answer_path = plan_periodic(seg)
        except PlannerError as exc:  # name the segment whose periodic step (or anchor) failed
            exc.args = (f"walk segment {index} (periodic step {seg.speed_m_s:g} m/s x {seg.step_length_m:g} m): "
                        f"{exc}",) + exc.args[1:]
            raise
        plans.append(plan)
        answer_paths.append(answer_path)
        times.append(time.perf_counter() - t0)

    def add_slots(k: int) -> _Slot:
        """Anchor k's place in the walk: the transient step into it, then its periodic steps."""
        _, index, n = anchors[k]
        plan = plans[k]
        if k == 0:  # the start's transient step first: the walk's first steps go out early (on_steps)
            kind = "initiation" if request.start == "standing" else "transition"
            slot = transient_slot(kind, 0, start_request(base, plan, kind, request.start_state), None, plan)
        else:
            slot = bridge(plans[k - 1], plan, index)
        slots.append(slot)
        slots.append(_Slot(steps=[WalkStep("periodic", index, plan, times[k] if j == 0 else 0.0, answer_paths[k])
                                  for j in range(n)]))
        return slot

    try:
        if early:
            for k in range(len(anchors)):
                plan_anchor(k)
                submit(add_slots(k))
                collect(block=False)
        else:  # every periodic plan first: a segment that has none costs no transient solve
            for k in range(len(anchors)):
                plan_anchor(k)
            for slot in [add_slots(k) for k in range(len(anchors))]:
                submit(slot)
        if request.end == "standing":
            pl = plans[-1]
            slot = transient_slot("termination", len(request.segments) - 1, stop_request(params, base, pl), pl, None)
            slots.append(slot)
            submit(slot)
        collect(block=True)
    except BaseException:
        if pending and in_pool[0] is not None:  # the pool's other steps stop (within an iteration; queued: at once)
            in_pool[0].cancel_running()
        raise
    steps = [step for slot in slots for step in slot.steps]
    return WalkPlan(request, steps, plans, toe_off_state(plans[-1]) if request.end == "walking" else None,
                    {"transient_s": float(sum(transient_times)), "periodic_s": float(sum(times)),
                     "total_s": time.perf_counter() - t_walk})
