"""Record one plan, or one walk, as a bag (used by the node and by the sweep): the topics a control stack sees."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from datetime import datetime, timezone
from itertools import count
from pathlib import Path

import numpy as np
from rclpy.serialization import serialize_message

from ..bags.rosbag import BagMessage, TopicSpec, write_bag
from ..bags.streams import (
    DEFAULT_TOPICS,
    LATCHED_SPEC,
    STREAM_SPEC,
    base_pose_records,
    joint_state_records,
    stream_stamps_ns,
)
from ..core.multistep import SteppedSamples

_sequence = count(1)


STREAM_BLOCK = 2048  # samples serialized at once: the bytes of a block's messages are held, never a walk's


def _stream(samples: SteppedSamples, start_ns: int, names: dict[str, str], frame_id: str,
            at_sample: dict[int, list[tuple[str, object]]]) -> Iterator[BagMessage]:
    """The per-sample JointState / PoseStamped streams (bags/streams.py: serialized in bulk, a block of samples at
    a time); at_sample[i]'s messages are logged at sample i's time, before its stream messages."""
    stamps = stream_stamps_ns(samples, start_ns)
    for first in range(0, len(stamps), STREAM_BLOCK):
        block = range(first, min(first + STREAM_BLOCK, len(stamps)))
        times = stamps[block.start:block.stop]
        states = joint_state_records(samples, block, times)
        poses = base_pose_records(samples, block, times, frame_id)
        for i, t_ns, state, pose in zip(block, times.tolist(), states, poses):
            for topic, msg in at_sample.get(i, ()):
                yield BagMessage(topic, t_ns, serialize_message(msg))
            yield BagMessage(names["joint_states"], t_ns, state)
            yield BagMessage(names["base_pose"], t_ns, pose)


def _topic_specs(names: dict[str, str], request_key: str, request_type: str) -> list[TopicSpec]:
    """A plan's or a walk's topics: its request (latched), trajectory, ZMP, metrics, then the two streams."""
    return [
        TopicSpec(names[request_key], f"biped_planner_interfaces/msg/{request_type}", LATCHED_SPEC),
        TopicSpec(names["trajectory"], "trajectory_msgs/msg/JointTrajectory", LATCHED_SPEC),
        TopicSpec(names["zmp"], "biped_planner_interfaces/msg/ZmpTrajectory", LATCHED_SPEC),
        TopicSpec(names["metrics"], "biped_planner_interfaces/msg/GaitMetrics", LATCHED_SPEC),
        TopicSpec(names["joint_states"], "sensor_msgs/msg/JointState", STREAM_SPEC),
        TopicSpec(names["base_pose"], "geometry_msgs/msg/PoseStamped", STREAM_SPEC),
    ]


def _bag_name(kind: str, gait_type: str) -> str:
    when = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S")
    return f"{kind}_{when}_{os.getpid()}_{next(_sequence):04d}_{gait_type.split('/')[0]}"


def record_plan(bag_dir: Path, request, trajectory, zmp, metrics, samples: SteppedSamples, frame_id: str,
                topics: dict[str, str] | None = None, abort: Callable[[], bool] | None = None) -> Path:
    """Write the bag of one plan; returns its folder. Raises bag.BagError (also when `abort()` turns true).

    The per-sample streams are generated and serialized one message at a time while the bag is written,
    so a large request never holds all of its JointState / PoseStamped messages at once.
    """
    names = {**DEFAULT_TOPICS, **(topics or {})}
    start_ns = time.time_ns()
    specs = _topic_specs(names, "request", "ResolvedPlanRequest")

    def messages() -> Iterator[BagMessage]:
        for spec, m in zip(specs, (request, trajectory, zmp, metrics)):
            yield BagMessage(spec.name, start_ns, serialize_message(m))
        yield from _stream(samples, start_ns, names, frame_id, {})

    return write_bag(Path(bag_dir).expanduser().resolve(), _bag_name("plan", metrics.gait_type), specs, messages(),
                     abort=abort)


def record_walk(bag_dir: Path, request, trajectory, zmp, metrics: list, samples: SteppedSamples, frame_id: str,
                topics: dict[str, str] | None = None, abort: Callable[[], bool] | None = None) -> Path:
    """Write the one bag of a whole walk; returns its folder (walk_<time>_..._<gait>). Raises bag.BagError.

    Topics: the walk request as planned (ResolvedWalkRequest: segments, step kinds, step start times), the
    trajectory and ZMP of the whole walk (latched, at the start), one GaitMetrics per step logged at the time
    its step starts (so a replay shows the metrics of the step being walked), and the JointState / PoseStamped
    streams of every sample.
    """
    names = {**DEFAULT_TOPICS, **(topics or {})}
    start_ns = time.time_ns()
    specs = _topic_specs(names, "walk_request", "ResolvedWalkRequest")
    steps = np.asarray(samples.step_index)
    n_steps = int(steps.max()) + 1 if steps.size else 0
    if len(metrics) != n_steps:
        raise ValueError(f"{len(metrics)} metrics for a walk of {n_steps} steps")
    firsts = np.concatenate([[0], np.flatnonzero(np.diff(steps)) + 1])
    at_sample = {int(i): [(names["metrics"], m)] for i, m in zip(firsts, metrics)}

    def messages() -> Iterator[BagMessage]:
        for spec, m in zip(specs, (request, trajectory, zmp)):
            yield BagMessage(spec.name, start_ns, serialize_message(m))
        yield from _stream(samples, start_ns, names, frame_id, at_sample)

    return write_bag(Path(bag_dir).expanduser().resolve(), _bag_name("walk", request.gait_type), specs, messages(),
                     abort=abort)
