"""A measured state (joint encoders, base pose and twist, stance) and its conversion to the planner's coordinates.

Re-planning from a measured state (issue 36) happens at **toe-off**: the start of single support, the stance foot
flat on the ground, the rear toe just leaving it. That is where every step of the planner starts (docs/model.md,
One step), so a re-plan from such a state is exactly a walk with start "walking" and that state as its
start_state (core.walk: the first step is a transition fixed at the start in all 7 link angles and rates).

Conversion (docs/model.md, Coordinates; tests/test_urdf.py): the model's q are absolute link angles,
counter-clockwise from +x, in the frame of the support heel, `q = [foot_s, tibia_s, femur_s, torso, femur_w,
tibia_w, foot_w]`; joints (URDF convention) are `ankle = tibia - pi/2 - foot`, `knee = femur - tibia`,
`hip = torso - femur`; the base pitch (base pose topic, MuJoCo's base_pitch) is `pi/2 - torso`.

The stance foot is said to be down, so its link angle and rate are set to 0 and the base (torso angle and rate,
hip position and velocity) follows from the stance leg's joints: encoders are trusted over the base estimate.
The measured base is used to check that the stance foot really is on the ground and at rest (heel and toe heights,
the foot's speed and rate, within StateTolerances); a state that is not is refused (InconsistentStateError).
The swing foot may not start below the ground nor move into it at the ground (the planner's clearance row holds
from the first point): a swing toe or heel below the ground by less than the tolerance is lifted by turning the
swing ankle, and its downward speed at the ground removed by the swing ankle's rate; the change is reported in
ModelState.adjusted (a larger one is refused, UnreachableStateError). Everything else of the answer's first sample
equals the measured state.

ROS-free: the node (ros/node.py) builds a MeasuredState from sensor_msgs/JointState and nav_msgs/Odometry.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .config import RobotParams
from .errors import InvalidRequestError, UnreachableRequestError
from .model import JOINT_KINDS, JOINT_MATRIX, JOINT_OFFSET
from .urdf import DEFAULT_JOINT_NAMES

STANCES = ("left", "right", "both")
BASE_FIELDS = ("x", "z", "pitch", "vx", "vz", "pitch_rate")
LEG_JOINTS = ("hip", "knee", "ankle")
GROUND_EPS_M = 1e-6  # a swing point this close to the ground counts as on it (the NLP's constraint tolerance)


class InvalidStateError(InvalidRequestError):
    """A measured state the planner refuses: `kind` is non_finite, malformed, joint_limit, stale or inconsistent."""

    def __init__(self, field: str, reason: str, kind: str = "malformed") -> None:
        super().__init__(field, reason)
        self.kind = kind


class StaleStateError(InvalidStateError):
    """The measured state is older than StateTolerances.max_age_s (or stamped in the future)."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(field, reason, "stale")


