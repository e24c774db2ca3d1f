"""Several steps of a periodic plan on one uniform time grid, with left/right joint names (ROS-free)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InvalidRequestError
from .model import POINT_NAMES
from .solution import GaitPlan

LEGS = ("left", "right")
MIN_SAMPLES_PER_STEP = 10
# Per-contact-point ground reactions, left/right naming (N, x forward, z up).
CONTACT_POINT_FORCE_NAMES = ("left_heel_fx", "left_heel_fz", "left_toe_fx", "left_toe_fz",
                             "right_heel_fx", "right_heel_fz", "right_toe_fx", "right_toe_fz")


def validate_sample_rate(rate_hz: float, period_s: float) -> None:
    """A trajectory needs at least MIN_SAMPLES_PER_STEP samples per step. Raises InvalidRequestError."""
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise InvalidRequestError("sample_rate", f"must be a positive number of Hz, got {rate_hz!r}")
    if rate_hz * period_s < MIN_SAMPLES_PER_STEP:
        raise InvalidRequestError(
            "sample_rate", f"{rate_hz:g} Hz gives {rate_hz * period_s:.1f} samples per {period_s:.3f} s step; "
            f"at least {MIN_SAMPLES_PER_STEP} are needed ({MIN_SAMPLES_PER_STEP / period_s:.1f} Hz)")


def step_sample_times(period_s: float, num_steps: int, rate_hz: float) -> np.ndarray:
    """Uniform times over num_steps steps, every step boundary on the grid: each step is cut into
    ceil(T * rate) equal intervals (spacing <= 1 / rate), from 0 to num_steps * T inclusive."""
    per_step = int(np.ceil(period_s * rate_hz - 1e-9))
    return np.arange(num_steps * per_step + 1) * (period_s / per_step)


@dataclass
class SteppedSamples:
    """Uniformly sampled multi-step motion. Joint arrays are (6, n) in the order of `joint_names`."""

    t: np.ndarray  # s, from 0, uniform
    joint_names: list[str]
    positions: np.ndarray  # rad
    velocities: np.ndarray  # rad/s
    accelerations: np.ndarray  # rad/s^2
    efforts: np.ndarray  # N m
    zmp_x: np.ndarray  # m, frame of the first support heel at toe-off
    zmp_desired_x: np.ndarray
    support_min_x: np.ndarray
    support_max_x: np.ndarray
    phase_index: np.ndarray  # index into phase_names
    phase_names: list[str]
    step_index: np.ndarray
    support_leg: list[str]  # per sample: which leg is the SSP support leg of that step
    foot_forces: np.ndarray  # (4, n) N: left fx, left fz, right fx, right fz (ground on foot)
    contact_point_forces: np.ndarray  # (8, n) N, CONTACT_POINT_FORCE_NAMES; zero where not in contact
    hip_position: np.ndarray  # (2, n) m: x forward, z up, same frame as the ZMP
    torso_pitch: np.ndarray  # rad, about +y (URDF): positive leans the torso forward
    com_position: np.ndarray  # (2, n) m: centre of mass, x forward, z up, same frame as the ZMP
    swing_toe_position: np.ndarray  # (2, n) m: the swing foot's toe in single support (NaN elsewhere)
    clearance_floor: np.ndarray  # (n,) m: eq. 26's clearance curve under the swing foot in SSP (NaN elsewhere)
    base_velocity: np.ndarray  # (3, n): the hip's x, z rates (m/s) and the torso pitch rate (rad/s), as hip_position
    base_acceleration: np.ndarray  # (3, n): their accelerations (m/s^2, rad/s^2)


def sample_steps(plan: GaitPlan, num_steps: int, rate_hz: float, joint_names: list[str],
                 first_support_leg: str = "left") -> SteppedSamples:
    """Repeat the periodic step num_steps times, legs swapped every step, sampled from t = 0 to the end.

    The grid is uniform with every step boundary on it (step_sample_times: spacing T / ceil(T rate_hz)),
    so the last sample of each step is the state the next one starts from. joint_names lists six names:
    the left leg's hip, knee, ankle, then the right leg's (any naming; the order is what matters). Step k's
    SSP support leg is first_support_leg for even k, the other leg for odd k; each step moves the frame
    forward by one step length. A sample on a step boundary belongs to the step it starts (the last one
    to the last step).
    """
    if num_steps < 1:
        raise ValueError("num_steps must be at least 1")
    validate_sample_rate(rate_hz, plan.period_s)
    if len(joint_names) != 6:
        raise ValueError("joint_names must name six joints: left hip, knee, ankle, right hip, knee, ankle")
    if first_support_leg not in LEGS:
        raise ValueError(f"first_support_leg must be one of {LEGS}")
    period = plan.period_s
    t = step_sample_times(period, num_steps, rate_hz)
    per_step = (t.size - 1) // num_steps
    step = np.minimum(np.arange(t.size) // per_step, num_steps - 1)
    local = np.clip(t - step * period, 0.0, period)
    smp = plan.sample(local)
    # LEG_JOINT_NAMES order: a_hip, a_knee, a_ankle, b_hip, b_knee, b_ankle (a = SSP support leg).
    a_is_left = (step % 2 == 0) == (first_support_leg == "left")
    order_a_left = np.arange(6)
    order_b_left = np.array([3, 4, 5, 0, 1, 2])

    def to_left_right(arr: np.ndarray) -> np.ndarray:
        out = np.empty_like(arr)
        out[:, a_is_left] = arr[order_a_left][:, a_is_left]
        out[:, ~a_is_left] = arr[order_b_left][:, ~a_is_left]
        return out

    shift = step * plan.request.step_length_m
    other = {"left": "right", "right": "left"}
    # FOOT_FORCE_NAMES: a_heel_fx, a_heel_fy, a_toe_fx, a_toe_fy, b_heel_fx, b_heel_fy, b_toe_fx, b_toe_fy
    f = smp.contact_forces
    per_leg = np.stack([f[0] + f[2], f[1] + f[3], f[4] + f[6], f[5] + f[7]])  # a fx, a fz, b fx, b fz
    foot_forces = np.where(a_is_left, per_leg, per_leg[[2, 3, 0, 1]])
    point_forces = np.where(a_is_left, f, f[[4, 5, 6, 7, 0, 1, 2, 3]])
    hip = smp.points[:, POINT_NAMES.index("hip")].copy()
    hip[0] += shift
    com = smp.com + np.array([[1.0], [0.0]]) * shift
    in_ssp = np.isfinite(smp.clearance_floor)
    swing_toe = np.where(in_ssp, smp.points[:, POINT_NAMES.index("swing_toe")] + np.array([[1.0], [0.0]]) * shift,
                         np.nan)
    return SteppedSamples(
        t=t, joint_names=list(joint_names),
        positions=to_left_right(smp.joint_positions), velocities=to_left_right(smp.joint_velocities),
        accelerations=to_left_right(smp.joint_accelerations), efforts=to_left_right(smp.joint_torques),
        zmp_x=smp.zmp_x + shift, zmp_desired_x=smp.zmp_desired_x + shift,
        support_min_x=smp.support_min_x + shift, support_max_x=smp.support_max_x + shift,
        phase_index=smp.phase_index, phase_names=[p.phase.label for p in plan.phases], step_index=step,
        support_leg=[first_support_leg if k % 2 == 0 else other[first_support_leg] for k in step],
        foot_forces=foot_forces, contact_point_forces=point_forces, hip_position=hip,
        torso_pitch=-(smp.link_angles[3] - np.pi / 2), com_position=com, swing_toe_position=swing_toe,
        clearance_floor=smp.clearance_floor, base_velocity=smp.base_velocity, base_acceleration=smp.base_acceleration,
    )


def concatenate_steps(plans: list[GaitPlan], rate_hz: float, joint_names: list[str],
                      first_support_leg: str = "left") -> SteppedSamples:
    """Different steps one after the other (a walk), on one grid: each step cut into ceil(T rate_hz) equal
    intervals, its frame moved forward by the landing distances before it, legs swapped every step. The sample
    on a boundary belongs to the step it starts (its last sample, the previous step's end, is dropped)."""
    if not plans:
        raise ValueError("no steps to concatenate")
    other = {"left": "right", "right": "left"}
    parts: list[SteppedSamples] = []
    t0, x0, leg = 0.0, 0.0, first_support_leg
    phase_names: list[str] = []
    sampled: dict[tuple[int, str], SteppedSamples] = {}  # a segment's periodic step repeats: sample it once per leg
    for k, plan in enumerate(plans):
        key = (id(plan), leg)
        if key not in sampled:
            sampled[key] = sample_steps(plan, 1, rate_hz, joint_names, leg)
        part = _copied(sampled[key])
        names = part.phase_names
        remap = np.array([_index_of(phase_names, n) for n in names])
        part.phase_index = remap[part.phase_index]
        part.step_index = np.full(part.t.size, k)
        part.t = part.t + t0
        for attr in ("zmp_x", "zmp_desired_x", "support_min_x", "support_max_x"):
            setattr(part, attr, getattr(part, attr) + x0)
        for attr in ("hip_position", "com_position", "swing_toe_position"):
            getattr(part, attr)[0] += x0
        parts.append(part if k == len(plans) - 1 else _without_last(part))
        t0 += plan.period_s
        x0 += plan.request.landing_distance_m
        leg = other[leg]
    return SteppedSamples(**{
        f: (sum((getattr(p, f) for p in parts), []) if f == "support_leg" else
            phase_names if f == "phase_names" else joint_names if f == "joint_names" else
            np.concatenate([getattr(p, f) for p in parts], axis=-1))
        for f in SteppedSamples.__dataclass_fields__})


def _index_of(names: list[str], name: str) -> int:
    if name not in names:
        names.append(name)
    return names.index(name)


def _without_last(s: SteppedSamples) -> SteppedSamples:
    out = {}
    for f in SteppedSamples.__dataclass_fields__:
        v = getattr(s, f)
        out[f] = v if f in ("joint_names", "phase_names") else v[:-1] if f == "support_leg" else v[..., :-1]
    return SteppedSamples(**out)


def _copied(s: SteppedSamples) -> SteppedSamples:
    """A copy whose arrays can be shifted in place."""
    return SteppedSamples(**{f: (list(v) if isinstance(v, list) else np.array(v, copy=True))
                             for f, v in ((f, getattr(s, f)) for f in SteppedSamples.__dataclass_fields__)})
