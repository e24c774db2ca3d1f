"""Closing the loop in MuJoCo (issue 36): track a walk, and at chosen toe-offs send the simulated measured state to
the planner and splice its new walk in, as a controller takes a new JointTrajectory.

The measured state is what sensors give (core.state.MeasuredState): the six joint encoders (optionally with
Gaussian noise), the base pose and twist (MuJoCo's planar root: x, z, pitch and rates), the stance leg of the plan
being tracked. The planner runs in this process; its latency counts: with `latency="measured"` the simulation keeps
tracking the old trajectory for the measured wall time of the plan, then takes the new one at the point where the
measurement time plus that latency falls (joint_trajectory_controller with header.stamp = the measurement's time
starts a trajectory whose start lies in the past at the matching point); `latency="zero"` takes it at the
measurement (the bound: a planner that answers at once); a number is a modelled latency in seconds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import InvalidRequestError
from ..core.state import (
        BaseState,
    MeasuredState,
    ModelState,
    StateTolerances,
    replan_request,
    to_model_state,
)
from ..core.urdf import DEFAULT_JOINT_NAMES
from ..core.walk import WalkPlan, WalkSegment
from .mjcf import LEGS
from .reference import Reference, from_walk
from .runner import STOP_COMPLETED, Plant, SimConfig, _fall, make_plant, servo_command, start_state
from .walking import HOLD_S, REST_PITCH_RAD, REST_TRAVEL_M, REST_WINDOW_S

SIM_TOLERANCES = StateTolerances(stance_rate_to="base")

# "step": only the step the measured toe-off starts is re-planned (core.state.replan_step), the walk's later steps
# kept; "walk": the whole remainder, plan_walk with start "walking" from the measured state (its periodic steps
# from `periodic`, its termination solved again).
REPLAN_MODES = ("step", "walk")
TOE_OFF_KINDS = ("periodic", "transition")  # steps that start at toe-off and can be re-planned from their start


@dataclass(frozen=True)
class ReplanConfig:
    """When and how to re-plan; push and sensor noise (units in the names)."""

    replan_steps: tuple[int, ...] = ()  # re-plan at the toe-off that starts these steps of the original walk
    latency: str | float = "measured"  # "measured" (the plan's wall time), "zero", or seconds
    push_n_s: float = 0.0  # horizontal impulse on the torso (+x), at mid single support of push_step
    push_step: int = 2
    push_duration_s: float = 0.1
    noise_position_rad: float = 0.0  # joint-state noise (std) on the measured positions ...
    noise_velocity_rad_s: float = 0.0  # ... and rates
    seed: int = 0
    # The stance foot's measured rotation at toe-off (the two-phase gait's front toe is landing) is absorbed by its
    # ankle (StateTolerances.stance_rate_to "base"): with "joints" the re-plans started 0.33-0.48 rad/s off in every
    # link and the paper case's took 446 iterations to a wild step that fell (docs/closed_loop.md).
    tolerances: StateTolerances = SIM_TOLERANCES
    cone: str = "pyramidal"  # MuJoCo's friction cone: "pyramidal" (the default) or "elliptic" (PyBullet: pyramidal)
    # The re-plan waits for the actual toe-off: from the planned one minus window[0] to plus window[1] (s), the first
    # physics step at which the rear foot carries no load (a foot contact switch) and the measured state passes
    # core.state's checks (stance foot flat and at rest) is taken; none in the window: the last step's state is sent
    # and its refusal is the outcome (a pushed robot is ahead of or behind its plan).
    window_s: tuple[float, float] = (0.0, 0.2)
    unloaded_n: float = 1.0  # the rear foot is off the ground below this normal force (N)


@dataclass
class ReplanEvent:
    """One re-plan: when it was measured, what the planner answered, when the answer was taken."""

    step: int  # the original walk's step whose toe-off it measured
    t_measured_s: float  # (the planned toe-off was at t_measured_s - late_s)
    latency_s: float  # the plan's wall time (what "measured" latency used)
    t_applied_s: float | None  # None: refused or failed, the old trajectory kept
    outcome: str  # "planned" or the error's code and message
    adjusted: dict[str, float] = field(default_factory=dict)
    residuals: dict[str, float] = field(default_factory=dict)


@dataclass
class ReplanRun:
    """A closed-loop run: did it walk to the end and stand; the re-plans made."""

    walked: bool
    stood: bool
    stop_reason: str
    t_stop_s: float
    final_travel_m: float
    final_pitch_range_rad: float
    events: list[ReplanEvent]
    t: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray


def remaining_segments(walk: WalkPlan, step: int) -> tuple[WalkSegment, ...]:
    """The segments still to walk from the toe-off that starts `step`: the step's segment with the periodic steps
    left after it (at least 1; the re-plan's first step, a transition from the measured state, takes `step`'s
    place), then the later segments as requested."""
    seg = walk.steps[step].segment
    left = sum(1 for s in walk.steps[step:] if s.kind == "periodic" and s.segment == seg)
    first = walk.request.segments[seg]
    rest = tuple(walk.request.segments[seg + 1:])
    return (WalkSegment(first.speed_m_s, first.step_length_m, max(1, left - 1)),) + rest


def measure(plant: Plant, stance: str, stamp_s: float, rng: np.random.Generator | None = None,
            noise_position_rad: float = 0.0, noise_velocity_rad_s: float = 0.0) -> MeasuredState:
    """The simulated sensors: joint encoders (with noise), the planar base pose and twist, the stance."""
    qpos, qvel = plant.qpos, plant.qvel
    pos, vel = qpos[3:9].copy(), qvel[3:9].copy()
    if rng is not None:
        pos += rng.normal(0.0, noise_position_rad, 6) if noise_position_rad > 0 else 0.0
        vel += rng.normal(0.0, noise_velocity_rad_s, 6) if noise_velocity_rad_s > 0 else 0.0
    base = BaseState(*(float(v) for v in qpos[:3]), *(float(v) for v in qvel[:3]))
    return MeasuredState(tuple(DEFAULT_JOINT_NAMES), tuple(map(float, pos)), tuple(map(float, vel)), base, stance,
                         stamp_s)


class Replanner:
    """Plans a walk's remainder from a measured state in this process (the node's way: periodic steps from the
    gait library); answers are cached by state, so runs that differ only in latency share one solve (a solve is
    deterministic for the same state)."""

    def __init__(self, planner, periodic: Callable | None = None, mode: str = "step") -> None:
        if mode not in REPLAN_MODES:
            raise ValueError(f"mode must be one of {REPLAN_MODES}")
        self.planner = planner
        self.periodic = periodic
        self.mode = mode
        self._cache: dict[tuple, tuple] = {}

    def __call__(self, walk: WalkPlan, step: int, state: MeasuredState,
                 tol: StateTolerances) -> tuple[WalkPlan | None, ModelState | None, float, str]:
        from ..core.errors import PlannerError
        from ..core.state import replan_step
        from ..core.walk import plan_walk

        key = (id(walk), step, state.position, state.velocity, tuple(state.base.vector()), state.stance)
        if key in self._cache:
            return self._cache[key]
        t0 = time.perf_counter()
        model_state, plan, outcome = None, None, "planned"
        try:
            model_state = to_model_state(state, self.planner.robot, tol)
            if self.mode == "step":
                plan = replan_step(self.planner, walk, step, model_state)
            else:
                r = walk.request
                request = replan_request(model_state, r.gait_type, remaining_segments(walk, step), r.end, r.weight,
                                         r.clearance_height_m, r.profile)
                plan = plan_walk(self.planner, request, periodic=self.periodic)
        except PlannerError as exc:
            outcome = f"{exc.code}: {str(exc)[:300]}"
        out = (plan, model_state, time.perf_counter() - t0, outcome)
        self._cache[key] = out
        return out


@dataclass
class _Active:
    ref: Reference
    t_origin: float  # sim time of the reference's t = 0
    x_offset: float  # the reference's frame origin in the world (m)
    step_offset: int  # index in the original walk of the reference's step 0
    walk: WalkPlan
    boundaries: np.ndarray = field(default_factory=lambda: np.zeros(0))  # step starts (s, reference time)
    k0: int = 0  # the physics step its commands start at
    commands: tuple = ()  # per physics step from k0: ctrl (n, 6), hip reference (n, 2), pitch reference (n,)

    def sample(self, k0: int, dt: float, config: SimConfig) -> None:
        """The servo commands and the references of the fall checks from physics step k0 to the reference's end."""
        ref = self.ref
        n = max(1, int(math.ceil((self.t_origin + ref.t[-1]) / dt)) - k0 + 2)
        local = np.clip((k0 + np.arange(n)) * dt - self.t_origin, 0.0, ref.t[-1])
        q_ref, qd_ref, ff = ref.interpolate(local)
        hip = np.stack([np.interp(local, ref.t, ref.hip[0]) + self.x_offset, np.interp(local, ref.t, ref.hip[1])], 1)
        self.k0 = k0
        self.commands = (servo_command(ff.T, q_ref.T, qd_ref.T, config), hip, np.interp(local, ref.t, ref.torso_pitch))