class InconsistentStateError(InvalidStateError):
    """A foot said to be down is not on the ground, or not at rest, within StateTolerances (or a foot said to be in
    the air is below the ground)."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(field, reason, "inconsistent")


class UnreachableStateError(UnreachableRequestError):
    """A well-formed, consistent state the planner cannot start a step from (double support; a swing foot that
    would have to be moved more than StateTolerances allows)."""

    kind = "unreachable"


@dataclass(frozen=True)
class StateTolerances:
    """How far a measured state may be from the contact it claims (units in the names)."""

    stance_height_m: float = 0.005  # the stance heel and toe within this of the ground
    stance_speed_m_s: float = 0.1  # the stance heel's speed (a state estimator's base speed is no better)
    stance_rate_rad_s: float = 0.5  # the stance foot's angular rate
    swing_below_ground_m: float = 0.003  # a swing foot point may be this far below the ground (penetration)
    swing_adjust_rad: float = 0.05  # largest swing-ankle turn that lifts it to the ground
    swing_adjust_rad_s: float = 1.0  # largest swing-ankle rate change that stops it moving into the ground
    joint_limit_margin_rad: float = 0.02  # joint positions beyond a limit by more are refused; by less, clamped to it
    # (MuJoCo's and real joints' limits are soft: a pushed stance knee measured 13 mrad past straight)
    joint_velocity_margin_rad_s: float = 1e-2
    max_age_s: float = 0.1  # a stamped state older than this (at the time it is used) is stale
    max_future_s: float = 0.05  # ... or stamped this far in the future
    # Where the stance foot's measured rotation goes when it is set at rest: "joints" (the default): the joint rates
    # are kept and the base's rates follow from the stance leg (the first sample equals the measured joints); "base":
    # the links' absolute rates (from the base pitch rate) are kept and the stance ankle's rate absorbs the foot's, as
    # the impact of a foot landing flat stops the light foot and barely changes the rest (docs/closed_loop.md: at the
    # two-phase gait's toe-off the front toe lands; MuJoCo measured that foot still turning at 0.34-0.41 rad/s).
    stance_rate_to: str = "joints"


DEFAULT_TOLERANCES = StateTolerances()


@dataclass(frozen=True)
class BaseState:
    """Base pose and twist in the sagittal plane, as the bags' base pose topic: hip x, z (m, world), torso pitch
    about +y (rad, positive leans forward), and their rates."""

    x: float
    z: float
    pitch: float
    vx: float = 0.0
    vz: float = 0.0
    pitch_rate: float = 0.0

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, f) for f in BASE_FIELDS], float)


@dataclass(frozen=True)
class MeasuredState:
    """Joint positions and rates (by name: six joints, any order), base pose and twist, stance; stamp_s: when it
    was measured (s, any clock the caller compares with), None: not checked for age."""

    joint_names: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    base: BaseState
    stance: str
    stamp_s: float | None = None

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MeasuredState:
        """From STATE.json's object: joint_names, position, velocity, base {x, z, pitch, vx, vz, pitch_rate},
        stance, optional stamp_s. Raises InvalidStateError naming the field."""
        if not isinstance(d, dict):
            raise InvalidStateError("state", "a JSON object is expected")
        missing = [k for k in ("joint_names", "position", "velocity", "base", "stance") if k not in d]
        if missing:
            raise InvalidStateError(missing[0], "missing")
        base = d["base"]
        if not isinstance(base, dict):
            raise InvalidStateError("base", f"an object with {BASE_FIELDS} is expected")
        for k in BASE_FIELDS:
            if k not in base:
                raise InvalidStateError(f"base.{k}", "missing")

        def numbers(name: str, v: Any) -> tuple[float, ...]:
            if not isinstance(v, (list, tuple)):
                raise InvalidStateError(name, "a list of numbers is expected")
            try:
                return tuple(float(x) for x in v)
            except (TypeError, ValueError):
                raise InvalidStateError(name, "a list of numbers is expected") from None

        try:
            b = BaseState(**{k: float(base[k]) for k in BASE_FIELDS})
        except (TypeError, ValueError):
            raise InvalidStateError("base", "numbers are expected") from None
        names = d["joint_names"]
        if not isinstance(names, (list, tuple)) or not all(isinstance(n, str) for n in names):
            raise InvalidStateError("joint_names", "a list of names is expected")
        stamp = d.get("stamp_s")
        return cls(tuple(names), numbers("position", d["position"]), numbers("velocity", d["velocity"]), b,
                   str(d["stance"]), None if stamp is None else float(stamp))

    @classmethod
    def load(cls, path: str | Path) -> MeasuredState:
        """STATE.json. Raises InvalidStateError (an unreadable or non-JSON file too)."""
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise InvalidStateError("state", f"{path}: {exc}") from None
        return cls.from_dict(d)

    def to_dict(self) -> dict[str, Any]:
        out = {"joint_names": list(self.joint_names), "position": list(self.position),
               "velocity": list(self.velocity), "base": {k: getattr(self.base, k) for k in BASE_FIELDS},
               "stance": self.stance}
        if self.stamp_s is not None:
            out["stamp_s"] = self.stamp_s
        return out

    def joints(self, joint_names: tuple[str, ...] = DEFAULT_JOINT_NAMES) -> tuple[np.ndarray, np.ndarray]:
        """Positions and rates in the order of joint_names (left hip, knee, ankle, right hip, knee, ankle)."""
        index = {n: i for i, n in enumerate(self.joint_names)}
        order = [index[n] for n in joint_names]
        return np.asarray(self.position, float)[order], np.asarray(self.velocity, float)[order]


@dataclass
class ModelState:
    """A measured state in the planner's coordinates: q, qd (7 link angles and rates, support-heel frame) at toe-off
    with `support_leg` the stance; where the support heel is in the world (m); what the conversion changed."""

    q: np.ndarray
    qd: np.ndarray
    support_leg: str
    heel_world_m: np.ndarray  # support heel (x, z) in the measurement's world frame
    adjusted: dict[str, float] = field(default_factory=dict)  # joint field -> change made (rad, rad/s)
    residuals: dict[str, float] = field(default_factory=dict)  # the consistency figures measured

    @property
    def start_state(self) -> tuple[float, ...]:
        """WalkRequest.start_state: q then qd."""
        return tuple(float(v) for v in np.concatenate([self.q, self.qd]))

    def joints_left_right(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions and rates, left hip, knee, ankle, right hip, knee, ankle (URDF convention)."""
        j, jd = JOINT_MATRIX @ self.q + JOINT_OFFSET, JOINT_MATRIX @ self.qd
        order = _leg_order(self.support_leg)
        return j[order], jd[order]


