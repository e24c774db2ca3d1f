"""Walks through the real node (issue 22): ~/plan_walk action and service, one node for the module, gait library
loaded (the periodic step from it), the real gate. Hostile requests are refused before any solve with the segment
named, nothing published or recorded; a cancelled walk answers at once; one real walk of two segments (standing -> 1
step at 0.45 m/s x 0.38 m -> a transition -> 1 step at the paper case -> standing) starts and ends at rest, passes
JTC's default checks, and is recorded as one bag."""

from __future__ import annotations

import json
import math
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from tests.ros_helpers import CLI_EXE, isolated_ros_env, spin_until, start_node, stop_node

pytestmark = [pytest.mark.ros, pytest.mark.slow]
rclpy = pytest.importorskip("rclpy")
from biped_planner_interfaces.action import PlanWalk as PlanWalkAction  # noqa: E402
from biped_planner_interfaces.msg import PlanningErrorCode, WalkSegment  # noqa: E402
from biped_planner_interfaces.srv import PlanGait, PlanWalk  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from biped_planner.bags.msgdefs import message_class  # noqa: E402
from biped_planner.bags.rosbag import read_bag  # noqa: E402
from biped_planner.core.answer import ANSWER_PATHS  # noqa: E402
from biped_planner.ros.jtc import FLT_EPSILON, JtcConfig, trajectory_problems  # noqa: E402

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
NS = "/walk"
ACTION = f"{NS}/biped_planner/plan_walk"
PAPER = (0.5119, 0.4095)
STATUS_SUCCEEDED, STATUS_CANCELED, STATUS_ABORTED = 4, 5, 6
# A transient step plans in 30-90 s on an idle 2-core machine; allow a loaded one.
WALK_TIMEOUT_S = 1200.0


def segments(*rows: tuple[float, float, int]) -> list[WalkSegment]:
    return [WalkSegment(speed=v, step_length=s, steps=n) for v, s, n in rows]


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("walk_node")
    # The solve-time limit covers one step's refinement rounds; raised so that a loaded machine does not
    # turn the real walk into TIMEOUT.
    proc = start_node(tmp / "bags", tmp / "node.log", "library_dir:=default", "max_solve_time_s:=600.0",
                      namespace=NS)
    isolated_ros_env()
    rclpy.init()
    node = rclpy.create_node("test_walk_node")
    client = ActionClient(node, PlanWalkAction, ACTION)
    seen: list[JointTrajectory] = []
    markers: list[MarkerArray] = []
    subs = [node.create_subscription(JointTrajectory, f"{NS}/biped_planner/joint_trajectory", seen.append, LATCHED),
            node.create_subscription(MarkerArray, f"{NS}/biped_planner/markers", markers.append, LATCHED)]
    try:
        assert client.wait_for_server(timeout_sec=60), (tmp / "node.log").read_text()
        yield {"node": node, "client": client, "proc": proc, "tmp": tmp, "bags": tmp / "bags", "seen": seen,
               "markers": markers, "log": tmp / "node.log"}
    finally:
        for s in subs:
            node.destroy_subscription(s)
        node.destroy_node()
        rclpy.shutdown()
        stop_node(proc)


def send(rig, goal: PlanWalkAction.Goal, feedback: list | None = None, idle_within_s: float = 30.0):
    """Send a goal; (handle, result future). Asserts that it was accepted once the node was idle: a goal cancelled
    just before may still hold the solve lock for a moment (its worker stops at the solver's next iteration)."""
    deadline = time.monotonic() + idle_within_s
    while True:
        sent = rig["client"].send_goal_async(goal, feedback_callback=(
            (lambda m: feedback.append((time.monotonic(), m.feedback))) if feedback is not None else None))
        assert spin_until(rig["node"], sent.done, 10)
        handle = sent.result()
        if handle.accepted or time.monotonic() > deadline:
            break
        spin_until(rig["node"], lambda: False, 0.2)
    assert handle.accepted, "the node stayed busy"
    return handle, handle.get_result_async()


def result_of(rig, future, timeout: float):
    assert spin_until(rig["node"], future.done, timeout), f"no result in {timeout:.0f} s"
    return future.result()


def bags(rig) -> list[Path]:
    return sorted(rig["bags"].iterdir()) if rig["bags"].exists() else []


