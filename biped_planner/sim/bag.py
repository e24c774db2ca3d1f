"""A bag of a simulated run on the plan bags' topics (/joint_states, base pose), for overlays in Foxglove."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..core.urdf import DEFAULT_JOINT_NAMES
from .runner import SimRun


@dataclass
class SimulatedSamples:
    """The fields of multistep.SteppedSamples that the JointState / base-pose conversions read."""

    t: np.ndarray  # s
    joint_names: list[str]
    positions: np.ndarray  # (6, n) rad
    velocities: np.ndarray  # rad/s
    efforts: np.ndarray  # N m, applied
    hip_position: np.ndarray  # (2, n) m
    torso_pitch: np.ndarray  # rad


def simulated_samples(run: SimRun) -> SimulatedSamples:
    """The run at the trajectory's sample times, up to the stop."""
    t = run.reference.t[run.reference.t <= run.t[-1] + 1e-9]
    idx = np.clip(np.searchsorted(run.t, t - 1e-9), 0, run.t.size - 1)
    return SimulatedSamples(t=t, joint_names=list(DEFAULT_JOINT_NAMES), positions=run.qpos[idx, 3:].T,
                            velocities=run.qvel[idx, 3:].T, efforts=run.torque[idx].T,
                            hip_position=run.qpos[idx, :2].T, torso_pitch=run.qpos[idx, 2])


def write_run_bag(run: SimRun, bag_dir: Path, frame_id: str = "world") -> Path:
    """Bag folder sim_<time>_<gait>/ with /joint_states and /biped_planner/base_pose of the simulation."""
    from ..bags.msgdefs import encode
    from ..bags.rosbag import BagMessage, TopicSpec, write_bag
    from ..bags.streams import DEFAULT_TOPICS, STREAM_SPEC, base_pose, joint_state, sample_times_ns

    samples = simulated_samples(run)
    specs = [TopicSpec(DEFAULT_TOPICS["joint_states"], "sensor_msgs/msg/JointState", STREAM_SPEC),
             TopicSpec(DEFAULT_TOPICS["base_pose"], "geometry_msgs/msg/PoseStamped", STREAM_SPEC)]
    messages = []
    for i, t_ns in sample_times_ns(samples, time.time_ns()):
        messages.append(BagMessage(specs[0].name, t_ns, encode(joint_state(samples, i, t_ns))))
        messages.append(BagMessage(specs[1].name, t_ns, encode(base_pose(samples, i, t_ns, frame_id))))
    when = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S")
    name = f"sim_{when}_{os.getpid()}_{run.reference.label}_kp{run.config.kp_n_m_rad:g}"
    return write_bag(Path(bag_dir).expanduser().resolve(), name, specs, messages)
