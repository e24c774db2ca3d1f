"""GaitPlan -> ROS messages (JointTrajectory, ZmpTrajectory, GaitMetrics, JointState stream)."""

from __future__ import annotations

import math

import numpy as np
from biped_planner_interfaces.msg import GaitMetrics, ResolvedPlanRequest, ZmpTrajectory
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ..multistep import SteppedSamples, sample_steps
from ..solution import GaitPlan


def duration(t_s: float) -> Duration:
    ns = int(round(t_s * 1e9))
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp(t_ns: int) -> Time:
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def plan_messages(plan: GaitPlan, num_steps: int, sample_rate_hz: float, joint_names: list[str],
                  first_support_leg: str, frame_id: str, friction_coefficient: float):
    """Everything a plan becomes on the wire: (samples, trajectory, zmp, metrics, resolved request)."""
    samples = sample_steps(plan, num_steps, sample_rate_hz, joint_names, first_support_leg)
    return (samples, joint_trajectory(samples, frame_id),
            zmp_trajectory(samples, plan, frame_id, friction_coefficient), gait_metrics(plan, frame_id),
            resolved_request(plan, num_steps, sample_rate_hz))


def resolved_request(plan: GaitPlan, num_steps: int, sample_rate_hz: float) -> ResolvedPlanRequest:
    """The request as planned (defaults filled in), for the bag."""
    r = plan.request
    return ResolvedPlanRequest(gait_type=r.gait_type, speed=r.speed_m_s, step_length=r.step_length_m,
                               weight=float(r.weight), clearance=float(r.clearance_height_m), num_steps=num_steps,
                               sample_rate=sample_rate_hz, initial_guess=r.guess, seed=r.seed)


def joint_trajectory(samples: SteppedSamples, frame_id: str) -> JointTrajectory:
    """joint_trajectory_controller-ready: positions, velocities, accelerations, efforts; stamp zero."""
    msg = JointTrajectory()
    msg.header.frame_id = frame_id
    msg.joint_names = list(samples.joint_names)
    pos, vel, acc, eff = (a.T.tolist() for a in (samples.positions, samples.velocities,
                                                  samples.accelerations, samples.efforts))
    msg.points = [JointTrajectoryPoint(positions=pos[i], velocities=vel[i], accelerations=acc[i], effort=eff[i],
                                       time_from_start=duration(float(t))) for i, t in enumerate(samples.t)]
    return msg


def zmp_trajectory(samples: SteppedSamples, plan: GaitPlan, frame_id: str,
                   friction_coefficient: float) -> ZmpTrajectory:
    msg = ZmpTrajectory()
    msg.header.frame_id = frame_id
    msg.time_from_start = [duration(float(t)) for t in samples.t]
    msg.zmp_x = samples.zmp_x.tolist()
    msg.zmp_desired_x = samples.zmp_desired_x.tolist()
    msg.support_min_x = samples.support_min_x.tolist()
    msg.support_max_x = samples.support_max_x.tolist()
    msg.phase = samples.phase_index.astype(np.uint8).tobytes()
    msg.phase_names = list(samples.phase_names)
    (msg.left_foot_force_x, msg.left_foot_force_z, msg.right_foot_force_x,
     msg.right_foot_force_z) = (row.tolist() for row in samples.foot_forces)
    msg.friction_coefficient = float(friction_coefficient)
    msg.transition_margin = float(plan.metrics["transition_margin_m"])
    msg.min_margin = float(plan.metrics["min_margin_m"])
    return msg


