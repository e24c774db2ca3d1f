"""The PlanGait action and the node's ROS surface, one fast node (coarse mesh, open gate) shared by the tests:
feedback, cancel, one goal at a time, parameters validated at set time, markers, diagnostics, live preview,
the controller topic, a second node of the same name, and the `call` CLI."""

from __future__ import annotations

import json
import math
import subprocess
import time

import numpy as np
import pytest

from tests.ros_helpers import CLI_EXE, fast_planner_yaml, isolated_ros_env, spin_until, start_node, stop_node

pytestmark = [pytest.mark.ros, pytest.mark.slow]
rclpy = pytest.importorskip("rclpy")
from biped_planner_interfaces.action import PlanGait as PlanGaitAction  # noqa: E402
from biped_planner_interfaces.msg import PlanningErrorCode  # noqa: E402
from biped_planner_interfaces.srv import PlanGait  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
PAPER = {"speed": 0.5119, "step_length": 0.4095}
NS = "/act"
CONTROLLER_TOPIC = "/act_controller/joint_trajectory"


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("action")
    yaml = fast_planner_yaml(tmp)
    proc = start_node(tmp / "bags", tmp / "node.log", f"planner_yaml:={yaml}", f"controller_topic:={CONTROLLER_TOPIC}",
                      namespace=NS)
    isolated_ros_env()
    rclpy.init()
    node = rclpy.create_node("test_action")
    client = ActionClient(node, PlanGaitAction, f"{NS}/biped_planner/plan_gait")
    try:
        assert client.wait_for_server(timeout_sec=30), (tmp / "node.log").read_text()
        yield {"node": node, "client": client, "proc": proc, "tmp": tmp, "yaml": yaml, "log": tmp / "node.log",
               "params": AsyncParameterClient(node, f"{NS}/biped_planner")}
    finally:
        node.destroy_node()
        rclpy.shutdown()
        stop_node(proc)


def send(rig, feedback: list | None = None, **fields):
    """Send a goal; (goal handle, result future). Asserts that it was accepted."""
    goal = PlanGaitAction.Goal(**{"gait_type": "two_phase", **PAPER, **fields})
    sent = rig["client"].send_goal_async(goal, feedback_callback=(
        (lambda m: feedback.append((time.monotonic(), m.feedback))) if feedback is not None else None))
    assert spin_until(rig["node"], sent.done, 10)
    handle = sent.result()
    assert handle.accepted
    return handle, handle.get_result_async()


def result_of(rig, future, timeout: float = 120.0):
    assert spin_until(rig["node"], future.done, timeout)
    return future.result()


def set_param(rig, name: str, value):
    fut = rig["params"].set_parameters([Parameter(name, value=value)])
    assert spin_until(rig["node"], fut.done, 5)
    return fut.result().results[0]


def test_goal_gives_feedback_at_most_10_hz_and_the_result(rig):
    feedback: list = []
    _, future = send(rig, feedback, gait_type="three_phase", num_steps=2)
    wrapped = result_of(rig, future)
    r = wrapped.result
    assert wrapped.status == 4 and r.success, r.message  # GoalStatus.STATUS_SUCCEEDED
    assert r.error_code.val == PlanningErrorCode.SUCCESS and r.bag_path and len(r.trajectory.points) > 100
    assert list(r.metrics.intervals_per_phase) == [4, 4, 4]
    assert r.answer_path == "cold", r.answer_path
    solving = [f for _, f in feedback if f.stage == "solving"]
    assert len(solving) >= 5
    iterations = [f.iteration for f in solving]
    assert iterations == sorted(iterations) and iterations[-1] > 10
    assert all(list(f.intervals_per_phase) == [4, 4, 4] and f.refinement_round == 0 for f in solving)
    assert all(np.isfinite([f.objective, f.primal_infeasibility, f.dual_infeasibility]).all() for f in solving)
    elapsed = [f.elapsed for _, f in feedback]
    assert elapsed == sorted(elapsed)
    gaps = np.diff([t for t, _ in feedback])
    print(f"\nfeedback: {len(feedback)} messages, smallest gap {gaps.min() * 1e3:.0f} ms, "
          f"last iteration {iterations[-1]}")
    assert np.median(gaps) >= 0.09  # at most 10 Hz (receive times jitter a little)
    assert np.diff([f.elapsed for _, f in feedback]).min() >= 0.095