HOSTILE = [
    # (goal fields, expected code, text the message must contain)
    ({"segments": []}, PlanningErrorCode.INVALID_REQUEST, "segments: a walk needs at least one segment"),
    ({"segments": segments((*PAPER, 5000))}, PlanningErrorCode.INVALID_REQUEST, "segments[0].steps"),
    ({"segments": segments((*PAPER, 2), (0.62, 0.45, 2), (math.nan, 0.45, 2))}, PlanningErrorCode.INVALID_REQUEST,
     "segments[2].speed_m_s"),
    ({"segments": segments((*PAPER, 2), (5.0, 0.45, 2))}, PlanningErrorCode.UNREACHABLE, "segments[1].speed_m_s"),
    ({"segments": segments((*PAPER, 1), (0.62, math.inf, 1))}, PlanningErrorCode.INVALID_REQUEST,
     "segments[1].step_length_m"),
    ({"segments": segments((*PAPER, 1)), "start": "running"}, PlanningErrorCode.INVALID_REQUEST, "start"),
    ({"segments": segments((*PAPER, 1)), "start": "walking"}, PlanningErrorCode.INVALID_REQUEST, "start_state"),
    ({"segments": segments((*PAPER, 1)), "sample_rate": 3.0}, PlanningErrorCode.INVALID_REQUEST, "sample_rate"),
    ({"segments": segments((*PAPER, 1)), "gait_type": "four_phase"}, PlanningErrorCode.INVALID_REQUEST, "gait_type"),
    ({"segments": segments((*PAPER, 1)), "grid_tolerance": 0.5}, PlanningErrorCode.INVALID_REQUEST, "grid_tolerance"),
]


def test_hostile_walks_are_refused_at_once_naming_the_segment_nothing_published_or_recorded(rig):
    node = rig["node"]
    spin_until(node, lambda: False, 1.0)  # a latched trajectory of an earlier walk arrives now, if there is one
    published, recorded = len(rig["seen"]), bags(rig)
    for fields, code, text in HOSTILE:
        goal = PlanWalkAction.Goal(**{"gait_type": "two_phase", **fields})
        t0 = time.monotonic()
        wrapped = result_of(rig, send(rig, goal)[1], 10)
        r = wrapped.result
        assert (r.error_code.val, wrapped.status) == (code, STATUS_ABORTED), (fields, r.message)
        assert text in r.message and not r.success, (fields, r.message)
        assert not r.trajectory.points and not r.metrics and not r.bag_path and not r.step_kinds
        assert time.monotonic() - t0 < 2.0, "refused before any solve"
    service = node.create_client(PlanWalk, f"{NS}/biped_planner/plan_walk")
    assert service.wait_for_service(timeout_sec=10)
    fut = service.call_async(PlanWalk.Request(gait_type="three_phase",
                                              segments=segments((*PAPER, 1), (*PAPER, 1), (0.5, math.nan, 1))))
    assert spin_until(node, fut.done, 10)
    assert fut.result().error_code.val == PlanningErrorCode.INVALID_REQUEST
    assert "segments[2].step_length_m" in fut.result().message
    node.destroy_client(service)
    spin_until(node, lambda: len(rig["seen"]) > published, 1.0)
    assert len(rig["seen"]) == published and bags(rig) == recorded


def test_call_walk_cli_reports_a_refusal_in_one_json_object(rig):
    res = subprocess.run([CLI_EXE, "call-walk", "--gait", "two_phase", "--segment", "0.5119,0.4095,1",
                          "--segment", "0.62,0.45,1", "--segment", "nan,0.45,1", "--json", "--action", ACTION,
                          "--wait", "30"], capture_output=True, text=True, timeout=120, env=isolated_ros_env())
    assert res.returncode == 2, res.stderr
    out = json.loads(res.stdout)
    assert not out["success"] and out["error_name"] == "INVALID_REQUEST" and out["steps"] == []
    assert out["answer_path"] == ""  # refused: no path answered
    assert "segments[2].speed_m_s" in out["message"] and out["bag_path"] == ""


def test_a_cancelled_walk_answers_cancelled_at_once_and_publishes_nothing(rig):
    node = rig["node"]
    spin_until(node, lambda: False, 0.5)
    published, recorded = len(rig["seen"]), bags(rig)
    feedback: list = []
    handle, future = send(rig, PlanWalkAction.Goal(gait_type="two_phase", segments=segments((*PAPER, 1))), feedback)
    # a transient step solving (the initiation is stored: the transition from the stored gait into the segment)
    assert spin_until(node, lambda: any(f.stage == "solving" and f.kind != "periodic" for _, f in feedback), 300), \
        [(f.kind, f.stage) for _, f in feedback][-5:]
    t0 = time.monotonic()
    handle.cancel_goal_async()
    wrapped = result_of(rig, future, 5)
    latency = time.monotonic() - t0
    print(f"\nwalk cancel: result after {latency * 1e3:.0f} ms: {wrapped.result.message}")
    assert wrapped.status == STATUS_CANCELED and wrapped.result.error_code.val == PlanningErrorCode.CANCELLED
    assert latency < 1.0 and not wrapped.result.trajectory.points
    spin_until(node, lambda: len(rig["seen"]) > published, 0.5)
    assert len(rig["seen"]) == published and bags(rig) == recorded


