"""GaitPlan / WalkPlan -> ROS messages (JointTrajectory, ZmpTrajectory, GaitMetrics, the resolved requests; the
per-sample streams: bags/streams.py)."""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass

import numpy as np
from biped_planner_interfaces.msg import (
    GaitMetrics,
    PlanningErrorCode,
    ResolvedPlanRequest,
    ResolvedWalkRequest,
    WalkSegment,
    ZmpTrajectory,
)
from builtin_interfaces.msg import Duration
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ..core.multistep import SteppedSamples, sample_steps
from ..core.solution import GaitPlan
from ..core.walk import WalkPlan

CODE_NAMES = {v: k for k, v in vars(PlanningErrorCode).items() if k.isupper() and isinstance(v, int)}


def duration(t_s: float) -> Duration:
    ns = int(round(t_s * 1e9))
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)




@dataclass(frozen=True)
class TrajectoryContent:
    """Which optional JointTrajectoryPoint fields the trajectory carries (positions always)."""

    velocities: bool = True
    accelerations: bool = True
    efforts: bool = True


def plan_messages(plan: GaitPlan, num_steps: int, sample_rate_hz: float, joint_names: list[str],
                  first_support_leg: str, frame_id: str, friction_coefficient: float,
                  content: TrajectoryContent = TrajectoryContent()):
    """Everything a plan becomes on the wire: (samples, trajectory, zmp, metrics, resolved request)."""
    samples = sample_steps(plan, num_steps, sample_rate_hz, joint_names, first_support_leg)
    return (samples, joint_trajectory(samples, frame_id, content),
            zmp_trajectory(samples, plan, frame_id, friction_coefficient), gait_metrics(plan, frame_id),
            resolved_request(plan, num_steps, sample_rate_hz))


def resolved_request(plan: GaitPlan, num_steps: int, sample_rate_hz: float) -> ResolvedPlanRequest:
    """The request as planned (defaults filled in), for the bag."""
    r = plan.request
    return ResolvedPlanRequest(gait_type=r.gait_type, speed=r.speed_m_s, step_length=r.step_length_m,
                               weight=float(r.weight), clearance=float(r.clearance_height_m), num_steps=num_steps,
                               sample_rate=sample_rate_hz, initial_guess=r.guess, seed=r.seed, profile=r.profile)


def joint_trajectory(samples: SteppedSamples, frame_id: str,
                     content: TrajectoryContent = TrajectoryContent()) -> JointTrajectory:
    """joint_trajectory_controller-ready: positions, and the optional fields `content` asks for; stamp zero.

    Built in bulk from the sample arrays (points_from_arrays): the same message as one JointTrajectoryPoint(...)
    per sample, in a quarter of the time."""
    msg = JointTrajectory()
    msg.header.frame_id = frame_id
    msg.joint_names = list(samples.joint_names)
    msg.points = points_from_arrays(samples.t, samples.positions,
                                    samples.velocities if content.velocities else None,
                                    samples.accelerations if content.accelerations else None,
                                    samples.efforts if content.efforts else None)
    return msg


_POINT_SLOTS = ("_positions", "_velocities", "_accelerations", "_effort", "_time_from_start", "_check_fields")
_DURATION_SLOTS = ("_sec", "_nanosec", "_check_fields")
# The generated classes' storage (rosidl_generator_py, Jazzy): filled directly when it is what is expected, else
# through the constructors (the same message either way; tests/test_ros_conversions.py compares the two).
_DIRECT = (tuple(JointTrajectoryPoint.__slots__) == _POINT_SLOTS and tuple(Duration.__slots__) == _DURATION_SLOTS)


def _rows(values: np.ndarray | None, n: int) -> list[array]:
    """Each column of a (joints, n) array as an array('d') (None: n empty arrays)."""
    if values is None:
        return [array("d") for _ in range(n)]
    blob = np.ascontiguousarray(np.asarray(values, dtype=np.float64).T).tobytes()
    width = 8 * int(np.shape(values)[0])
    return [array("d", blob[i:i + width]) for i in range(0, width * n, width)] if width else \
        [array("d") for _ in range(n)]