def test_cancel_stops_the_solve_within_200_ms_and_publishes_nothing(rig):
    node = rig["node"]
    seen = []
    sub = node.create_subscription(JointTrajectory, f"{NS}/biped_planner/joint_trajectory", seen.append, LATCHED)
    spin_until(node, lambda: bool(seen), 5)
    before = len(seen)
    feedback: list = []
    handle, future = send(rig, feedback, gait_type="three_phase", num_steps=2, weight=0.3, use_weight=True)
    assert spin_until(node, lambda: any(f.stage == "solving" for _, f in feedback), 60)
    t0 = time.monotonic()
    cancel = handle.cancel_goal_async()
    wrapped = result_of(rig, future, 5)
    latency = time.monotonic() - t0
    print(f"\ncancel: result after {latency * 1e3:.0f} ms: {wrapped.result.message}")
    assert spin_until(node, cancel.done, 2) and cancel.result().goals_canceling
    assert wrapped.status == 5  # GoalStatus.STATUS_CANCELED
    assert wrapped.result.error_code.val == PlanningErrorCode.CANCELLED and not wrapped.result.trajectory.points
    # The 200 ms target is a figure (printed above; README), not a timed assertion: on a loaded machine the
    # round trip varies. What is asserted: the solve was interrupted, not waited for (the same goal, not
    # cancelled, needs more iterations than were run), and the answer came within a second.
    # Why 1 s: the node stops IPOPT at its next iteration, so the latency is at most one iteration plus the DDS round
    # trips. `biped-planner bench --cancel 20` (analysis/cancel_bench.py: the node in its own process, the full mesh,
    # three-phase, cancels at random moments of the solve), on this 2-core machine under nice 10 beside other jobs:
    # at load average 8, median 127 ms, p95 211 ms, max 258 ms (17 of 20 within 200 ms); at load 6, median 141 ms,
    # p95 233 ms, max 242 ms (18 of 20); iterations of ~0.1 s, slower under load. 1 s is 4x the worst of those: it
    # fails when the cancel is not honoured at the next iteration (a solve waited for takes seconds; the iteration
    # count below catches that too), not when a busy machine slows one iteration.
    assert latency < 1.0
    spin_until(node, lambda: len(seen) > before, 0.5)
    assert len(seen) == before
    node.destroy_subscription(sub)
    again = result_of(rig, send(rig, gait_type="three_phase", num_steps=2, weight=0.3, use_weight=True)[1])
    assert again.result.success, again.result.message  # and the next goal is served
    ran = int(wrapped.result.message.split("cancelled after ")[1].split(" iterations")[0])
    assert ran < again.result.metrics.iterations, (wrapped.result.message, again.result.metrics.iterations)


def test_the_cancel_benchmark_cancels_each_goal_inside_its_solve(rig):
    """`biped-planner bench --cancel` end to end on this node, two goals (so that it cannot rot); no timings asserted:
    each goal cancelled 0-20 ms after its first solving feedback is answered CANCELLED with no trajectory."""
    from biped_planner.analysis.cancel_bench import CANCEL_TARGET_MS, cancel_trials, summarize

    rows = cancel_trials(rig["node"], f"{NS}/biped_planner/plan_gait", goals=2, delay_s=(0.0, 0.02),
                         progress=lambda s: None)
    figures = summarize(rows)
    assert figures["goals"] == 2 and figures["other"] == 0 and figures["cancelled"] >= 1, rows
    for r in rows:
        if r["status"] == "cancelled":
            assert r["error_code"] == PlanningErrorCode.CANCELLED and r["points"] == 0 and r["latency_ms"] > 0, r
    assert figures["target_ms"] == CANCEL_TARGET_MS == 200.0
    assert figures["min_ms"] <= figures["median_ms"] <= figures["max_ms"]