def _leg_order(support_leg: str) -> np.ndarray:
    """Model joint indices (support ankle, knee, hip, swing hip, knee, ankle) in left-right order."""
    support, swing = [2, 1, 0], [3, 4, 5]
    return np.array(support + swing if support_leg == "left" else swing + support)


def model_joint_vector(left_right: np.ndarray, support_leg: str) -> np.ndarray:
    """Left-right joint values (left hip, knee, ankle, right hip, knee, ankle) in the model's joint order."""
    out = np.empty(6)
    out[_leg_order(support_leg)] = left_right
    return out


def link_angles(joints: np.ndarray, foot_s: float) -> np.ndarray:
    """The 7 absolute link angles from the model-ordered joints and the support foot's angle (rates: the same
    map without the offsets: pass joint rates, foot rate, and subtract link_angles(0, 0))."""
    j = np.asarray(joints, float)
    q = np.empty(7)
    q[0] = foot_s
    q[1] = j[0] + math.pi / 2 + q[0]
    q[2] = j[1] + q[1]
    q[3] = j[2] + q[2]
    q[4] = q[3] - j[3]
    q[5] = q[4] - j[4]
    q[6] = q[5] - j[5] - math.pi / 2
    return q


def link_rates(joint_rates: np.ndarray, foot_rate: float) -> np.ndarray:
    return link_angles(joint_rates, foot_rate) - link_angles(np.zeros(6), 0.0)


def points(robot: RobotParams, q: np.ndarray) -> dict[str, np.ndarray]:
    """Foot points and hip (x, z) relative to the support heel (model._kinematics in numpy)."""
    f, lt, lf = robot.foot, robot.tibia.length_m, robot.femur.length_m

    def d(a: float) -> np.ndarray:
        return np.array([math.cos(a), math.sin(a)])

    def rot(a: float, v: tuple[float, float]) -> np.ndarray:
        c, s = math.cos(a), math.sin(a)
        return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])

    off = (f.heel_to_ankle_m, f.ankle_height_m)
    heel_s = np.zeros(2)
    ankle_s = heel_s + rot(q[0], off)
    hip = ankle_s + lt * d(q[1]) + lf * d(q[2])
    ankle_w = hip - lf * d(q[4]) - lt * d(q[5])
    heel_w = ankle_w - rot(q[6], off)
    return {"support_heel": heel_s, "support_toe": heel_s + f.length_m * d(q[0]), "hip": hip,
            "swing_heel": heel_w, "swing_toe": heel_w + f.length_m * d(q[6])}


