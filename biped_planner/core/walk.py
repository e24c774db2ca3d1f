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
from typing import TYPE_CHECKING, Any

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
    return replace(request, segments=tuple(checked),
                   start_state=None if request.start != "walking" else tuple(map(float, request.start_state)))


@dataclass
class WalkStep:
    """One step of a walk: its kind, the segment it belongs to (a transition: the one it leads into)."""

    kind: str  # initiation | periodic | transition | termination
    segment: int
    plan: GaitPlan
    plan_time_s: float  # wall time spent planning it (0 for a repeat of a segment's periodic step)
    answer_path: str = ""  # a periodic step: the path that answered (core.answer ANSWER_PATHS); else "transient"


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


def plan_walk(planner: Planner, request: WalkRequest, *,
              periodic: Callable[[PlanRequest], tuple[GaitPlan, str]] | None = None,  # (plan, its answer path)
              progress: Callable[[WalkProgress], None] | None = None,
              cancel: threading.Event | None = None) -> WalkPlan:
    """Plan a walk: the periodic steps (through `periodic`, e.g. the gait library; default a cold Planner.plan),
    then every transient step between them. The periodic plans are the walk's anchors: each segment's, one
    half-way between two segments that differ by more than walk.max_change_per_transition, and one at
    walk.max_start_stop_speed_m_s before a stop from (after a start into) a faster segment, and at most
    walk.max_stop_step_length_m before a stop from longer steps; an anchor without
    steps of its own is only the state where one transient step ends and the next begins. Raises what
    Planner.plan raises (a PlannerError naming the step that failed); nothing partial is returned."""
    from .errors import PlanCancelledError, SolverFailedError, VerificationError

    request = validate_walk(request, planner.params)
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
    if request.start == "standing" and first is not None:
        anchors.append((first, 0, 0))
    for i, seg in enumerate(request.segments):
        if anchors:
            a = anchors[-1][0]
            change = max(abs(a.speed_m_s - seg.speed_m_s) / max(a.speed_m_s, seg.speed_m_s),
                         abs(a.step_length_m - seg.step_length_m) / max(a.step_length_m, seg.step_length_m))
            if change > limits.max_change_per_transition:
                v, L = _blend(a, seg, 0.5)
                anchors.append((WalkSegment(round(v, 6), round(L, 6), 0), i, 0))
        anchors.append((seg, i, seg.steps))
    last = _standing_anchor(params, request.gait_type, request.segments[-1], request.profile, stop=True)
    if request.end == "standing" and last is not None:
        anchors.append((last, len(request.segments) - 1, 0))
    # Their periodic plans.
    plans, hows, times = [], [], []
    for k, (seg, index, _) in enumerate(anchors):
        if progress is not None:
            progress(WalkProgress(k, len(anchors), "periodic"))
        t0 = time.perf_counter()
        try:
            plan, how = plan_periodic(seg)
        except PlannerError as exc:  # name the segment whose periodic step (or anchor) failed
            exc.args = (f"walk segment {index} (periodic step {seg.speed_m_s:g} m/s x {seg.step_length_m:g} m): "
                        f"{exc}",) + exc.args[1:]
            raise
        plans.append(plan)
        hows.append(how)
        times.append(time.perf_counter() - t0)
    transient_times: list[float] = []

    def transient(kind: str, seg: int, r: PlanRequest, src: GaitPlan | None, dst: GaitPlan | None) -> WalkStep:
        """Plan one transient step (raises a PlannerError naming it)."""
        if cancel is not None and cancel.is_set():
            raise PlanCancelledError(0, time.perf_counter() - t_walk)
        k = len(transient_times)
        report = None
        if progress is not None:
            def report(sp, k=k, kind=kind):
                progress(WalkProgress(k, k + 1, kind, sp))
            progress(WalkProgress(k, k + 1, kind))
        t0 = time.perf_counter()
        # First on the neighbours' meshes, else on the uniform first mesh (each plans steps the other did not).
        meshes = (transient_mesh(planner, r.gait_type, src, dst), Mesh.uniform(planner.base_counts(r.gait_type)))
        for attempt, mesh in enumerate(meshes):
            try:
                plan = planner.plan(r, guess=transient_guess(src, dst), progress=report, cancel=cancel,
                                    check_reachable=False, mesh=mesh)
                break
            except (SolverFailedError, VerificationError) as exc:
                if attempt == len(meshes) - 1:
                    exc.args = (f"walk step {k} ({kind} into segment {seg}): {exc}",) + exc.args[1:]
                    raise
            except PlannerError as exc:
                exc.args = (f"walk step {k} ({kind} into segment {seg}): {exc}",) + exc.args[1:]
                raise
        transient_times.append(time.perf_counter() - t0)
        return WalkStep(kind, seg, plan, transient_times[-1], "transient")

    def bridge(src: GaitPlan, dst: GaitPlan, seg: int, depth: int = 0) -> list[WalkStep]:
        """Transition steps from one periodic plan's toe-off state to another's: one step at the destination's
        timing, else at the source's; one that fails both ways is split at a periodic state half-way, up to
        walk.max_transition_splits times."""
        for timing in (dst, src):
            r = _transient_request(base, "transition", timing.request.speed_m_s, timing.request.step_length_m,
                                   dst.request.step_length_m, toe_off_state(src), toe_off_state(dst))
            try:
                return [transient("transition", seg, r, src, dst)]
            except (SolverFailedError, VerificationError):
                if timing is src and depth >= limits.max_transition_splits:
                    raise
        v, L = _blend(WalkSegment(src.request.speed_m_s, src.request.step_length_m, 0),
                      WalkSegment(dst.request.speed_m_s, dst.request.step_length_m, 0), 0.5)
        mid, _ = plan_periodic(WalkSegment(round(v, 6), round(L, 6), 0))
        return bridge(src, mid, seg, depth + 1) + bridge(mid, dst, seg, depth + 1)

    steps: list[WalkStep] = []
    p0 = plans[0]
    into = (p0.request.speed_m_s, p0.request.step_length_m, p0.request.step_length_m)
    if request.start == "standing":
        steps.append(transient("initiation", 0, _transient_request(base, "initiation", *into, None,
                                                                   toe_off_state(p0)), None, p0))
    else:
        steps.append(transient("transition", 0, _transient_request(base, "transition", *into, request.start_state,
                                                                   toe_off_state(p0)), None, p0))
    for k, (_, index, n) in enumerate(anchors):
        steps += [WalkStep("periodic", index, plans[k], times[k] if j == 0 else 0.0, hows[k])
                  for j in range(n)]
        if k + 1 < len(anchors):
            steps += bridge(plans[k], plans[k + 1], anchors[k + 1][1])
    if request.end == "standing":
        pl = plans[-1]
        steps.append(transient("termination", len(request.segments) - 1, _transient_request(
            base, "termination", pl.request.speed_m_s, pl.request.step_length_m,
            limits.termination_step_fraction * pl.request.step_length_m, toe_off_state(pl), None), pl, None))
    return WalkPlan(request, steps, plans, toe_off_state(plans[-1]) if request.end == "walking" else None,
                    {"transient_s": float(sum(transient_times)), "periodic_s": float(sum(times)),
                     "total_s": time.perf_counter() - t_walk})