def test_one_goal_at_a_time_second_goal_rejected_service_busy(rig):
    node = rig["node"]
    handle, future = send(rig, gait_type="three_phase", num_steps=2)
    second = rig["client"].send_goal_async(PlanGaitAction.Goal(gait_type="two_phase", **PAPER))
    assert spin_until(node, second.done, 5)
    assert not second.result().accepted
    service = node.create_client(PlanGait, f"{NS}/biped_planner/plan_gait")
    assert service.wait_for_service(timeout_sec=5)
    busy = service.call_async(PlanGait.Request(gait_type="two_phase", **PAPER))
    assert spin_until(node, busy.done, 5)
    assert busy.result().error_code.val == PlanningErrorCode.BUSY
    assert result_of(rig, future).result.success
    # The service and the action share ~/plan_gait; after the goal, the service serves again.
    served = service.call_async(PlanGait.Request(gait_type="two_phase", **PAPER))
    assert spin_until(node, served.done, 120) and served.result().success, served.result().message
    node.destroy_client(service)


def test_low_sample_rate_and_bad_profile_are_invalid_before_any_solve(rig):
    for fields in ({"sample_rate": 5.0}, {"profile": "fastest"}):
        t0 = time.monotonic()
        wrapped = result_of(rig, send(rig, **fields)[1], 10)
        assert wrapped.result.error_code.val == PlanningErrorCode.INVALID_REQUEST, (fields, wrapped.result.message)
        assert time.monotonic() - t0 < 1.0 and wrapped.status == 6  # GoalStatus.STATUS_ABORTED


def test_a_goal_may_name_the_robust_profile(rig):
    """The robust profile is planned with its own constraints and said so in the result's metrics."""
    wrapped = result_of(rig, send(rig, profile="robust", num_steps=1)[1])
    assert wrapped.result.success, wrapped.result.message
    assert wrapped.result.metrics.profile == "robust"
    names = list(wrapped.result.metrics.verification_names)
    assert "max_landing_cone_violation_m" in names


@pytest.mark.parametrize(("name", "value", "accepted"), [
    ("first_support_leg", "middle", False),
    ("first_support_leg", "right", True),
    ("frame_id", "", False),
    ("frame_id", "has space", False),
    ("bag_dir", "/proc/biped_planner_bags", False),
    ("profile", "fast", False),
    ("sample_rate_hz", 100, True),  # an integer where a float is declared
    ("sample_rate_hz", 2000.0, False),
    ("trajectory_efforts", False, True),
    ("controller_command_interfaces", ["velocity", "effort"], False),
    ("controller_command_interfaces", ["position"], False),  # efforts on, but no effort interface
    ("intervals_per_phase", 10, False),  # read-only
])
def test_parameters_are_validated_at_set_time(rig, name, value, accepted):
    result = set_param(rig, name, value)
    assert result.successful == accepted, result.reason
    if not accepted:
        assert result.reason
    fut = rig["params"].get_parameters([name])
    assert spin_until(rig["node"], fut.done, 5)
    got = fut.result().values[0]
    if name == "sample_rate_hz" and accepted:
        assert got.double_value == 100.0
    for restore in (("first_support_leg", "left"), ("trajectory_efforts", True)):
        if name == restore[0]:
            assert set_param(rig, *restore).successful


