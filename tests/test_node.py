"""The node in its own process, a client over real DDS: service, latched topics, bags, replay, bad input."""

from __future__ import annotations

import math
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from tests.ros_helpers import CLI_EXE, call, isolated_ros_env, spin_until, start_node, stop_node

pytestmark = [pytest.mark.ros, pytest.mark.slow]
rclpy = pytest.importorskip("rclpy")
from biped_planner_interfaces.msg import GaitMetrics, PlanningErrorCode, ZmpTrajectory  # noqa: E402
from biped_planner_interfaces.srv import PlanGait  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from biped_planner.ros.jtc import JtcConfig, trajectory_problems  # noqa: E402

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
PAPER = {"speed": 0.5119, "step_length": 0.4095}


@pytest.fixture(scope="module")
def ros_session(tmp_path_factory):
    """A running node (own process), a client node, and the answer to one good two-phase request."""
    tmp = tmp_path_factory.mktemp("node")
    bag_dir = tmp / "bags"
    proc = start_node(bag_dir, tmp / "node.log")
    isolated_ros_env()
    rclpy.init()
    client_node = rclpy.create_node("test_client")
    client = client_node.create_client(PlanGait, "/biped_planner/plan_gait")
    try:
        assert client.wait_for_service(timeout_sec=30), (tmp / "node.log").read_text()
        good = call(client_node, client, PlanGait.Request(gait_type="two_phase", num_steps=2, **PAPER))
        yield {"node": client_node, "client": client, "good": good, "bag_dir": bag_dir, "proc": proc,
               "log": tmp / "node.log"}
    finally:
        client_node.destroy_node()
        rclpy.shutdown()
        stop_node(proc)


def latest(node, msg_type, topic: str, timeout: float = 10.0):
    """Subscribe late (transient_local) and return the latched message."""
    got = []
    sub = node.create_subscription(msg_type, topic, got.append, LATCHED)
    try:
        assert spin_until(node, lambda: bool(got), timeout), f"nothing latched on {topic}"
        return got[-1]
    finally:
        node.destroy_subscription(sub)


def test_good_request_answers_with_a_controller_ready_trajectory(ros_session):
    r = ros_session["good"]
    assert r.success, r.message
    assert r.error_code.val == PlanningErrorCode.SUCCESS
    assert r.answer_path == "cold", r.answer_path  # no library (library_dir none): the path as data, not text
    traj = r.trajectory
    joints = tuple(traj.joint_names)
    # Accepted by the controller configuration the node claims (docs/controllers/jtc_position_effort.yaml) ...
    assert trajectory_problems(traj, JtcConfig(joints, ("position", "effort"), True)) == []
    # ... and rejected by a stock JTC: a walking step ends moving, and efforts need an effort interface.
    stock = trajectory_problems(traj, JtcConfig(joints))
    assert any("Velocity of last trajectory point" in p for p in stock)
    assert any("effort fields are only supported" in p for p in stock)
    assert list(r.metrics.intervals_per_phase) and all(n >= 20 for n in r.metrics.intervals_per_phase)
    assert len(r.metrics.verification_names) == len(r.metrics.verification_values) > 3
    assert list(traj.joint_names) == ["left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle"]
    times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in traj.points])
    dt = np.diff(times)
    # Uniform, about 100 Hz: the spacing is period / round(period x rate), so that step boundaries are samples.
    assert np.allclose(dt, dt[0], atol=2e-9) and dt[0] == pytest.approx(0.01, rel=0.01)
    # Two steps: the second repeats the first with the legs swapped.
    period = r.metrics.period
    assert times[-1] == pytest.approx(2 * period, abs=0.011)
    pos = np.array([p.positions for p in traj.points])
    k = int(round(0.3 / 0.01))
    shifted = int(np.floor((0.3 + period) / 0.01 + 1e-9))
    t_a, t_b = times[k], times[shifted] - period  # nearly the same phase of the step
    assert abs(t_a - t_b) < 0.01
    assert np.allclose(pos[k, :3], pos[shifted, 3:], atol=0.05)
    # Efforts are the planned feed-forward torques, finite and within the effort limit.
    eff = np.array([p.effort for p in traj.points])
    assert np.all(np.abs(eff) <= 200.0) and np.abs(eff).max() > 1.0
    assert r.metrics.solver_status == "Solve_Succeeded" and r.metrics.max_constraint_violation < 1e-6