def point_velocities(robot: RobotParams, q: np.ndarray, qd: np.ndarray, eps: float = 1e-6) -> dict[str, np.ndarray]:
    """Their velocities with the support heel at rest (central difference along qd; exact to ~1e-12)."""
    a, b = points(robot, q + eps * qd), points(robot, q - eps * qd)
    return {k: (a[k] - b[k]) / (2 * eps) for k in a}


def _check_finite_and_named(state: MeasuredState, joint_names: tuple[str, ...]) -> None:
    if state.stance not in STANCES:
        raise InvalidStateError("stance", f"unknown stance {state.stance[:40]!r}; expected one of {STANCES}")
    names = tuple(state.joint_names)
    if len(names) != 6 or len(set(names)) != 6 or set(names) != set(joint_names):
        raise InvalidStateError("joint_names", f"the six joints {list(joint_names)} are expected (any order), got "
                                               f"{list(names)[:8]}")
    for name, values in (("position", state.position), ("velocity", state.velocity)):
        if len(values) != 6:
            raise InvalidStateError(name, f"6 values expected (one per joint name), got {len(values)}")
        for n, v in zip(names, values):
            if not math.isfinite(float(v)):
                raise InvalidStateError(f"{name}[{n}]", f"not finite ({v})", "non_finite")
    for k in BASE_FIELDS:
        v = getattr(state.base, k)
        if not math.isfinite(float(v)):
            raise InvalidStateError(f"base.{k}", f"not finite ({v})", "non_finite")
    if state.stamp_s is not None and not math.isfinite(float(state.stamp_s)):
        raise InvalidStateError("stamp_s", f"not finite ({state.stamp_s})", "non_finite")


def _check_limits(robot: RobotParams, state: MeasuredState, joint_names: tuple[str, ...],
                  tol: StateTolerances) -> None:
    pos, vel = state.joints(joint_names)
    lim = robot.joint_limits
    for i, name in enumerate(joint_names):
        kind = LEG_JOINTS[i % 3]
        lo, hi = lim.for_joint(kind)
        if not lo - tol.joint_limit_margin_rad <= pos[i] <= hi + tol.joint_limit_margin_rad:
            raise InvalidStateError(f"position[{name}]", f"{pos[i]:.4f} rad outside the {kind} limits "
                                                         f"[{lo:g}, {hi:g}] rad", "joint_limit")
        if abs(vel[i]) > lim.velocity_rad_s + tol.joint_velocity_margin_rad_s:
            raise InvalidStateError(f"velocity[{name}]", f"{vel[i]:.3f} rad/s beyond the velocity limit "
                                                         f"{lim.velocity_rad_s:g} rad/s", "joint_limit")


def check_age(state: MeasuredState, now_s: float | None, tol: StateTolerances = DEFAULT_TOLERANCES) -> None:
    """Raise StaleStateError when the state's stamp is older than tol.max_age_s at now_s (or in the future)."""
    if now_s is None or state.stamp_s is None:
        return
    age = float(now_s) - float(state.stamp_s)
    if age > tol.max_age_s:
        raise StaleStateError("stamp_s", f"the state is {age:.3f} s old; at most {tol.max_age_s:g} s")
    if age < -tol.max_future_s:
        raise StaleStateError("stamp_s", f"the state is stamped {-age:.3f} s in the future")