# The real walk: two segments, a speed change (issue 38). test_walk_continued.py plans the same transition in process.
SLOWER = (0.45, 0.38)
WALK = ((*SLOWER, 1), (*PAPER, 1))


def test_a_two_segment_walk_from_standing_to_standing_is_at_rest_at_both_ends_and_recorded(rig):
    node = rig["node"]
    feedback: list = []
    t0 = time.monotonic()
    _, future = send(rig, PlanWalkAction.Goal(gait_type="two_phase", segments=segments(*WALK)), feedback)
    # One solve at a time: a second walk goal is rejected, the services answer BUSY.
    second = rig["client"].send_goal_async(PlanWalkAction.Goal(gait_type="two_phase", segments=segments((*PAPER, 1))))
    assert spin_until(node, second.done, 10) and not second.result().accepted
    for srv, request in ((PlanWalk, PlanWalk.Request(gait_type="two_phase", segments=segments((*PAPER, 1)))),
                         (PlanGait, PlanGait.Request(gait_type="two_phase", speed=PAPER[0], step_length=PAPER[1]))):
        client = node.create_client(srv, f"{NS}/biped_planner/{'plan_walk' if srv is PlanWalk else 'plan_gait'}")
        assert client.wait_for_service(timeout_sec=10)
        busy = client.call_async(request)
        assert spin_until(node, busy.done, 10) and busy.result().error_code.val == PlanningErrorCode.BUSY
        node.destroy_client(client)
    wrapped = result_of(rig, future, WALK_TIMEOUT_S)
    r = wrapped.result
    print(f"\nwalk: {time.monotonic() - t0:.1f} s through the node: {r.message}")
    assert wrapped.status == STATUS_SUCCEEDED and r.success, r.message
    kinds, segs, paths = list(r.step_kinds), list(r.step_segments), list(r.step_answer_paths)
    # From standing through each segment's periodic step, a transition between them, to standing. (Standing anchors
    # at stored gaits may add a periodic state with no steps of its own and a transition at either end.)
    assert kinds[0] == "initiation" and kinds[-1] == "termination", kinds
    assert segs[0] == 0 and segs[-1] == 1 and segs == sorted(segs), segs
    periodic = [i for i, k in enumerate(kinds) if k == "periodic"]
    own = {seg: [i for i in periodic if (r.metrics[i].speed, r.metrics[i].step_length) == pytest.approx(WALK[seg][:2])]
           for seg in (0, 1)}
    assert [len(own[0]), len(own[1])] == [1, 1] and segs[own[0][0]] == 0 and segs[own[1][0]] == 1, (kinds, segs)
    assert "transition" in kinds[own[0][0]:own[1][0]], kinds  # the speed change
    assert r.answer_path == "walk" and len(paths) == len(kinds) == len(r.metrics) == len(segs)
    for kind, path in zip(kinds, paths):
        assert path in ANSWER_PATHS if kind == "periodic" else path in ("transient", "stored"), (kind, path)
    assert all(paths[i] == "transient" for i, k in enumerate(kinds) if k == "transition"), paths  # never stored
    assert [m.gait_type for m in r.metrics] == [f"two_phase/{k}" if k != "periodic" else "two_phase" for k in kinds]
    for m in r.metrics:
        names = list(m.verification_names)
        assert "max_dynamics_residual" in names and m.iterations >= 0 and m.period > 0
    assert "boundary_error" in list(r.metrics[0].verification_names)
    assert not list(r.end_state)
    # Feedback: per step, with the solver's iterations of the transition (planned, never stored; a periodic step
    # answered from the library may fall between two feedback messages).
    assert {f.kind for _, f in feedback} <= {"periodic", "initiation", "transition", "termination"}
    solving = [f for _, f in feedback if f.stage == "solving" and f.kind == "transition"]
    assert solving and max(f.iteration for f in solving) > 0

    # The trajectory: one grid, at rest at both ends, accepted by JTC with its defaults.
    traj = r.trajectory
    assert trajectory_problems(traj, JtcConfig(joints=tuple(traj.joint_names),
                                               command_interfaces=("position", "effort"))) == []
    first, last = np.asarray(traj.points[0].velocities), np.asarray(traj.points[-1].velocities)
    assert np.abs(first).max() <= FLT_EPSILON and np.abs(last).max() <= FLT_EPSILON, (first, last)
    t = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in traj.points])
    periods = [m.period for m in r.metrics]
    assert t[0] == 0.0 and abs(t[-1] - sum(periods)) < 1e-6
    # Positions continuous across the step boundaries (at most what the velocities there move them).
    q = np.array([p.positions for p in traj.points])
    v = np.array([p.velocities for p in traj.points])
    for boundary in np.cumsum(periods)[:-1]:
        i = int(np.argmin(np.abs(t - boundary)))
        assert abs(t[i] - boundary) < 1e-6, "every step boundary is on the grid"
        dt = t[i + 1] - t[i]
        step = np.abs(q[i + 1] - q[i])
        assert np.all(step <= 1.5 * np.abs(v[i:i + 2]).max(axis=0) * dt + 1e-4), (boundary, step)

    # Published once, as answered; markers with every step's footprints.
    assert spin_until(node, lambda: bool(rig["seen"]) and len(rig["seen"][-1].points) == len(traj.points), 10)
    assert spin_until(node, lambda: bool(rig["markers"]), 10)
    feet = sorted((m for m in rig["markers"][-1].markers if m.ns == "footprints"), key=lambda m: m.id)
    # Both feet side by side at the start (the first support foot among them), each later step's support foot,
    # and the last step's foot where it came down to stand.
    assert len(feet) == len(r.step_kinds) + 2, [(m.pose.position.x, m.pose.position.y) for m in feet]
    assert feet[0].pose.position.x == feet[1].pose.position.x and feet[0].pose.position.y == -feet[1].pose.position.y
    xs = [m.pose.position.x for m in feet]
    assert xs == sorted(xs) and xs[-1] > xs[-2] and xs[2] > xs[1]

    # One bag of the whole walk.
    bag = Path(r.bag_path)
    assert bag.is_dir() and (bag / "metadata.yaml").is_file() and bag.name.startswith("walk_")
    assert [p for p in bags(rig) if p.name == bag.name]
    counts: dict[str, int] = {}
    request = None
    for m in read_bag(bag):
        counts[m.topic] = counts.get(m.topic, 0) + 1
        if m.topic.endswith("walk_request"):
            request = deserialize_message(m.data, message_class(m.type_name))
    assert counts[f"{NS}/biped_planner/metrics"] == len(kinds) and counts["/joint_states"] == len(traj.points)
    assert counts[f"{NS}/biped_planner/joint_trajectory"] == 1
    assert request is not None and list(request.step_kinds) == list(r.step_kinds)
    assert [(s.speed, s.step_length, s.steps) for s in request.segments] == list(WALK)
    assert np.allclose(request.step_start_times, np.concatenate([[0.0], np.cumsum(periods)[:-1]]))