def points_from_arrays(t: np.ndarray, positions: np.ndarray, velocities: np.ndarray | None = None,
                       accelerations: np.ndarray | None = None, efforts: np.ndarray | None = None,
                       ) -> list[JointTrajectoryPoint]:
    """JointTrajectoryPoints of samples at times t (s from the start; rounded to the nanosecond as duration()
    rounds) with (joints, n) arrays (None: the field left empty). The values are float64 already, which is what
    the generated setters would check and convert to, so the points are filled without a setter per field."""
    t = np.asarray(t, dtype=np.float64)
    n = int(t.size)
    ns = np.round(t * 1e9).astype(np.int64)
    secs, nanos = (ns // 1_000_000_000).tolist(), (ns % 1_000_000_000).tolist()
    fields = [_rows(v, n) for v in (positions, velocities, accelerations, efforts)]
    if not _DIRECT:
        return [JointTrajectoryPoint(positions=p, velocities=v, accelerations=a, effort=e,
                                     time_from_start=Duration(sec=s, nanosec=q))
                for p, v, a, e, s, q in zip(*fields, secs, nanos)]
    points = []
    new_point, new_duration = JointTrajectoryPoint.__new__, Duration.__new__
    check = JointTrajectoryPoint().__getattribute__("_check_fields")  # what the constructor would set
    for p, v, a, e, s, q in zip(*fields, secs, nanos):
        d = new_duration(Duration)
        d._sec, d._nanosec, d._check_fields = s, q, check
        point = new_point(JointTrajectoryPoint)
        point._positions, point._velocities, point._accelerations, point._effort = p, v, a, e
        point._time_from_start, point._check_fields = d, check
        points.append(point)
    return points


def zmp_trajectory(samples: SteppedSamples, plan: GaitPlan | list[GaitPlan], frame_id: str,
                   friction_coefficient: float) -> ZmpTrajectory:
    """The ZMP message of sampled steps; margins: the smallest of the plan's (or of every plan of a walk)."""
    plans = plan if isinstance(plan, list) else [plan]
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
    # SteppedSamples.contact_point_forces rows: left heel fx, fz, left toe fx, fz, right heel fx, fz, right toe fx, fz.
    (msg.left_heel_force_x, msg.left_heel_force_z, msg.left_toe_force_x, msg.left_toe_force_z,
     msg.right_heel_force_x, msg.right_heel_force_z, msg.right_toe_force_x,
     msg.right_toe_force_z) = (row.tolist() for row in samples.contact_point_forces)
    (msg.base_velocity_x, msg.base_velocity_z, msg.base_pitch_rate) = (row.tolist() for row in samples.base_velocity)
    (msg.base_acceleration_x, msg.base_acceleration_z,
     msg.base_pitch_acceleration) = (row.tolist() for row in samples.base_acceleration)
    msg.friction_coefficient = float(friction_coefficient)
    msg.transition_margin = min(float(p.metrics["transition_margin_m"]) for p in plans)
    msg.min_margin = min(float(p.metrics["min_margin_m"]) for p in plans)
    return msg


def gait_metrics(plan: GaitPlan, frame_id: str) -> GaitMetrics:
    """One step's metrics, solver statistics and gate figures (a walk's transient step: periodicity_error carries
    its boundary-state error; both keep their own name in verification_names)."""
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
    msg.periodicity_error = float(v.get("periodicity_error", v.get("boundary_error", math.nan)))
    msg.intervals_per_phase = [int(ph.n_intervals) for ph in plan.phases]
    msg.profile = str(r.profile)
    figures = {k: float(x) for k, x in v.items() if isinstance(x, (int, float, np.floating, np.integer))}
    msg.verification_names, msg.verification_values = list(figures), list(figures.values())
    return msg


def walk_messages(walk: WalkPlan, sample_rate_hz: float, joint_names: list[str], first_support_leg: str,
                  frame_id: str, friction_coefficient: float, content: TrajectoryContent = TrajectoryContent(),
                  sampled: tuple[SteppedSamples, JointTrajectory] | None = None):
    """Everything a walk becomes on the wire: (samples, trajectory, zmp, per-step metrics, resolved request).
    sampled: the walk's samples and trajectory built already (at these settings: the node's last streamed chunk,
    when it was the whole walk), used as they are."""
    samples, trajectory = sampled if sampled is not None else (None, None)
    if samples is None:
        samples = walk.samples(sample_rate_hz, joint_names, first_support_leg)
        trajectory = joint_trajectory(samples, frame_id, content)
    plans = [s.plan for s in walk.steps]
    return (samples, trajectory, zmp_trajectory(samples, plans, frame_id, friction_coefficient),
            [gait_metrics(p, frame_id) for p in plans], resolved_walk_request(walk, sample_rate_hz))


def step_start_times(walk: WalkPlan) -> list[float]:
    """When each step of a walk starts (s from the trajectory's start; on the trajectory's grid)."""
    return np.concatenate([[0.0], np.cumsum([s.plan.period_s for s in walk.steps])[:-1]]).tolist()


def resolved_walk_request(walk: WalkPlan, sample_rate_hz: float) -> ResolvedWalkRequest:
    """A walk's request as planned (defaults filled in from its first step) and the steps it became, for the bag."""
    w, first = walk.request, walk.steps[0].plan.request
    return ResolvedWalkRequest(
        gait_type=w.gait_type, start=w.start, end=w.end, start_state=list(w.start_state or ()),
        segments=[WalkSegment(speed=float(g.speed_m_s), step_length=float(g.step_length_m), steps=int(g.steps))
                  for g in w.segments],
        weight=float(first.weight), clearance=float(first.clearance_height_m), sample_rate=float(sample_rate_hz),
        profile=str(first.profile), step_kinds=[s.kind for s in walk.steps],
        step_segments=[int(s.segment) for s in walk.steps], step_start_times=step_start_times(walk),
        end_state=list(walk.end_state or ()))