def to_model_state(state: MeasuredState, robot: RobotParams, tol: StateTolerances = DEFAULT_TOLERANCES,
                   now_s: float | None = None, joint_names: tuple[str, ...] = DEFAULT_JOINT_NAMES) -> ModelState:
    """Validate a measured state and convert it to the planner's coordinates at toe-off (module docstring).

    Raises InvalidStateError (non-finite, malformed, joint limits), StaleStateError, InconsistentStateError,
    UnreachableStateError; all are InvalidRequestError (the node: INVALID_REQUEST, UNREACHABLE for the last)."""
    _check_finite_and_named(state, joint_names)
    check_age(state, now_s, tol)
    _check_limits(robot, state, joint_names, tol)
    pos, vel = state.joints(joint_names)
    measured_pos = pos.copy()  # the consistency checks read what was measured; the conversion the clamped joints
    clamped: dict[str, float] = {}
    for i, name in enumerate(joint_names):  # within the margin past a limit: onto the limit (the NLP's bound)
        lo, hi = robot.joint_limits.for_joint(LEG_JOINTS[i % 3])
        p = min(max(pos[i], lo), hi)
        if p != pos[i]:
            clamped[f"position[{name}]"] = float(p - pos[i])
            pos[i] = p
    b = state.base
    residuals: dict[str, float] = {}
    legs = ("left", "right") if state.stance == "both" else (state.stance,)
    # Consistency: every foot said to be down, measured through the base, is on the ground and at rest.
    for leg in legs:
        j, jd = model_joint_vector(measured_pos, leg), model_joint_vector(vel, leg)
        foot = -(b.pitch + j[0] + j[1] + j[2])  # the stance foot's link angle (0 = flat; toe up > 0)
        foot_rate = -(b.pitch_rate + jd[0] + jd[1] + jd[2])
        q, qd = link_angles(j, foot), link_rates(jd, foot_rate)
        p, v = points(robot, q), point_velocities(robot, q, qd)
        heel = np.array([b.x, b.z]) - p["hip"]
        heel_v = np.array([b.vx, b.vz]) - v["hip"]
        toe_z = heel[1] + p["support_toe"][1]
        residuals.update({f"{leg}_heel_height_m": float(heel[1]), f"{leg}_toe_height_m": float(toe_z),
                          f"{leg}_foot_angle_rad": float(foot), f"{leg}_heel_speed_m_s": float(np.hypot(*heel_v)),
                          f"{leg}_foot_rate_rad_s": float(foot_rate)})
        for what, value, bound, unit in (
                ("heel height", heel[1], tol.stance_height_m, "m"), ("toe height", toe_z, tol.stance_height_m, "m"),
                ("heel speed", np.hypot(*heel_v), tol.stance_speed_m_s, "m/s"),
                ("foot rate", foot_rate, tol.stance_rate_rad_s, "rad/s")):
            if abs(value) > bound:
                raise InconsistentStateError("stance", f"the {leg} foot is said to be down but its {what} is "
                                                       f"{value:+.4f} {unit} (tolerance {bound:g} {unit})")
    if state.stance == "both":
        raise UnreachableStateError("stance", "re-planning starts at toe-off (single support, the rear toe leaving); "
                                              "a double-support state is planned from at its next toe-off")
    leg = state.stance
    j, jd = model_joint_vector(pos, leg), model_joint_vector(vel, leg)
    if tol.stance_rate_to == "base":  # the stance ankle absorbs the foot's rotation: ankle = tibia - pi/2 - foot
        foot_rate = -(b.pitch_rate + jd[0] + jd[1] + jd[2])
        jd[0] += foot_rate
        if abs(foot_rate) > 1e-12:
            clamped[f"velocity[{leg}_ankle]"] = float(foot_rate)
    elif tol.stance_rate_to != "joints":
        raise ValueError(f"stance_rate_to must be 'joints' or 'base', got {tol.stance_rate_to!r}")
    q, qd = link_angles(j, 0.0), link_rates(jd, 0.0)
    p = points(robot, q)
    heel_world = np.array([b.x, b.z]) - p["hip"]
    heel_world[1] = 0.0
    adjusted: dict[str, float] = dict(clamped)
    swing = "right" if leg == "left" else "left"
    jw = [f"{swing}_{n}" for n in LEG_JOINTS]  # model joints 3, 4, 5: swing hip, knee, ankle
    j0, jd0 = j.copy(), jd.copy()

    def height_gradient(point: str) -> np.ndarray:
        """d(point height)/d(swing hip, knee, ankle) (= d(point vz)/d(their rates))."""
        g = np.zeros(3)
        for i in range(3):
            e = np.zeros(6)
            e[3 + i] = 1e-7
            g[i] = (points(robot, link_angles(j + e, 0.0))[point][1]
                    - points(robot, link_angles(j - e, 0.0))[point][1]) / 2e-7
        return g

    # The swing foot: not below the ground, not moving into it at the ground (the clearance row holds at t = 0).
    # A point below (within the tolerance) is lifted to the ground, a downward speed there removed, each by the
    # smallest change of the swing leg's joints (least squares over hip, knee, ankle).
    for point in ("swing_toe", "swing_heel"):
        name = f"{swing}_{point[6:]}"
        h = float(points(robot, link_angles(j, 0.0))[point][1])
        residuals[f"{name}_height_m"] = h
        if h < -tol.swing_below_ground_m:
            raise InconsistentStateError("position", f"the {name.replace('_', ' ')} (swing foot) is {-h * 1e3:.1f} mm "
                                                     f"below the ground (tolerance {tol.swing_below_ground_m * 1e3:g}"
                                                     " mm)")
        for _ in range(10 if h < -GROUND_EPS_M else 0):  # lifted onto the ground (Newton, least-norm steps)
            if abs(h) < 1e-10:
                break
            g = height_gradient(point)
            j[3:] -= h * g / float(g @ g)
            h = float(points(robot, link_angles(j, 0.0))[point][1])
        q, qd = link_angles(j, 0.0), link_rates(jd, 0.0)
        vz = float(point_velocities(robot, q, qd)[point][1])
        residuals[f"{name}_vz_m_s"] = vz
        if h < GROUND_EPS_M and vz < 0.0:
            g = height_gradient(point)
            jd[3:] -= vz * g / float(g @ g)
    for i in range(3):
        for label, new, old, bound, unit in (("position", j, j0, tol.swing_adjust_rad, "rad"),
                                             ("velocity", jd, jd0, tol.swing_adjust_rad_s, "rad/s")):
            change = float(new[3 + i] - old[3 + i])
            if abs(change) > 1e-12:
                adjusted[f"{label}[{jw[i]}]"] = adjusted.get(f"{label}[{jw[i]}]", 0.0) + change
            if abs(change) > bound:
                raise UnreachableStateError(f"{label}[{jw[i]}]", f"the swing foot would have to move: {jw[i]} "
                                            f"changed by {change:+.4f} {unit} (at most {bound:g}) to start a step "
                                            f"from this state (its toe or heel at the ground, moving into it)")
    q, qd = link_angles(j, 0.0), link_rates(jd, 0.0)
    lim = robot.joint_limits
    for i, kind in enumerate(JOINT_KINDS):  # an adjusted swing ankle is within its limits too
        jv = float((JOINT_MATRIX @ q + JOINT_OFFSET)[i])
        lo, hi = lim.for_joint(kind)
        if not lo - 1e-9 <= jv <= hi + 1e-9:
            raise UnreachableStateError("position", f"the adjusted swing leg leaves its joint limits ({jv:.4f} rad)")
    return ModelState(q, qd, leg, heel_world, adjusted, residuals)