def gait_metrics(plan: GaitPlan, frame_id: str) -> GaitMetrics:
    m, v, s, r = plan.metrics, plan.verification, plan.solver, plan.request
    msg = GaitMetrics()
    msg.header.frame_id = frame_id
    msg.gait_type = plan.gait.name
    msg.speed, msg.step_length = float(r.speed_m_s), float(r.step_length_m)
    msg.weight, msg.clearance, msg.period = float(r.weight), float(r.clearance_height_m), float(plan.period_s)
    msg.t_dsp1 = float(m["t_dsp1_s"])
    msg.transition_margin, msg.min_margin = float(m["transition_margin_m"]), float(m["min_margin_m"])
    msg.energy, msg.torque_squared = float(m["energy_j"]), float(m["torque_squared"])
    msg.cost_of_transport, msg.peak_torque = float(m["cost_of_transport"]), float(m["peak_torque_n_m"])
    msg.hip_height_min, msg.hip_height_max = float(m["hip_height_min_m"]), float(m["hip_height_max_m"])
    msg.zmp_tracking_rms = float(m["zmp_tracking_rms_m"])
    msg.solver_status, msg.iterations = s.status, int(s.iterations)
    msg.solve_time, msg.build_time = float(s.solve_time_s), float(s.build_time_s)
    msg.num_variables, msg.num_constraints, msg.objective = int(s.n_variables), int(s.n_constraints), float(s.objective)
    msg.max_dynamics_residual = float(v["max_dynamics_residual"])
    msg.max_constraint_violation = float(v["max_constraint_violation"])
    msg.max_path_violation_between_points = float(v["max_path_violation_between_points"])
    msg.max_contact_drift = float(v["max_contact_drift_m"])
    msg.periodicity_error = float(v["periodicity_error"])
    return msg


def joint_states(samples: SteppedSamples, start_ns: int) -> list[tuple[int, JointState]]:
    """(log time, JointState) along the plan's own timeline, starting at start_ns."""
    out = []
    for i, t in enumerate(samples.t):
        t_ns = start_ns + int(round(float(t) * 1e9))
        msg = JointState()
        msg.header.stamp = stamp(t_ns)
        msg.name = list(samples.joint_names)
        msg.position = samples.positions[:, i].tolist()
        msg.velocity = samples.velocities[:, i].tolist()
        msg.effort = samples.efforts[:, i].tolist()
        out.append((t_ns, msg))
    return out


def base_poses(samples: SteppedSamples, start_ns: int, frame_id: str) -> list[tuple[int, PoseStamped]]:
    """(log time, pose of base_link: the pelvis at the hips) along the plan's timeline, in frame_id."""
    out = []
    for i, t in enumerate(samples.t):
        t_ns = start_ns + int(round(float(t) * 1e9))
        msg = PoseStamped()
        msg.header.stamp = stamp(t_ns)
        msg.header.frame_id = frame_id
        msg.pose.position.x, msg.pose.position.z = float(samples.hip_position[0, i]), float(samples.hip_position[1, i])
        half = 0.5 * float(samples.torso_pitch[i])  # rotation about +y
        msg.pose.orientation.w, msg.pose.orientation.y = math.cos(half), math.sin(half)
        out.append((t_ns, msg))
    return out


def trajectory_problems(msg: JointTrajectory, expected_joints: int = 6) -> list[str]:
    """What joint_trajectory_controller would reject: names, sizes, time ordering, non-finite values."""
    problems = []
    names = list(msg.joint_names)
    if len(names) != expected_joints or len(set(names)) != len(names) or any(not n for n in names):
        problems.append(f"joint_names must be {expected_joints} distinct non-empty names, got {names}")
    if msg.header.stamp.sec != 0 or msg.header.stamp.nanosec != 0:
        problems.append("header.stamp must be zero (start now)")
    if not msg.points:
        problems.append("no points")
    last = -1.0
    for i, p in enumerate(msg.points):
        t = p.time_from_start.sec + p.time_from_start.nanosec * 1e-9
        if t <= last:
            problems.append(f"point {i}: time_from_start not strictly increasing")
        last = t
        for field in ("positions", "velocities", "accelerations", "effort"):
            values = list(getattr(p, field))
            if len(values) != len(names):
                problems.append(f"point {i}: {field} has {len(values)} values for {len(names)} joints")
            elif not all(math.isfinite(x) for x in values):
                problems.append(f"point {i}: {field} not finite")
    return problems
