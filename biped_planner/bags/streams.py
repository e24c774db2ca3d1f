"""What a bag's per-sample streams hold: a JointState and a base pose per trajectory sample, logged along the
plan's own timeline; the topics of a plan's bag and the QoS they are recorded with."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import TYPE_CHECKING

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState

from .rosbag import QosSpec

if TYPE_CHECKING:
    from ..core.multistep import SteppedSamples

LATCHED_SPEC = QosSpec(durability="transient_local", reliability="reliable", depth=1)
STREAM_SPEC = QosSpec(durability="volatile", reliability="reliable", depth=100)
DEFAULT_TOPICS = {
    "request": "/biped_planner/plan_request", "trajectory": "/biped_planner/joint_trajectory",
    "zmp": "/biped_planner/zmp", "metrics": "/biped_planner/metrics", "joint_states": "/joint_states",
    "base_pose": "/biped_planner/base_pose", "walk_request": "/biped_planner/walk_request",
}


def stamp(t_ns: int) -> Time:
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def joint_state(samples: SteppedSamples, i: int, stamp_ns: int) -> JointState:
    """Sample i as a JointState stamped stamp_ns (samples: SteppedSamples, or any object with its fields)."""
    msg = JointState()
    msg.header.stamp = stamp(stamp_ns)
    msg.name = list(samples.joint_names)
    msg.position = samples.positions[:, i].tolist()
    msg.velocity = samples.velocities[:, i].tolist()
    msg.effort = samples.efforts[:, i].tolist()
    return msg


def base_pose(samples: SteppedSamples, i: int, stamp_ns: int, frame_id: str) -> PoseStamped:
    """Pose of base_link (the pelvis at the hips) at sample i, in frame_id: x forward, z up, pitch about +y."""
    msg = PoseStamped()
    msg.header.stamp = stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.pose.position.x, msg.pose.position.z = float(samples.hip_position[0, i]), float(samples.hip_position[1, i])
    half = 0.5 * float(samples.torso_pitch[i])  # rotation about +y
    msg.pose.orientation.w, msg.pose.orientation.y = math.cos(half), math.sin(half)
    return msg


def sample_times_ns(samples: SteppedSamples, start_ns: int) -> Iterator[tuple[int, int]]:
    """(sample index, log time) along the plan's own timeline, starting at start_ns."""
    for i, t in enumerate(samples.t):
        yield i, start_ns + int(round(float(t) * 1e9))
