"""Record one plan as a bag (used by the node and by the sweep): the topics a control stack sees."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from datetime import datetime, timezone
from itertools import count
from pathlib import Path

from rclpy.serialization import serialize_message

from ..core.multistep import SteppedSamples
from . import conversions
from .bag import BagMessage, QosSpec, TopicSpec, write_bag

LATCHED_SPEC = QosSpec(durability="transient_local", reliability="reliable", depth=1)
STREAM_SPEC = QosSpec(durability="volatile", reliability="reliable", depth=100)
DEFAULT_TOPICS = {
    "request": "/biped_planner/plan_request", "trajectory": "/biped_planner/joint_trajectory",
    "zmp": "/biped_planner/zmp", "metrics": "/biped_planner/metrics", "joint_states": "/joint_states",
    "base_pose": "/biped_planner/base_pose",
}
_sequence = count(1)


def record_plan(bag_dir: Path, request, trajectory, zmp, metrics, samples: SteppedSamples, frame_id: str,
                topics: dict[str, str] | None = None, abort: Callable[[], bool] | None = None) -> Path:
    """Write the bag of one plan; returns its folder. Raises bag.BagError (also when `abort()` turns true).

    The per-sample streams are generated and serialized one message at a time while the bag is written,
    so a large request never holds all of its JointState / PoseStamped messages at once.
    """
    names = {**DEFAULT_TOPICS, **(topics or {})}
    start_ns = time.time_ns()
    specs = [
        TopicSpec(names["request"], "biped_planner_interfaces/msg/ResolvedPlanRequest", LATCHED_SPEC),
        TopicSpec(names["trajectory"], "trajectory_msgs/msg/JointTrajectory", LATCHED_SPEC),
        TopicSpec(names["zmp"], "biped_planner_interfaces/msg/ZmpTrajectory", LATCHED_SPEC),
        TopicSpec(names["metrics"], "biped_planner_interfaces/msg/GaitMetrics", LATCHED_SPEC),
        TopicSpec(names["joint_states"], "sensor_msgs/msg/JointState", STREAM_SPEC),
        TopicSpec(names["base_pose"], "geometry_msgs/msg/PoseStamped", STREAM_SPEC),
    ]

    def messages() -> Iterator[BagMessage]:
        for spec, m in zip(specs, (request, trajectory, zmp, metrics)):
            yield BagMessage(spec.name, start_ns, serialize_message(m))
        for i, t_ns in conversions.sample_times_ns(samples, start_ns):
            yield BagMessage(names["joint_states"], t_ns, serialize_message(conversions.joint_state(samples, i, t_ns)))
            yield BagMessage(names["base_pose"], t_ns,
                             serialize_message(conversions.base_pose(samples, i, t_ns, frame_id)))

    when = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S")
    name = f"plan_{when}_{os.getpid()}_{next(_sequence):04d}_{metrics.gait_type}"
    return write_bag(Path(bag_dir).expanduser().resolve(), name, specs, messages(), abort=abort)
