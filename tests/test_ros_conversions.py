"""The bulk-built messages are the messages built one field at a time: a trajectory's points
(conversions.points_from_arrays), the bag's JointState / PoseStamped records (bags/streams.py), and
trajectory_problems' all-points check against its per-point rules."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rclpy")
from builtin_interfaces.msg import Duration  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from biped_planner.bags import streams  # noqa: E402
from biped_planner.core.multistep import SteppedSamples  # noqa: E402
from biped_planner.ros import conversions, jtc  # noqa: E402
from biped_planner.ros.jtc import JtcConfig, trajectory_problems  # noqa: E402

JOINTS = ["left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle"]


def fake_samples(n: int = 257, seed: int = 0) -> SteppedSamples:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * (0.6 / 121)
    six = lambda: rng.normal(size=(6, n))  # noqa: E731
    return SteppedSamples(
        t=t, joint_names=list(JOINTS), positions=six(), velocities=six(), accelerations=six(), efforts=six(),
        zmp_x=rng.normal(size=n), zmp_desired_x=rng.normal(size=n), support_min_x=rng.normal(size=n),
        support_max_x=rng.normal(size=n), phase_index=np.zeros(n, int), phase_names=["ssp"],
        step_index=np.zeros(n, int), support_leg=["left"] * n, foot_forces=rng.normal(size=(4, n)),
        contact_point_forces=rng.normal(size=(8, n)), hip_position=rng.normal(size=(2, n)),
        torso_pitch=rng.normal(size=n), com_position=rng.normal(size=(2, n)),
        swing_toe_position=rng.normal(size=(2, n)), clearance_floor=rng.normal(size=n),
        base_velocity=rng.normal(size=(3, n)), base_acceleration=rng.normal(size=(3, n)))


def one_by_one(samples: SteppedSamples, content: conversions.TrajectoryContent) -> JointTrajectory:
    """The trajectory as it was built before: a JointTrajectoryPoint(...) per sample."""
    msg = JointTrajectory()
    msg.header.frame_id = "world"
    msg.joint_names = list(samples.joint_names)
    n = len(samples.t)
    empty = [[]] * n
    pos = samples.positions.T.tolist()
    vel = samples.velocities.T.tolist() if content.velocities else empty
    acc = samples.accelerations.T.tolist() if content.accelerations else empty
    eff = samples.efforts.T.tolist() if content.efforts else empty
    msg.points = [JointTrajectoryPoint(positions=pos[i], velocities=vel[i], accelerations=acc[i], effort=eff[i],
                                       time_from_start=conversions.duration(float(t)))
                  for i, t in enumerate(samples.t)]
    return msg


@pytest.mark.parametrize("content", [conversions.TrajectoryContent(),
                                     conversions.TrajectoryContent(velocities=False, efforts=False),
                                     conversions.TrajectoryContent(False, False, False)])
def test_a_trajectory_built_in_bulk_is_the_one_built_point_by_point(content):
    samples = fake_samples()
    samples.t[-1] = 1.0000000005  # a time that rounds on the half nanosecond
    bulk, ref = conversions.joint_trajectory(samples, "world", content), one_by_one(samples, content)
    assert bulk == ref
    again = deserialize_message(serialize_message(bulk), JointTrajectory)
    assert again == ref and len(serialize_message(bulk)) == len(serialize_message(ref))
    bulk.points[3].positions[0] = 7.0  # each point owns its arrays
    assert bulk.points[4].positions[0] != 7.0 and ref.points[3].positions[0] != 7.0


def test_bag_records_built_in_bulk_are_the_messages_serialized_one_by_one():
    samples = fake_samples(301)
    start = 1_700_000_000_123_456_789
    stamps = streams.stream_stamps_ns(samples, start)
    assert stamps.tolist() == [t for _, t in streams.sample_times_ns(samples, start)]
    for frame in ("", "odom", "a_longer_frame"):
        block = range(5, 301)
        states = streams.joint_state_records(samples, block, stamps[5:])
        poses = streams.base_pose_records(samples, block, stamps[5:], frame)
        for k, i in enumerate(block):
            t_ns = int(stamps[i])
            state, pose = streams.joint_state(samples, i, t_ns), streams.base_pose(samples, i, t_ns, frame)
            assert deserialize_message(states[k], JointState) == state
            assert deserialize_message(poses[k], PoseStamped) == pose
            assert len(states[k]) == len(serialize_message(state)) and len(poses[k]) == len(serialize_message(pose))


def traj(n: int = 6, **point):
    msg = JointTrajectory(joint_names=list(JOINTS))
    for i in range(n):
        fields = {"positions": [0.1 * i] * 6, "velocities": [0.3] * 6, "accelerations": [0.0] * 6,
                  "effort": [1.0] * 6, "time_from_start": Duration(nanosec=(i + 1) * 10_000_000)}
        msg.points.append(JointTrajectoryPoint(**{**fields, **(point if i == 3 else {})}))
    return msg


@pytest.mark.parametrize("point", [
    {}, {"positions": [0.1] * 5}, {"velocities": []}, {"velocities": [0.1] * 7}, {"accelerations": [0.0] * 2},
    {"effort": []}, {"effort": [1.0] * 3}, {"positions": [math.nan] * 6}, {"effort": [math.inf] * 6},
    {"velocities": [-math.inf] + [0.0] * 5}, {"time_from_start": Duration(nanosec=20_000_000)},
    {"time_from_start": Duration(nanosec=1)}, {"positions": [], "velocities": [], "accelerations": []},
])
@pytest.mark.parametrize("config", [
    JtcConfig(tuple(JOINTS), ("position", "effort"), True), JtcConfig(tuple(JOINTS)),
    JtcConfig(tuple(JOINTS), ("position", "effort"), True, allow_integration_in_goal_trajectories=True),
])
def test_the_all_points_check_finds_what_the_per_point_rules_find(point, config, monkeypatch):
    msg = traj(**point)
    fast = trajectory_problems(msg, config)
    monkeypatch.setattr(jtc, "_points_acceptable", lambda *a: False)
    assert fast == trajectory_problems(msg, config)


class _Step:
    def __init__(self, plan):
        self.plan = plan


def test_a_walk_stream_holds_a_prefix_its_next_steps_follow_at_once():
    """A prefix waits while nothing is solving in the planner processes; a longer one replaces it; flush sends the
    latest; a prefix that arrives while a step is solving goes out at once."""
    from concurrent.futures import Future

    from biped_planner.ros.node_walk import _TrackedPool, _WalkStream

    class Pool:
        def submit(self, *args, **kwargs):
            return Future()

        def reports(self):
            return []

    sent: list[int] = []
    pool = _TrackedPool(Pool())
    stream = _WalkStream(callback=lambda prefix: sent.append(len(prefix)), hold=lambda: not pool.solving())
    steps = [_Step(object()) for _ in range(6)]
    stream(steps[:5])
    stream(steps[:6])
    assert sent == [] and pool.reports() == []
    stream.flush()
    stream.flush()
    assert sent == [6]
    future = pool.submit(None, None)
    stream(steps[:2])
    assert sent == [6, 2] and stream.pending is None
    future.set_exception(RuntimeError("a planner process died"))  # plan_walk then plans that step here
    assert pool.solving()
    stream.last = (steps, "samples", "chunk")
    assert stream.whole(steps) == ("samples", "chunk")
    assert stream.whole(steps[:5]) is None and stream.whole([_Step(object())] + steps[1:]) is None
