"""SIGINT / SIGTERM end the node within 2 s with exit code 0 in every state: idle, solving (the caller is
answered CANCELLED), recording (the bag completes or no final bag appears). The node is started as a
background job of a shell that has exited (SIGINT/SIGQUIT inherited as ignored, parent gone); this test
process is made a child subreaper so that it can still collect the orphan's exit code."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from tests.ros_helpers import NODE_EXE, fast_planner_yaml, isolated_ros_env, spin_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]
rclpy = pytest.importorskip("rclpy")
from biped_planner_interfaces.action import PlanGait as PlanGaitAction  # noqa: E402
from biped_planner_interfaces.msg import PlanningErrorCode  # noqa: E402
from biped_planner_interfaces.srv import PlanGait  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402

PAPER = {"speed": 0.5119, "step_length": 0.4095}
LIMIT_S = 2.0
PR_SET_CHILD_SUBREAPER = 36


@pytest.fixture(scope="module")
def ros(tmp_path_factory):
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    assert libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    isolated_ros_env()
    rclpy.init()
    node = rclpy.create_node("test_shutdown")
    yield {"node": node, "yaml": fast_planner_yaml(tmp_path_factory.mktemp("shutdown_cfg"))}
    node.destroy_node()
    rclpy.shutdown()


def start_background(tmp: Path, name: str, yaml: Path, env: dict | None = None) -> tuple[int, Path, str]:
    """`node &` in a shell that exits at once: returns the orphan's pid, its log, its namespace."""
    ns = f"/{name}"
    log = tmp / f"{name}.log"
    bags = tmp / f"{name}_bags"
    # No library: every request is a solve for a signal to land in (from the library the paper case is predicted
    # with no solve at all).
    cmd = (f"'{NODE_EXE}' --ros-args -r __ns:={ns} -p bag_dir:={bags} -p warm_up:=false -p library_dir:=none "
           f"-p planner_yaml:={yaml} > '{log}' 2>&1 & echo $!")
    out = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=10,
                         env={**isolated_ros_env(), **(env or {})})
    return int(out.stdout.strip()), log, ns


def signal_and_wait(pid: int, signum: int) -> tuple[float, int]:
    """Send signum; (seconds until the process exited, its exit code)."""
    t0 = time.monotonic()
    os.kill(pid, signum)
    return _reap(pid, t0)


def wait_ready(node, ns: str, log: Path) -> ActionClient:
    client = ActionClient(node, PlanGaitAction, f"{ns}/biped_planner/plan_gait")
    assert client.wait_for_server(timeout_sec=30), log.read_text()
    return client


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_idle_node_stops_promptly(ros, tmp_path, signum):
    pid, log, ns = start_background(tmp_path, f"idle_{signum}", ros["yaml"])
    wait_ready(ros["node"], ns, log)
    elapsed, code = signal_and_wait(pid, signum)
    print(f"\nidle, signal {signum}: exit {code} after {elapsed * 1e3:.0f} ms")
    assert code == 0, log.read_text()
    assert elapsed < LIMIT_S


def test_sigint_while_solving_cancels_and_answers_the_caller(ros, tmp_path):
    node = ros["node"]
    pid, log, ns = start_background(tmp_path, "solving", ros["yaml"])
    client = wait_ready(node, ns, log)
    feedback = []
    sent = client.send_goal_async(PlanGaitAction.Goal(gait_type="three_phase", num_steps=2, **PAPER),
                                  feedback_callback=lambda m: feedback.append(m.feedback))
    assert spin_until(node, sent.done, 10) and sent.result().accepted
    result = sent.result().get_result_async()
    assert spin_until(node, lambda: any(f.stage == "solving" for f in feedback), 60), log.read_text()
    t0 = time.monotonic()
    os.kill(pid, signal.SIGINT)
    assert spin_until(node, result.done, LIMIT_S), "the caller was not answered"
    answered = time.monotonic() - t0
    elapsed, code = _reap(pid, t0)
    r = result.result().result
    print(f"\nsolving, SIGINT: caller answered after {answered * 1e3:.0f} ms ({r.message}); exit {code} after "
          f"{elapsed * 1e3:.0f} ms")
    assert r.error_code.val == PlanningErrorCode.CANCELLED and not r.success
    assert not r.trajectory.points and r.bag_path == ""
    assert code == 0 and elapsed < LIMIT_S, log.read_text()
    assert not (tmp_path / "solving_bags").exists() or not any((tmp_path / "solving_bags").iterdir())


