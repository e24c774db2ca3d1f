"""What the simulated controller tracks: the multi-step trajectory as a control stack receives it.

Built from a core GaitPlan (`from_plan`, no ROS) or from a plan or walk bag (`from_bag`, `from_walk_bag`: decoded
by biped_planner.bags, lazily). Joint arrays are (6, n) in the order left hip, knee, ankle, right hip, knee, ankle (URDF
convention); positions in the frame of the first support heel at toe-off, x forward, z up.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..core.multistep import LEGS, sample_steps
from ..core.solution import GaitPlan
from ..core.urdf import DEFAULT_JOINT_NAMES


@dataclass
class Reference:
    """The sampled multi-step trajectory and the plan's quantities the simulation is compared with."""

    label: str  # gait type
    t: np.ndarray  # (n,) s, uniform from 0
    positions: np.ndarray  # (6, n) rad
    velocities: np.ndarray  # rad/s
    accelerations: np.ndarray  # rad/s^2
    efforts: np.ndarray  # N m (the feed-forward)
    hip: np.ndarray  # (2, n) m, x forward / z up
    torso_pitch: np.ndarray  # rad about +y (positive leans forward)
    zmp_x: np.ndarray  # m
    support_min_x: np.ndarray
    support_max_x: np.ndarray
    foot_forces: np.ndarray  # (4, n) N: left fx, fz, right fx, fz (ground on foot)
    period_s: float
    ssp_duration_s: float
    num_steps: int
    first_support_leg: str
    speed_m_s: float
    step_length_m: float
    # A walk (steps of different lengths, from rest to rest): each step's planned heel strike (s), and how long the
    # last posture is held after the trajectory (s). None / 0 for a periodic plan repeated.
    heel_strikes_s: tuple[float, ...] | None = None
    hold_s: float = 0.0

    def support_leg(self, step: int) -> str:
        """SSP support leg of step `step` (legs alternate)."""
        return self.first_support_leg if step % 2 == 0 else other_leg(self.first_support_leg)

    def heel_strike_s(self, step: int) -> float:
        """Planned heel strike of step `step` (s)."""
        if self.heel_strikes_s is not None:
            return self.heel_strikes_s[step]
        return step * self.period_s + self.ssp_duration_s

    def interpolate(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q_ref, qd_ref (cubic Hermite on position/velocity and velocity/acceleration) and linear effort."""
        times = np.clip(times, self.t[0], self.t[-1])
        # A walk's grid is uniform per step only: find each time's sample interval.
        k = np.clip(np.searchsorted(self.t, times, side="right") - 1, 0, self.t.size - 2)
        dt = self.t[k + 1] - self.t[k]
        s = (times - self.t[k]) / dt

        def hermite(p: np.ndarray, v: np.ndarray) -> np.ndarray:
            h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
            return h00 * p[:, k] + h10 * dt * v[:, k] + h01 * p[:, k + 1] + h11 * dt * v[:, k + 1]

        effort = (1 - s) * self.efforts[:, k] + s * self.efforts[:, k + 1]
        return (hermite(self.positions, self.velocities), hermite(self.velocities, self.accelerations), effort)


def other_leg(leg: str) -> str:
    """The other leg's name."""
    return LEGS[1 - LEGS.index(leg)]


def from_plan(plan: GaitPlan, num_steps: int, rate_hz: float, first_support_leg: str = "left") -> Reference:
    """The node's multi-step trajectory of a plan (multistep.sample_steps)."""
    s = sample_steps(plan, num_steps, rate_hz, list(DEFAULT_JOINT_NAMES), first_support_leg)
    heel_strike = next(p.t_start for p in plan.phases if p.phase.starts_with_reset)
    r = plan.request
    return Reference(
        label=plan.gait.name, t=s.t, positions=s.positions, velocities=s.velocities,
        accelerations=s.accelerations, efforts=s.efforts, hip=s.hip_position, torso_pitch=s.torso_pitch,
        zmp_x=s.zmp_x, support_min_x=s.support_min_x, support_max_x=s.support_max_x, foot_forces=s.foot_forces,
        period_s=plan.period_s, ssp_duration_s=heel_strike, num_steps=num_steps,
        first_support_leg=first_support_leg, speed_m_s=r.speed_m_s, step_length_m=r.step_length_m)


def from_bag(path: Path) -> Reference:
    """The trajectory recorded in a plan bag (needs rclpy). Raises BagError."""
    from ..bags.contents import load_bag

    d = load_bag(Path(path))
    z, m = d.zmp, d.metrics
    phases = np.frombuffer(bytes(z.phase), dtype=np.uint8)
    labels = [z.phase_names[i] for i in phases]
    ssp_end = next(i for i, label in enumerate(labels) if label != "SSP")
    forces = np.array([z.left_foot_force_x, z.left_foot_force_z, z.right_foot_force_x, z.right_foot_force_z])
    mid_ssp = ssp_end // 2  # mid single support: only the support foot carries load
    first = "left" if forces[1, mid_ssp] > forces[3, mid_ssp] else "right"
    return Reference(
        label=m.gait_type, t=d.t, positions=d.positions.T, velocities=d.velocities.T,
        accelerations=np.array([p.accelerations for p in d.trajectory.points]).T, efforts=d.efforts.T,
        hip=d.hip.T, torso_pitch=d.torso_pitch, zmp_x=np.asarray(z.zmp_x), support_min_x=np.asarray(z.support_min_x),
        support_max_x=np.asarray(z.support_max_x), foot_forces=forces, period_s=float(m.period),
        ssp_duration_s=float(0.5 * (d.t[ssp_end - 1] + d.t[ssp_end])), num_steps=int(round(d.t[-1] / m.period)),
        first_support_leg=first, speed_m_s=float(m.speed), step_length_m=float(m.step_length))


def with_hold(ref: Reference, hold_s: float, rate_hz: float) -> Reference:
    """The reference followed by its last posture held for hold_s (zero velocity and acceleration, the last
    feed-forward): a walk that ends standing is then simulated standing."""
    n = int(np.ceil(hold_s * rate_hz))
    if n <= 0:
        return ref
    t = np.concatenate([ref.t, ref.t[-1] + np.arange(1, n + 1) / rate_hz])

    def held(a: np.ndarray, zero: bool = False) -> np.ndarray:
        last = np.zeros_like(a[..., -1:]) if zero else a[..., -1:]
        return np.concatenate([a, np.repeat(last, n, axis=-1)], axis=-1)

    return replace(ref, t=t, positions=held(ref.positions), velocities=held(ref.velocities, True),
                   accelerations=held(ref.accelerations, True), efforts=held(ref.efforts), hip=held(ref.hip),
                   torso_pitch=held(ref.torso_pitch), zmp_x=held(ref.zmp_x), support_min_x=held(ref.support_min_x),
                   support_max_x=held(ref.support_max_x), foot_forces=held(ref.foot_forces), hold_s=hold_s)


def from_walk(walk, rate_hz: float, first_support_leg: str = "left", hold_s: float = 2.0) -> Reference:
    """A planned walk (core.walk.WalkPlan) as the node publishes it, then its last posture held for hold_s."""
    s = walk.samples(rate_hz, list(DEFAULT_JOINT_NAMES), first_support_leg)
    strikes, t0 = [], 0.0
    for step in walk.steps:
        plan = step.plan
        reset = next((p.t_start for p in plan.phases if p.phase.starts_with_reset), None)
        # a termination lands without a leg swap: its strike is the end of its swing
        strikes.append(t0 + (reset if reset is not None else next(p.t_end for p in plan.phases
                                                                  if p.phase.group == "ssp")))
        t0 += plan.period_s
    last = walk.periodic_plans[-1].request
    ref = Reference(
        label=f"walk {walk.request.gait_type}", t=s.t, positions=s.positions, velocities=s.velocities,
        accelerations=s.accelerations, efforts=s.efforts, hip=s.hip_position, torso_pitch=s.torso_pitch,
        zmp_x=s.zmp_x, support_min_x=s.support_min_x, support_max_x=s.support_max_x, foot_forces=s.foot_forces,
        period_s=walk.duration_s / len(walk.steps), ssp_duration_s=strikes[0], num_steps=len(walk.steps),
        first_support_leg=first_support_leg, speed_m_s=last.speed_m_s, step_length_m=last.step_length_m,
        heel_strikes_s=tuple(strikes))
    return with_hold(ref, hold_s, rate_hz)


def is_walk_bag(path: Path) -> bool:
    """Whether a bag is a walk's (it carries a ResolvedWalkRequest). Raises BagError on an unreadable bag."""
    from ..bags.contents import is_walk_bag as walk_bag

    return walk_bag(path)


def from_walk_bag(path: Path, hold_s: float = 2.0) -> Reference:
    """The trajectory recorded in a walk bag (needs rclpy), then its last posture held for hold_s. Raises
    BagError."""
    from ..bags.contents import load_walk_bag

    d = load_walk_bag(Path(path))
    walk, traj, z, t = d.request, d.trajectory, d.zmp, d.t
    labels = [z.phase_names[i] for i in np.frombuffer(bytes(z.phase), dtype=np.uint8)]
    starts = list(walk.step_start_times) + [float(t[-1])]
    strikes = []
    for a, b in zip(starts[:-1], starts[1:]):  # each step's heel strike: where its single support ends
        inside = [i for i in range(len(t)) if a - 1e-9 <= t[i] < b - 1e-9]
        ends = [i for i in inside[1:] if labels[i - 1] == "SSP" and labels[i] != "SSP"]
        strikes.append(float(t[ends[0]]) if ends else float(b))
    forces = np.array([z.left_foot_force_x, z.left_foot_force_z, z.right_foot_force_x, z.right_foot_force_z])
    mid = int(np.searchsorted(t, 0.5 * (starts[0] + strikes[0])))  # mid first swing: the support foot's load
    first = "left" if forces[1, mid] > forces[3, mid] else "right"
    seg = walk.segments[-1]
    ref = Reference(
        label=f"walk {walk.gait_type}", t=t, positions=np.array([p.positions for p in traj.points]).T,
        velocities=np.array([p.velocities for p in traj.points]).T,
        accelerations=np.array([p.accelerations for p in traj.points]).T,
        efforts=np.array([p.effort for p in traj.points]).T,
        hip=d.hip.T, torso_pitch=d.torso_pitch,
        zmp_x=np.asarray(z.zmp_x), support_min_x=np.asarray(z.support_min_x),
        support_max_x=np.asarray(z.support_max_x), foot_forces=forces, period_s=float(t[-1]) / len(strikes),
        ssp_duration_s=strikes[0], num_steps=len(strikes), first_support_leg=first, speed_m_s=float(seg.speed),
        step_length_m=float(seg.step_length), heel_strikes_s=tuple(strikes))
    return with_hold(ref, hold_s, 1.0 / float(np.min(np.diff(t))))