def test_late_subscribers_get_the_latched_plan(ros_session):
    node, r = ros_session["node"], ros_session["good"]
    traj = latest(node, JointTrajectory, "/biped_planner/joint_trajectory")
    zmp = latest(node, ZmpTrajectory, "/biped_planner/zmp")
    metrics = latest(node, GaitMetrics, "/biped_planner/metrics")
    assert traj == r.trajectory
    assert zmp == r.zmp
    assert metrics == r.metrics
    assert len(zmp.zmp_x) == len(traj.points)
    # Per contact point forces (issue 9) sum to the per-foot forces, in every phase.
    for foot in ("left", "right"):
        for c in ("x", "z"):
            parts = np.add(getattr(zmp, f"{foot}_heel_force_{c}"), getattr(zmp, f"{foot}_toe_force_{c}"))
            assert np.allclose(parts, getattr(zmp, f"{foot}_foot_force_{c}"), atol=1e-9)
    assert max(zmp.left_toe_force_z) > 10 and max(zmp.right_heel_force_z) > 10
    assert all(lo - 1e-3 <= z <= hi + 1e-3 for z, lo, hi in zip(zmp.zmp_x, zmp.support_min_x, zmp.support_max_x))


def _read_with_rosbags(bag: Path) -> dict[str, list]:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out: dict[str, list] = {}
    # AnyReader checks every type's RIHS01 hash against the schema text it parses from the bag.
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for conn, t_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
    return out