def measured_from_model(q: np.ndarray, qd: np.ndarray, support_leg: str, robot: RobotParams,
                        heel_world_m: tuple[float, float] = (0.0, 0.0), stamp_s: float | None = None,
                        joint_names: tuple[str, ...] = DEFAULT_JOINT_NAMES) -> MeasuredState:
    """The MeasuredState a perfect sensor reads at a model state (the support heel at rest at heel_world_m)."""
    q, qd = np.asarray(q, float), np.asarray(qd, float)
    j, jd = JOINT_MATRIX @ q + JOINT_OFFSET, JOINT_MATRIX @ qd
    order = _leg_order(support_leg)
    p, v = points(robot, q), point_velocities(robot, q, qd)
    hip = np.asarray(heel_world_m, float) + p["hip"]
    base = BaseState(float(hip[0]), float(hip[1]), float(math.pi / 2 - q[3]), float(v["hip"][0]),
                     float(v["hip"][1]), float(-qd[3]))
    return MeasuredState(tuple(joint_names), tuple(float(x) for x in j[order]), tuple(float(x) for x in jd[order]),
                         base, support_leg, stamp_s)


def replan_request(state: ModelState, gait_type: str, segments: tuple, end: str = "standing",
                   weight: float | None = None, clearance_height_m: float | None = None,
                   profile: str | None = None):
    """The walk that re-plans from a converted state: start "walking" at that toe-off state, the given (remaining)
    segments, then `end`. Its samples start on `state.support_leg` (WalkPlan.samples(first_support_leg=...))."""
    from .walk import WalkRequest, WalkSegment

    segs = tuple(s if isinstance(s, WalkSegment) else WalkSegment(*s) for s in segments)
    return WalkRequest(gait_type, segs, start="walking", end=end, start_state=state.start_state, weight=weight,
                       clearance_height_m=clearance_height_m, profile=profile)