def test_a_walk_with_a_grid_tolerance_is_answered_from_stored_steps_and_recorded(rig):
    """grid_tolerance: the segment is walked at the nearest stored gait; every step is restored (no solve), the
    answer names each path, the walk is recorded (a too large tolerance: HOSTILE)."""
    goal = PlanWalkAction.Goal(gait_type="two_phase", segments=segments((0.47, 0.39, 2)), grid_tolerance=0.07)
    before = len(bags(rig))
    t0 = time.monotonic()
    _, future = send(rig, goal)
    wrapped = result_of(rig, future, 120)
    r = wrapped.result
    print(f"\nstored walk: {time.monotonic() - t0:.2f} s through the node (pieces gated on first use): {r.message}")
    assert wrapped.status == STATUS_SUCCEEDED and r.success, r.message
    assert list(r.step_kinds) == ["initiation", "periodic", "periodic", "termination"]
    assert list(r.step_answer_paths) == ["stored", "restored", "restored", "stored"]
    assert all(m.iterations == 0 for m in r.metrics)
    assert abs(r.metrics[1].speed - 0.457496) < 1e-4  # the stored gait's, not the 0.47 m/s asked
    assert len(bags(rig)) == before + 1 and r.bag_path


@pytest.mark.parametrize(("args", "text"), [
    (["--segment", "0.5119,0.4095,1", "--segment", "0.62,0.45,1", "--segment", "nan,0.45,1"],
     "segments[2].speed_m_s: is NaN"),
    (["--segment", "5,0.4095,1"], "segments[0].speed_m_s"),
    (["--segment", "0.5119,0.4095,5000"], "segments[0].steps"),
    (["--segment", "0.5119,0.4095"], "SPEED,STEP_LENGTH,STEPS"),
    ([], "at least one --segment"),
    (["--segment", "0.5119,0.4095,1", "--rate", "-1"], "--rate"),
])
def test_walk_cli_refuses_bad_input_in_one_line_before_planning(args, text, tmp_path):
    res = subprocess.run([CLI_EXE, "walk", "--gait", "two_phase", "--json", "--bag-dir", str(tmp_path / "bags"), *args],
                         capture_output=True, text=True, timeout=60)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and text in lines[0], res.stderr
    assert res.stdout == "" and not (tmp_path / "bags").exists()
