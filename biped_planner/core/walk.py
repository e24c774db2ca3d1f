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
from typing import Any

import numpy as np

from .config import PlannerParams
from .errors import InvalidRequestError, PlannerError
from .gaits import GAIT_TYPES
from .guess import GuessBuilder, standing_posture
from .multistep import SteppedSamples, concatenate_steps
from .request import PlanRequest, validate_request
from .solution import GaitPlan
from .transcription import GaitTranscription, Mesh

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
    from .errors import UnreachableRequestError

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
    how: str = ""  # how the plan was found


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
                       "plan_time_s": s.plan_time_s, "iterations": s.plan.solver.iterations, "how": s.how,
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

    def build(tr: GaitTranscription, mesh: Mesh, lbx: np.ndarray, ubx: np.ndarray) -> np.ndarray:
        x0 = np.zeros(tr.layout.size)
        guesses = GuessBuilder(tr)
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
                duration = float(np.mean(tr.params.walk.stand_duration_s))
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


def _transient_request(base: PlanRequest, kind: str, speed: float, step: float, landing: float,
                       start: tuple[float, ...] | None, end: tuple[float, ...] | None) -> PlanRequest:
    return replace(base, gait_type=f"{base.base_gait}/{kind}", speed_m_s=speed, step_length_m=step,
                   landing_m=landing, start_state=start, end_state=end)


def _blend(a: WalkSegment, b: WalkSegment, s: float) -> tuple[float, float]:
    """Speed and step length a fraction s of the way from a to b (geometric)."""
    return (a.speed_m_s ** (1 - s) * b.speed_m_s ** s, a.step_length_m ** (1 - s) * b.step_length_m ** s)


def plan_walk(planner: Any, request: WalkRequest, *,
              periodic: Callable[[PlanRequest], tuple[GaitPlan, str]] | None = None,
              progress: Callable[[WalkProgress], None] | None = None,
              cancel: threading.Event | None = None) -> WalkPlan:
    """Plan a walk: the segments' periodic steps (through `periodic`, e.g. the gait library; default a cold
    Planner.plan), then every transient step from its neighbours. Raises what Planner.plan raises (a
    PlannerError naming the step that failed); nothing partial is returned."""
    request = validate_walk(request, planner.params)
    t_walk = time.perf_counter()
    limits = planner.params.walk

    def plan_periodic(r: PlanRequest) -> tuple[GaitPlan, str]:
        if periodic is not None:
            return periodic(r)
        return planner.plan(r, cancel=cancel), "cold"

    base = validate_request(request.periodic_request(0), planner.params)
    # Periodic plans of the segments, and the intermediate ones a large change needs.
    plans, hows, times = [], [], []
    total = len(request.segments)
    for i in range(len(request.segments)):
        if progress is not None:
            progress(WalkProgress(i, total, "periodic"))
        t0 = time.perf_counter()
        plan, how = plan_periodic(request.periodic_request(i))
        plans.append(plan)
        hows.append(how)
        times.append(time.perf_counter() - t0)
    transients: list[tuple[str, int, PlanRequest, GaitPlan | None, GaitPlan | None]] = []
    start_state = request.start_state
    if request.start == "standing":
        p0 = plans[0]
        transients.append(("initiation", 0, _transient_request(
            base, "initiation", p0.request.speed_m_s, p0.request.step_length_m, p0.request.step_length_m,
            None, toe_off_state(p0)), None, p0))
    else:
        p0 = plans[0]
        transients.append(("transition", 0, _transient_request(
            base, "transition", p0.request.speed_m_s, p0.request.step_length_m, p0.request.step_length_m,
            start_state, toe_off_state(p0)), None, p0))
    for i in range(1, len(plans)):
        a, b = request.segments[i - 1], request.segments[i]
        change = max(abs(a.speed_m_s - b.speed_m_s) / max(a.speed_m_s, b.speed_m_s),
                     abs(a.step_length_m - b.step_length_m) / max(a.step_length_m, b.step_length_m))
        chain = [plans[i - 1]]
        if change > limits.max_change_per_transition:  # two transient steps via a periodic state half-way
            v, s = _blend(a, b, 0.5)
            mid, _ = plan_periodic(replace(request.periodic_request(i), speed_m_s=round(v, 6),
                                           step_length_m=round(s, 6)))
            chain.append(mid)
        chain.append(plans[i])
        for src, dst in zip(chain[:-1], chain[1:]):
            speed = 0.5 * (src.request.speed_m_s + dst.request.speed_m_s)
            transients.append(("transition", i, _transient_request(
                base, "transition", speed, dst.request.step_length_m, dst.request.step_length_m,
                toe_off_state(src), toe_off_state(dst)), src, dst))
    if request.end == "standing":
        pl = plans[-1]
        transients.append(("termination", len(plans) - 1, _transient_request(
            base, "termination", pl.request.speed_m_s, pl.request.step_length_m, 0.0, toe_off_state(pl), None),
            pl, None))
    # Plan the transient steps.
    solved: list[tuple[GaitPlan, float]] = []
    for k, (kind, seg, r, src, dst) in enumerate(transients):
        if cancel is not None and cancel.is_set():
            from .errors import PlanCancelledError

            raise PlanCancelledError(0, time.perf_counter() - t_walk)
        report = None
        if progress is not None:
            def report(sp, k=k, kind=kind):
                progress(WalkProgress(k, len(transients), kind, sp))
            progress(WalkProgress(k, len(transients), kind))
        t0 = time.perf_counter()
        try:
            plan = planner.plan(r, guess=transient_guess(src, dst), progress=report, cancel=cancel,
                                check_reachable=False)
        except PlannerError as exc:
            exc.args = (f"walk step {k} ({kind} into segment {seg}): {exc}",) + exc.args[1:]
            raise
        solved.append((plan, time.perf_counter() - t0))
    # Assemble: transient steps around each segment's periodic steps.
    steps: list[WalkStep] = []
    queue = list(zip(transients, solved))
    first = queue.pop(0)
    steps.append(WalkStep(first[0][0], 0, first[1][0], first[1][1], "transient"))
    for i, plan in enumerate(plans):
        if i > 0:
            while queue and queue[0][0][0] == "transition" and queue[0][0][1] == i:
                (kind, seg, *_), (tp, tt) = queue.pop(0)
                steps.append(WalkStep(kind, seg, tp, tt, "transient"))
        for n in range(request.segments[i].steps):
            steps.append(WalkStep("periodic", i, plan, times[i] if n == 0 else 0.0, hows[i]))
    for (kind, seg, *_), (tp, tt) in queue:
        steps.append(WalkStep(kind, seg, tp, tt, "transient"))
    transient_s = sum(t for _, t in solved)
    return WalkPlan(request, steps, plans, toe_off_state(plans[-1]) if request.end == "walking" else None,
                    {"transient_s": transient_s, "periodic_s": float(sum(times)),
                     "total_s": time.perf_counter() - t_walk})