def _boundaries(walk: WalkPlan) -> np.ndarray:
    return np.cumsum([0.0] + [s.plan.period_s for s in walk.steps])


def simulate_replanned(walk: WalkPlan, config: SimConfig, rc: ReplanConfig, replanner: Replanner | None,
                       rate_hz: float) -> ReplanRun:
    """Track `walk` (from standing still, then its last posture held HOLD_S) in config.engine's plant (MuJoCo or
    PyBullet) with joint PD + feed-forward; push and re-plan as `rc` says (replanner None or no replan_steps: open
    loop)."""
    plant = make_plant(config)
    plant.set_cone(rc.cone)
    ref0 = from_walk(walk, rate_hz, config.first_support_leg, hold_s=HOLD_S)
    start_state(plant, ref0)
    active = _Active(ref0, 0.0, 0.0, 0, walk, _boundaries(walk))
    dt = config.timestep_s
    active.sample(0, dt, config)
    pending: tuple[float, _Active] | None = None
    hip_floor = config.fall_hip_fraction * float(ref0.hip[1].min())
    rng = np.random.default_rng(rc.seed)
    b0 = _boundaries(walk)
    push_t = (b0[rc.push_step] + ref0.heel_strike_s(rc.push_step)) / 2 if rc.push_n_s and rc.push_step < len(
        walk.steps) else math.inf  # mid single support: half-way from toe-off to heel strike
    done_steps: set[int] = set()
    events: list[ReplanEvent] = []
    ts, qpos, qvel = [], [], []
    reason, k = STOP_COMPLETED, 0
    while True:
        t = k * dt
        if pending is not None and t >= pending[0] - 1e-12:
            active, pending = pending[1], None
            active.sample(k, dt, config)
        local = t - active.t_origin
        if local > active.ref.t[-1] + 1e-12 and pending is None:
            break
        # Re-plan at a chosen toe-off of the trajectory being tracked (one plan in flight at a time), the actual one:
        # the first physics step near the planned toe-off at which the measured state is a toe-off state.
        if replanner is not None and pending is None:
            i = int(np.searchsorted(active.boundaries, local + rc.window_s[0])) - 1  # the toe-off within the window
            step = active.step_offset + i
            late = local - active.boundaries[i] if 0 <= i < len(active.boundaries) else -math.inf
            if (1 <= i < len(active.walk.steps) and -rc.window_s[0] <= late <= rc.window_s[1]
                    and step in rc.replan_steps and step not in done_steps
                    and active.walk.steps[i].kind in TOE_OFF_KINDS):
                stance = active.ref.support_leg(i)
                state = measure(plant, stance, t, rng, rc.noise_position_rad, rc.noise_velocity_rad_s)
                force, _, _ = plant.contact_forces()
                ready = force[1 - LEGS.index(stance), 1] < rc.unloaded_n
                if ready:
                    try:
                        to_model_state(state, plant.robot, rc.tolerances)
                    except InvalidRequestError:
                        ready = False
                ready = ready or late + dt > rc.window_s[1]  # the window's last step: re-plan (and be refused) anyway
            else:
                ready = False
            if ready:
                done_steps.add(step)
                # the re-plan's remainder is of the walk being tracked, from its step i
                new, ms, latency, outcome = replanner(active.walk, i, state, rc.tolerances)
                lag = latency if rc.latency == "measured" else 0.0 if rc.latency == "zero" else float(rc.latency)
                event = ReplanEvent(step, t, latency, None, outcome, dict(ms.adjusted) if ms else {},
                                    dict(ms.residuals) if ms else {})
                events.append(event)
                if new is not None and lag >= new.duration_s:  # JTC drops a trajectory whose points are all past
                    event.outcome = (f"planned, but {lag:.1f} s late: after the new walk's own end "
                                     f"({new.duration_s:.1f} s), dropped")
                elif new is not None:
                    ref = from_walk(new, rate_hz, ms.support_leg, hold_s=HOLD_S)
                    nxt = _Active(ref, t, float(ms.heel_world_m[0]), step, new, _boundaries(new))
                    event.t_applied_s = t + lag
                    if lag <= 0.5 * dt:
                        active, pending = nxt, None
                        active.sample(k, dt, config)
                    else:
                        pending = (t + lag, nxt)
        ctrl, hip_refs, pitch_refs = active.commands
        j = min(k - active.k0, len(pitch_refs) - 1)
        plant.set_push(rc.push_n_s / rc.push_duration_s if push_t <= t < push_t + rc.push_duration_s else 0.0)
        ts.append(t)
        qpos.append(plant.qpos.copy())
        qvel.append(plant.qvel.copy())
        plant.step(ctrl[j])
        reason = _fall(plant.qpos, hip_refs[j], float(pitch_refs[j]), hip_floor, plant.body_contact(), config)
        if reason != STOP_COMPLETED:
            break
        k += 1
    t_arr, qp, qv = np.array(ts), np.array(qpos), np.array(qvel)
    last = t_arr >= t_arr[-1] - REST_WINDOW_S
    travel = float(np.max(np.ptp(qp[last, :2], axis=0)))
    pitch = float(np.ptp(qp[last, 2]))
    walked = reason == STOP_COMPLETED
    return ReplanRun(walked, walked and travel < REST_TRAVEL_M and pitch < REST_PITCH_RAD, reason, float(t_arr[-1]),
                     travel, pitch, events, t_arr, qp, qv)