def step_end_state(walk, step: int) -> tuple[float, ...]:
    """The toe-off state a walk's step ends in (the start of the next step): a periodic step's own toe-off state, a
    transition's end state."""
    from .walk import toe_off_state

    s = walk.steps[step]
    return toe_off_state(s.plan) if s.kind == "periodic" else tuple(s.plan.request.end_state)


def replan_step(planner, walk, step: int, state: ModelState, cancel=None):
    """Re-plan only the step a measured toe-off state starts: one transition from `state` to where `walk`'s step
    `step` ends, at that step's timing, then `walk`'s own steps after it (their plans, already through the gate).
    The same transient NLP plan_walk solves for a start "walking" (core.walk), without re-solving the periodic steps
    and the termination that follow, so the re-planned walk has the same steps and ends at rest as `walk` does.
    Step `step` must start at toe-off (periodic or transition). Tries the target plan's meshes, then the uniform
    first mesh (first of all for the gaits in walk.replan_uniform_mesh_first). Raises what Planner.plan raises."""
    from dataclasses import replace

    from .errors import SolverFailedError, VerificationError
    from .request import validate_request
    from .transcription import Mesh
    from .walk import WalkPlan, WalkStep, _transient_request, transient_guess, transient_mesh

    s = walk.steps[step]
    if s.kind not in ("periodic", "transition"):
        raise InvalidRequestError("step", f"step {step} is a {s.kind} step; a re-plan starts at a toe-off")
    target = next((p for p in walk.periodic_plans if p.request.speed_m_s == s.plan.request.speed_m_s
                   and p.request.step_length_m == s.plan.request.step_length_m), s.plan)
    end = step_end_state(walk, step)
    base = validate_request(walk.request.periodic_request(0), planner.params)
    r = _transient_request(base, "transition", s.plan.request.speed_m_s, s.plan.request.step_length_m,
                           s.plan.request.landing_distance_m, state.start_state, end)
    t0 = time.perf_counter()
    plan, last = None, None
    uniform = Mesh.uniform(planner.base_counts(r.gait_type))
    attempts = [(target, transient_mesh(planner, r.gait_type, target, target)),
                (None, transient_mesh(planner, r.gait_type, None, target)), (None, uniform)]
    if base.gait_type in planner.params.walk.replan_uniform_mesh_first:
        attempts.insert(0, (target, uniform))  # fewer intervals: the re-plan's latency (walk.replan_uniform_mesh_first)
    for guess_source, mesh in attempts:
        try:
            plan = planner.plan(r, guess=transient_guess(guess_source, target), cancel=cancel, check_reachable=False,
                                mesh=mesh, max_iterations=planner.params.walk.transient_iteration_cap("transition"),
                                stall_iterations=planner.params.walk.transient_stall_iterations)
            break
        except (SolverFailedError, VerificationError) as exc:
            last = exc
    if plan is None:
        raise last
    took = time.perf_counter() - t0
    steps = [WalkStep("transition", s.segment, plan, took, "transient")]  # answer_path, as plan_walk names it
    steps += [replace(x, plan_time_s=0.0) for x in walk.steps[step + 1:]]
    request = replace(walk.request, start="walking", start_state=state.start_state,
                      segments=walk.request.segments[s.segment:])
    segment_shift = s.segment
    steps = [replace(x, segment=x.segment - segment_shift) for x in steps]
    return WalkPlan(request, steps, list(walk.periodic_plans), walk.end_state,
                    {"transient_s": took, "periodic_s": 0.0, "total_s": took})
