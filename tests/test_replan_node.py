"""Re-planning from a measured state through the real node (issue 36): every kind of bad measured state, given in
the PlanWalk goal or taken from the latest JointState / Odometry (use_measured_state), is refused at once with
INVALID_REQUEST (UNREACHABLE for a double-support state), nothing published or recorded."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from tests.ros_helpers import isolated_ros_env, spin_until, start_node, stop_node

pytestmark = [pytest.mark.ros]
rclpy = pytest.importorskip("rclpy")
from biped_planner_interfaces.action import PlanWalk as PlanWalkAction  # noqa: E402
from biped_planner_interfaces.msg import PlanningErrorCode, WalkSegment  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from biped_planner.core.config import load_robot  # noqa: E402
from biped_planner.core.state import BASE_FIELDS, measured_from_model  # noqa: E402
from tests.test_state import toe_off_posture  # noqa: E402

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
NS = "/replan"
ACTION = f"{NS}/biped_planner/plan_walk"
STATUS_ABORTED = 6


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("replan_node")
    proc = start_node(tmp / "bags", tmp / "node.log", "measured_odometry_topic:=/replan_test/odom",
                      "measured_joint_states_topic:=/replan_test/joint_states", "measured_state_max_age_s:=5.0",
                      namespace=NS)
    isolated_ros_env()
    rclpy.init()
    node = rclpy.create_node("test_replan_node")
    client = ActionClient(node, PlanWalkAction, ACTION)
    seen: list[JointTrajectory] = []
    sub = node.create_subscription(JointTrajectory, f"{NS}/biped_planner/joint_trajectory", seen.append, LATCHED)
    joints_pub = node.create_publisher(JointState, "/replan_test/joint_states", 10)
    odom_pub = node.create_publisher(Odometry, "/replan_test/odom", 10)
    try:
        assert client.wait_for_server(timeout_sec=60), (tmp / "node.log").read_text()
        yield {"node": node, "client": client, "seen": seen, "bags": tmp / "bags", "joints": joints_pub,
               "odom": odom_pub, "log": tmp / "node.log"}
    finally:
        node.destroy_subscription(sub)
        node.destroy_node()
        rclpy.shutdown()
        stop_node(proc)


def measured():
    robot = load_robot()
    q, qd = toe_off_posture(robot)
    return measured_from_model(q, qd, "left", robot, (0.5, 0.0))


def goal_of(m, **fields) -> PlanWalkAction.Goal:
    g = PlanWalkAction.Goal(gait_type="two_phase", segments=[WalkSegment(speed=0.5119, step_length=0.4095, steps=1)])
    g.measured_joint_names = list(m.joint_names)
    g.measured_position, g.measured_velocity = list(m.position), list(m.velocity)
    g.measured_base = [float(getattr(m.base, k)) for k in BASE_FIELDS]
    g.measured_stance = m.stance
    for k, v in fields.items():
        setattr(g, k, v)
    return g


def stamp_of(t: float):
    from builtin_interfaces.msg import Time

    return Time(sec=int(t), nanosec=int((t - int(t)) * 1e9))


def refused(rig, goal, code, text) -> None:
    sent = rig["client"].send_goal_async(goal)
    assert spin_until(rig["node"], sent.done, 10)
    handle = sent.result()
    assert handle.accepted
    t0 = time.monotonic()
    fut = handle.get_result_async()
    assert spin_until(rig["node"], fut.done, 10)
    wrapped = fut.result()
    r = wrapped.result
    assert (r.error_code.val, wrapped.status) == (code, STATUS_ABORTED), r.message
    assert text in r.message and not r.success and not r.trajectory.points and not r.bag_path, r.message
    assert time.monotonic() - t0 < 2.0, "refused before any solve"


def test_bad_measured_states_in_the_goal_are_refused_nothing_published(rig):
    m = measured()
    now = time.time()
    cases = [
        (goal_of(replace(m, position=(m.position[0], math.nan, *m.position[2:]))), PlanningErrorCode.INVALID_REQUEST,
         "not finite"),
        (goal_of(replace(m, position=(m.position[0], -0.4, *m.position[2:]))), PlanningErrorCode.INVALID_REQUEST,
         "outside the knee limits"),
        (goal_of(m, measured_stamp=stamp_of(now - 30.0)), PlanningErrorCode.INVALID_REQUEST, "s old"),
        (goal_of(replace(m, base=replace(m.base, z=m.base.z + 0.03))), PlanningErrorCode.INVALID_REQUEST,
         "said to be down"),
        (goal_of(replace(m, base=replace(m.base, vx=m.base.vx + 0.6))), PlanningErrorCode.INVALID_REQUEST,
         "heel speed"),
        (goal_of(m, measured_base=[0.0, 0.5]), PlanningErrorCode.INVALID_REQUEST, "measured_base"),
        (goal_of(m, start_state=[0.0] * 14), PlanningErrorCode.INVALID_REQUEST, "exclude each other"),
        (goal_of(m, measured_stance="hopping"), PlanningErrorCode.INVALID_REQUEST, "stance"),
    ]
    spin_until(rig["node"], lambda: False, 0.5)
    published = len(rig["seen"])
    for goal, code, text in cases:
        refused(rig, goal, code, text)
    spin_until(rig["node"], lambda: len(rig["seen"]) > published, 1.0)
    assert len(rig["seen"]) == published
    assert not rig["bags"].exists() or not any(rig["bags"].iterdir())


def _publish_latest(rig, m, stamp: float, z_offset: float = 0.0) -> None:
    js = JointState(name=list(m.joint_names), position=list(m.position), velocity=list(m.velocity))
    od = Odometry()
    for msg in (js, od):
        msg.header.stamp = stamp_of(stamp)
    od.pose.pose.position.x, od.pose.pose.position.z = m.base.x, m.base.z + z_offset
    od.pose.pose.orientation.w, od.pose.pose.orientation.y = math.cos(m.base.pitch / 2), math.sin(m.base.pitch / 2)
    od.twist.twist.linear.x, od.twist.twist.linear.z, od.twist.twist.angular.y = m.base.vx, m.base.vz, m.base.pitch_rate
    for _ in range(5):
        rig["joints"].publish(js)
        rig["odom"].publish(od)
        spin_until(rig["node"], lambda: False, 0.1)


def test_use_measured_state_refuses_nothing_received_stale_and_inconsistent(rig):
    m = measured()
    published = len(rig["seen"])
    use = {"measured_joint_names": [], "measured_position": [], "measured_velocity": [], "measured_base": [],
           "use_measured_state": True}
    refused(rig, goal_of(m, **use), PlanningErrorCode.INVALID_REQUEST, "nothing received yet")
    _publish_latest(rig, m, time.time() - 30.0)  # 30 s old (the rig allows 5 s)
    refused(rig, goal_of(m, **use), PlanningErrorCode.INVALID_REQUEST, "s old")
    _publish_latest(rig, m, time.time() + 3600.0, z_offset=0.05)  # the stance foot 5 cm up (and stamped ahead)
    refused(rig, goal_of(m, **use), PlanningErrorCode.INVALID_REQUEST, "future")
    _publish_latest(rig, m, time.time(), z_offset=0.05)
    refused(rig, goal_of(m, **use), PlanningErrorCode.INVALID_REQUEST, "said to be down")
    # consistent both-feet-down standing: well formed, but no step starts in double support
    robot = load_robot()
    q, _ = toe_off_posture(robot)
    q[4], q[5], q[6] = q[2], q[1], 0.0
    both = replace(measured_from_model(q, np.zeros(7), "left", robot), stance="both")
    refused(rig, goal_of(both), PlanningErrorCode.UNREACHABLE, "toe-off")
    spin_until(rig["node"], lambda: len(rig["seen"]) > published, 1.0)
    assert len(rig["seen"]) == published


def test_call_walk_from_state_sends_the_measured_state(rig, tmp_path):
    import json
    import subprocess

    from tests.ros_helpers import CLI_EXE

    m = measured()
    d = m.to_dict()
    d["base"]["z"] += 0.02  # the stance heel 2 cm up: refused by the node, not the client
    d["stamp_s"] = time.time() + 60.0  # ... and stamped a minute ahead: the node sees the client's stamp
    path = tmp_path / "state.json"
    path.write_text(json.dumps(d))
    res = subprocess.run([CLI_EXE, "call-walk", "--gait", "two_phase", "--segment", "0.5119,0.4095,1", "--json",
                          "--action", ACTION, "--wait", "30", "--from-state", str(path)], capture_output=True,
                         text=True, timeout=120, env=isolated_ros_env())
    assert res.returncode == 2, res.stderr
    out = json.loads(res.stdout)
    assert not out["success"] and out["error_name"] == "INVALID_REQUEST" and out["steps"] == []
    assert "stamped" in out["message"] and "in the future" in out["message"], out["message"]
    del d["stamp_s"]
    path.write_text(json.dumps(d))
    res = subprocess.run([CLI_EXE, "call-walk", "--gait", "two_phase", "--segment", "0.5119,0.4095,1", "--json",
                          "--action", ACTION, "--wait", "30", "--from-state", str(path)], capture_output=True,
                         text=True, timeout=120, env=isolated_ros_env())
    out = json.loads(res.stdout)
    assert res.returncode == 2 and out["error_name"] == "INVALID_REQUEST", res.stderr
    assert "the left foot is said to be down but its heel height is +0.0200 m" in out["message"], out["message"]