def test_markers_diagnostics_and_the_controller_topic(rig):
    node = rig["node"]
    markers, diags, controller = [], [], []
    subs = [node.create_subscription(MarkerArray, f"{NS}/biped_planner/markers", markers.append, LATCHED),
            node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)]
    assert spin_until(node, lambda: bool(markers), 10)
    namespaces = {m.ns for m in markers[-1].markers}
    assert {"footprints", "support_polygon", "zmp", "zmp_desired", "base_path", "com_path", "swing_toe",
            "clearance_curve"} <= namespaces
    zmp = next(m for m in markers[-1].markers if m.ns == "zmp")
    assert len(zmp.points) > 50 and all(abs(p.y) < 1e-12 for p in zmp.points)
    com = next(m for m in markers[-1].markers if m.ns == "com_path")
    base = next(m for m in markers[-1].markers if m.ns == "base_path")
    assert all(b.z < c.z < b.z + 0.3 for c, b in zip(com.points, base.points))  # the heavy torso sits above the hips
    toes = [m for m in markers[-1].markers if m.ns == "swing_toe"]
    floors = [m for m in markers[-1].markers if m.ns == "clearance_curve"]
    assert toes and len(toes) == len(floors)
    # This rig's plans are not verified (4 intervals, open gate): between collocation points their toe may dip
    # under the curve. Eq. 26 on the markers of verified plans: tests/test_markers.py.
    for toe, floor in zip(toes, floors):
        assert len(toe.points) == len(floor.points) and all(math.isfinite(f.z) for f in floor.points)
        assert max(f.z for f in floor.points) > 0.01
    assert spin_until(node, lambda: any("plans_served" in {kv.key for s in d.status for kv in s.values}
                                        for d in diags), 5)
    # A controller that subscribes late (volatile, as JTC does) gets the last plan when it matches.
    subs.append(node.create_subscription(JointTrajectory, CONTROLLER_TOPIC, controller.append,
                                         QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)))
    assert spin_until(node, lambda: bool(controller), 5), "the late controller got no plan"
    assert controller[0].points and controller[0].header.stamp.sec == 0
    for s in subs:
        node.destroy_subscription(s)


def test_live_preview_plays_the_last_plan_at_real_time(rig):
    node = rig["node"]
    states = []
    sub = node.create_subscription(JointState, "/joint_states", lambda m: states.append((time.monotonic(), m)), 50)
    assert set_param(rig, "preview", True).successful
    try:
        assert spin_until(node, lambda: len(states) > 60, 5)
    finally:
        assert set_param(rig, "preview", False).successful
        node.destroy_subscription(sub)
    t = np.array([s[0] for s in states])
    stamps = np.array([s[1].header.stamp.sec + 1e-9 * s[1].header.stamp.nanosec for s in states])
    rate = (len(t) - 1) / (t[-1] - t[0])
    assert 30 <= rate <= 70  # a 50 Hz timer
    assert np.all(np.diff(stamps) > 0) and abs((stamps[-1] - stamps[0]) - (t[-1] - t[0])) < 0.2
    assert len(states[0][1].name) == 6 and len({tuple(s.position) for _, s in states}) > 30


def test_a_second_node_of_the_same_name_refuses_to_start(rig):
    log = rig["tmp"] / "twin.log"
    # Looks 5 s for its twin (default 1 s): on a loaded machine DDS discovery took longer than 1 s (seen: the
    # twin started and served, in 2 of 4 runs beside a full test suite).
    twin = start_node(rig["tmp"] / "twin_bags", log, f"planner_yaml:={rig['yaml']}", "unique_name_check_s:=5.0",
                      namespace=NS)
    try:
        assert twin.wait(timeout=30) == 1
    finally:
        stop_node(twin)
    text = log.read_text()
    assert "refusing to start" in text and "__node:=" in text
    assert rig["proc"].poll() is None


def test_call_cli_uses_the_action_and_shows_progress(rig):
    res = subprocess.run([CLI_EXE, "call", "--gait", "two_phase", "--speed", "0.5119", "--step-length", "0.4095",
                          "--action", f"{NS}/biped_planner/plan_gait"], capture_output=True, text=True, timeout=180,
                         env=isolated_ros_env())
    assert res.returncode == 0, res.stderr
    assert "solving" in res.stderr and "iter" in res.stderr and "inf_pr" in res.stderr
    assert "success" in res.stdout and "True" in res.stdout
    res = subprocess.run([CLI_EXE, "call", "--gait", "three_phase", "--speed", "0.8", "--step-length", "0.3", "--json",
                          "--action", f"{NS}/biped_planner/plan_gait"], capture_output=True, text=True, timeout=180,
                         env=isolated_ros_env())
    assert res.returncode == 0, res.stderr
    answer = json.loads(res.stdout)
    assert answer["success"] and answer["gait_type"] == "three_phase" and len(answer["intervals_per_phase"]) == 3
    assert answer["answer_path"] == "cold", answer["answer_path"]