def _reap(pid: int, t0: float) -> tuple[float, int]:
    """Wait for an already signalled process; (seconds since t0, exit code)."""
    while time.monotonic() - t0 < 10.0:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return time.monotonic() - t0, os.waitstatus_to_exitcode(status)
        time.sleep(0.005)
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    pytest.fail(f"node {pid} did not exit")


def test_sigterm_while_a_service_call_solves_answers_it(ros, tmp_path):
    node = ros["node"]
    # 16 intervals per phase: the solve lasts seconds, so the signal lands inside it on any machine.
    pid, log, ns = start_background(tmp_path, "service", fast_planner_yaml(tmp_path, intervals_per_phase=16))
    wait_ready(node, ns, log)
    client = node.create_client(PlanGait, f"{ns}/biped_planner/plan_gait")
    assert client.wait_for_service(timeout_sec=10)
    future = None
    for _ in range(6):  # a request sent before the server matched this new client is lost by DDS: send again
        # (once, late in a full suite run, three sends 5 s apart were all lost)
        future = client.call_async(PlanGait.Request(gait_type="three_phase", num_steps=2, **PAPER))
        if spin_until(node, lambda: "planning three_phase" in log.read_text(), 8.0):
            break
    assert "planning three_phase" in log.read_text(), log.read_text()
    spin_until(node, lambda: False, 0.5)  # inside the NLP build or the solve
    assert "three_phase:" not in log.read_text(), "the plan ended before the signal: " + log.read_text()
    t0 = time.monotonic()
    os.kill(pid, signal.SIGTERM)
    assert spin_until(node, future.done, LIMIT_S), "the caller was not answered"
    elapsed, code = _reap(pid, t0)
    r = future.result()
    print(f"\nsolving (service), SIGTERM: answered {r.error_code.val} ({r.message}); exit {code} after "
          f"{elapsed * 1e3:.0f} ms")
    assert r.error_code.val == PlanningErrorCode.CANCELLED
    assert code == 0 and elapsed < LIMIT_S, log.read_text()
    node.destroy_client(client)


def test_sigterm_while_recording_leaves_no_final_partial_bag(ros, tmp_path):
    node = ros["node"]
    # 20 ms per message written: a 2-step plan at 100 Hz takes several seconds to record.
    pid, log, ns = start_background(tmp_path, "recording", ros["yaml"],
                                    env={"BIPED_PLANNER_TEST_BAG_WRITE_DELAY_S": "0.02"})
    client = wait_ready(node, ns, log)
    bags = tmp_path / "recording_bags"
    sent = client.send_goal_async(PlanGaitAction.Goal(gait_type="two_phase", num_steps=2, **PAPER))
    assert spin_until(node, sent.done, 10) and sent.result().accepted
    result = sent.result().get_result_async()
    assert spin_until(node, lambda: bags.is_dir() and any(p.name.startswith(".partial-") for p in bags.iterdir()),
                      60), log.read_text()
    t0 = time.monotonic()
    os.kill(pid, signal.SIGTERM)
    assert spin_until(node, result.done, LIMIT_S), "the caller was not answered"
    elapsed, code = _reap(pid, t0)
    r = result.result().result
    left = sorted(p.name for p in bags.iterdir())
    print(f"\nrecording, SIGTERM: answered {r.error_code.val} ({r.message}); exit {code} after {elapsed * 1e3:.0f} ms; "
          f"bag folder: {left}")
    assert code == 0 and elapsed < LIMIT_S, log.read_text()
    finals = [n for n in left if not n.startswith(".partial-")]
    if r.success:  # the bag completed within the grace period: then it is whole and final
        assert finals == [Path(r.bag_path).name]
    else:
        assert r.error_code.val == PlanningErrorCode.RECORDING_FAILED and finals == []