def test_bag_reads_back_with_rosbags_and_mcap_with_crcs(ros_session):
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message

    r = ros_session["good"]
    bag = Path(r.bag_path)
    assert bag.is_dir() and bag.parent == ros_session["bag_dir"].resolve()
    assert (bag / "metadata.yaml").is_file() and (bag / f"{bag.name}_0.mcap").is_file()
    # Independent reader 1: rosbags.
    topics = _read_with_rosbags(bag)
    assert set(topics) == {"/biped_planner/plan_request", "/biped_planner/joint_trajectory", "/biped_planner/zmp",
                           "/biped_planner/metrics", "/joint_states", "/biped_planner/base_pose"}
    traj = topics["/biped_planner/joint_trajectory"][0][1]
    assert len(traj.points) == len(r.trajectory.points)
    assert np.allclose([p.positions for p in traj.points], [p.positions for p in r.trajectory.points])
    assert np.allclose([p.effort for p in traj.points], [p.effort for p in r.trajectory.points])
    assert topics["/biped_planner/metrics"][0][1].energy == r.metrics.energy
    req = topics["/biped_planner/plan_request"][0][1]
    assert req.gait_type == "two_phase" and req.weight == 0.5 and req.num_steps == 2
    # The JointState stream covers the plan at the sample rate, log times along the plan's timeline.
    states = topics["/joint_states"]
    assert len(states) == len(r.trajectory.points)
    t = np.array([s[0] for s in states]) * 1e-9
    assert t[-1] - t[0] == pytest.approx(2 * r.metrics.period, abs=0.011)
    assert np.allclose(np.diff(t), np.diff(t)[0], atol=1e-6) and np.diff(t)[0] == pytest.approx(0.01, rel=0.01)
    stamps = np.array([s[1].header.stamp.sec + 1e-9 * s[1].header.stamp.nanosec for s in states])
    assert np.allclose(stamps, t, atol=1e-6)
    assert np.allclose([s[1].position for s in states], [p.positions for p in r.trajectory.points])
    # Independent reader 2: mcap with CRC validation; raw CDR equals what was published.
    with open(bag / f"{bag.name}_0.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary.statistics.message_count == 4 + 2 * len(states)
        assert summary.chunk_indexes
        raw = {ch.topic: msg.data for _, ch, msg in reader.iter_messages()}
        for schema in summary.schemas.values():
            assert schema.encoding == "ros2msg"
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr" and "offered_qos_profiles" in channel.metadata
            if channel.topic not in ("/joint_states", "/biped_planner/base_pose"):
                assert "transient_local" in channel.metadata["offered_qos_profiles"]
    # (compare decoded: CDR alignment padding bytes are not defined)
    assert deserialize_message(raw["/biped_planner/joint_trajectory"], JointTrajectory) == r.trajectory
    assert deserialize_message(raw["/biped_planner/zmp"], ZmpTrajectory) == r.zmp
    assert deserialize_message(raw["/biped_planner/metrics"], GaitMetrics) == r.metrics


def test_replay_republishes_recorded_topics(ros_session):
    node, r = ros_session["node"], ros_session["good"]
    from sensor_msgs.msg import JointState

    states, trajs = [], []
    # Under a namespace of its own: on /joint_states the planner node (its measured state) is a reader too, and the
    # replay starts once one reader has matched, so it played to the node's alone while this one was still being
    # discovered (0 of 161 samples here, all acknowledged). History for the whole replay (a plan's samples at 4x
    # their rate): with 100, a spin slowed by the machine's load let the reader's own queue overwrite samples.
    subs = [node.create_subscription(JointState, "/replay_one/joint_states", states.append, 1000),
            node.create_subscription(JointTrajectory, "/replay_one/biped_planner/joint_trajectory", trajs.append,
                                     LATCHED)]
    proc = subprocess.Popen([CLI_EXE, "replay", r.bag_path, "--rate", "4", "--namespace", "/replay_one"],
                            env=isolated_ros_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    n = len(r.trajectory.points)
    try:
        # The replay's own waits are bounded (matching 10 s, its barrier 3 s, then n / 4 samples' time).
        done = spin_until(node, lambda: proc.poll() is not None and len(states) >= n and trajs, 60)
        exited = proc.poll() is not None
    finally:
        if proc.poll() is None:
            proc.kill()
        out = proc.communicate()[0]
        for s in subs:
            node.destroy_subscription(s)
    assert done, f"replay exited: {exited}, {len(states)} of {n} samples; its output:\n{out}"
    assert proc.returncode == 0, out
    assert len(states) == n, out
    assert np.allclose([s.position for s in states], [p.positions for p in r.trajectory.points])
    assert any(t == r.trajectory for t in trajs)


# Replays in a row: a tiny configuration on every submission; BIPED_REPLAY_RUNS=20 for the longer run (about 100 s).
REPLAY_RUNS = int(os.environ.get("BIPED_REPLAY_RUNS", "8"))


def test_replays_in_a_row_lose_nothing_and_take_a_namespace(ros_session):
    node, r = ros_session["node"], ros_session["good"]
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    n = len(r.trajectory.points)
    lost = []
    for k in range(REPLAY_RUNS):
        states, clock = [], []
        # History for the whole burst (161 messages in about 80 ms at rate 20): this test spins slower than that.
        subs = [node.create_subscription(JointState, "/replay/joint_states", states.append, 1000),
                node.create_subscription(Clock, "/clock", clock.append, 100)]
        extra = ["--clock"] if k == 0 else []
        proc = subprocess.Popen([CLI_EXE, "replay", r.bag_path, "--rate", "20", "--namespace", "/replay", *extra],
                                env=isolated_ros_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            spin_until(node, lambda p=proc, got=states: p.poll() is not None and len(got) >= n, 30)
            spin_until(node, lambda got=states: len(got) >= n, 0.2)
        finally:
            if proc.poll() is None:
                proc.kill()
            out = proc.communicate()[0]
            for s in subs:
                node.destroy_subscription(s)
        assert proc.returncode == 0, out
        lost.append(n - len(states))
        if k == 0:
            assert clock and clock[-1].clock.sec > 0
    print(f"\nreplay: {REPLAY_RUNS} runs of {n} JointState messages, lost per run: {lost}")
    assert lost == [0] * REPLAY_RUNS


def test_replay_of_a_damaged_bag_fails_with_a_clear_message(ros_session, tmp_path):
    bag = Path(ros_session["good"].bag_path)
    broken = tmp_path / "broken"
    broken.mkdir()
    data = (bag / f"{bag.name}_0.mcap").read_bytes()
    (broken / "broken_0.mcap").write_bytes(data[: len(data) // 2])
    res = subprocess.run([CLI_EXE, "replay", str(broken)], env=isolated_ros_env(), capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2
    assert "damaged or truncated" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.parametrize(("change", "code"), [
    ({"speed": math.nan}, PlanningErrorCode.INVALID_REQUEST),
    ({"gait_type": "hopping"}, PlanningErrorCode.INVALID_REQUEST),
    ({"step_length": 5.0}, PlanningErrorCode.UNREACHABLE),
    ({"sample_rate": -5.0}, PlanningErrorCode.INVALID_REQUEST),
])
def test_bad_request_gets_its_code_publishes_and_records_nothing(ros_session, change, code):
    node, client, good = ros_session["node"], ros_session["client"], ros_session["good"]
    bags_before = sorted(p.name for p in ros_session["bag_dir"].iterdir())
    seen = []
    sub = node.create_subscription(JointTrajectory, "/biped_planner/joint_trajectory", seen.append, LATCHED)
    assert spin_until(node, lambda: bool(seen), 10)
    t0 = time.monotonic()
    fields = {"gait_type": "two_phase", **PAPER, **change}
    bad = call(node, client, PlanGait.Request(**fields), timeout=30)
    assert time.monotonic() - t0 < 5.0
    assert not bad.success and bad.error_code.val == code, bad.message
    assert bad.message and len(bad.trajectory.points) == 0 and bad.bag_path == ""
    spin_until(node, lambda: len(seen) > 1, 1.0)
    node.destroy_subscription(sub)
    assert len(seen) == 1 and seen[0] == good.trajectory  # still the last good plan
    assert sorted(p.name for p in ros_session["bag_dir"].iterdir()) == bags_before
    assert ros_session["proc"].poll() is None  # still serving


def test_node_answers_a_good_request_after_bad_ones(ros_session):
    node, client = ros_session["node"], ros_session["client"]
    call(node, client, PlanGait.Request(gait_type="two_phase", speed=math.inf, step_length=0.4), timeout=30)
    again = call(node, client, PlanGait.Request(gait_type="two_phase", **PAPER))
    assert again.success, again.message
    assert again.metrics.energy == pytest.approx(ros_session["good"].metrics.energy, rel=1e-6)
    assert again.bag_path != ros_session["good"].bag_path and Path(again.bag_path).is_dir()
