"""The command line's failures (issue 38): a refused `plan` answers one JSON object and exit 2, `call` without a server
exits 3 after --wait (not --timeout), `call` to a server that never answers cancels and exits 4 after --timeout, and
`replay` of a missing, an empty or a damaged bag says so in one line and exits 2. No solve: every refusal here comes
before one."""

from __future__ import annotations

import json
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.ros_helpers import CLI_EXE, isolated_ros_env

REPO = Path(__file__).resolve().parents[1]
PLAN = ["plan", "--gait", "two_phase", "--step-length", "0.4"]


def run_cli(*argv: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([CLI_EXE, *argv], env=isolated_ros_env(), capture_output=True, text=True, timeout=timeout)


# --- plan ------------------------------------------------------------------------------------------------------
def test_an_unreachable_plan_is_one_json_object_and_exit_2():
    """Through the real entry point: 5 m/s is outside the measured region; the JSON says so, why, and nothing else."""
    res = run_cli(*PLAN, "--speed", "5", "--json")
    assert res.returncode == 2, res.stderr
    lines = res.stdout.splitlines()
    assert len(lines) == 1, res.stdout
    out = json.loads(lines[0])
    assert out["success"] is False and out["error"] == "unreachable" and out["gait"] == "two_phase"
    assert out["message"].startswith("speed_m_s: 5 m/s is outside"), out["message"]
    assert "Traceback" not in res.stderr


@pytest.mark.parametrize(("argv", "field"), [
    (["--speed", "nan"], "speed_m_s"),
    (["--speed", "0.5", "--weight", "1.5"], "weight"),
    (["--speed", "-0.5"], "speed_m_s"),
    (["--speed", "0.5", "--clearance", "inf"], "clearance"),
])
def test_an_invalid_plan_is_one_json_object_naming_the_field_and_exit_2(capsys, argv, field):
    from biped_planner.cli import main

    assert main([*PLAN, *argv, "--json"]) == 2
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert len(lines) == 1, captured.out
    out = json.loads(lines[0])
    assert out["success"] is False and out["error"] == "invalid_request", out
    assert out["message"].startswith(field), out


def test_an_invalid_plan_without_json_is_one_line_on_stderr_and_exit_2(capsys):
    from biped_planner.cli import main

    assert main([*PLAN, "--speed", "0.5", "--weight", "1.5"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.splitlines() == ["error (invalid_request): weight: must lie in [0, 1], got 1.5"]


# --- call ------------------------------------------------------------------------------------------------------
CALL = ["call", "--gait", "two_phase", "--speed", "0.5", "--step-length", "0.4"]


@pytest.mark.ros
def test_call_without_a_server_exits_3_after_its_wait_not_its_timeout():
    pytest.importorskip("rclpy")
    t0 = time.monotonic()
    res = run_cli(*CALL, "--wait", "1", "--timeout", "600", "--action", "/nobody/plan_gait", timeout=60)
    elapsed = time.monotonic() - t0
    assert res.returncode == 3, (res.returncode, res.stderr)
    assert res.stderr.strip().splitlines()[-1] == "error: action /nobody/plan_gait not available after 1 s"
    assert elapsed < 30.0, elapsed  # start-up (rclpy) + the 1 s wait; the 600 s answer timeout plays no part
    assert res.stdout == ""


def serve_main(argv: list[str]) -> int:
    """An action server for PlanGait that accepts every goal and never answers; a cancel ends the goal. Prints
    "ready", then one line "cancelled" per goal cancelled."""
    import threading

    import rclpy
    from biped_planner_interfaces.action import PlanGait
    from rclpy.action import ActionServer, CancelResponse
    from rclpy.executors import MultiThreadedExecutor

    rclpy.init()
    node = rclpy.create_node("silent_plan_server")

    def execute(goal_handle):
        while not goal_handle.is_cancel_requested:
            time.sleep(0.02)
        goal_handle.canceled()
        print("cancelled", flush=True)
        return PlanGait.Result()

    ActionServer(node, PlanGait, argv[0], execute_callback=execute,
                 cancel_callback=lambda _request: CancelResponse.ACCEPT)
    executor = MultiThreadedExecutor(num_threads=2)
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    print("ready", flush=True)
    sys.stdin.read()  # until the test closes our stdin
    return 0


def read_line(proc: subprocess.Popen, timeout: float) -> str:
    """The process's next line on stdout, "" if none comes within timeout s."""
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    return proc.stdout.readline().strip() if ready else ""


@pytest.mark.ros
def test_call_to_a_server_that_never_answers_cancels_and_exits_4_after_its_timeout():
    pytest.importorskip("rclpy")
    action = "/silent/plan_gait"
    server = subprocess.Popen([sys.executable, "-m", "tests.test_cli_failures", "serve", action], cwd=REPO,
                              env=isolated_ros_env(), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        assert read_line(server, 30.0) == "ready", server.stderr.read() if server.poll() is not None else ""
        t0 = time.monotonic()
        res = run_cli(*CALL, "--wait", "20", "--timeout", "2", "--action", action, "--json", timeout=60)
        elapsed = time.monotonic() - t0
        assert res.returncode == 4, (res.returncode, res.stderr)
        assert "error: no answer within 2 s; cancelling" in res.stderr
        assert 2.0 <= elapsed < 45.0, elapsed  # the 2 s timeout, not the 20 s wait: start-up, discovery, the cancel
        assert read_line(server, 10.0) == "cancelled"  # the goal was cancelled, not left running
    finally:
        server.stdin.close()
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()


# --- replay ----------------------------------------------------------------------------------------------------
def _replay_error(capsys, path: Path) -> list[str]:
    pytest.importorskip("rclpy")
    from biped_planner.cli import main

    assert main(["replay", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    return captured.err.splitlines()


def _names_the_folder(lines: list[str], path: Path) -> None:
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"error: {path}: ") and ("not a bag" in lines[0] or "no such" in lines[0]), lines


def test_replay_of_a_missing_bag_folder_is_one_line_and_exit_2(capsys, tmp_path):
    missing = tmp_path / "no_such_bag"
    _names_the_folder(_replay_error(capsys, missing), missing)  # today: "not a bag (no .mcap file)"


def test_replay_of_an_empty_folder_is_one_line_and_exit_2(capsys, tmp_path):
    _names_the_folder(_replay_error(capsys, tmp_path), tmp_path)


def test_replay_of_a_bag_without_messages_is_one_line_and_exit_2(capsys, tmp_path):
    from biped_planner.bags.rosbag import TopicSpec, write_bag
    from biped_planner.bags.streams import STREAM_SPEC

    bag = write_bag(tmp_path, "empty", [TopicSpec("/joint_states", "sensor_msgs/msg/JointState", STREAM_SPEC)], [])
    assert _replay_error(capsys, bag) == [f"error: {bag}: no messages"]


def test_replay_of_a_damaged_bag_is_one_line_and_exit_2(capsys, tmp_path):
    (tmp_path / "broken.mcap").write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 20)
    lines = _replay_error(capsys, tmp_path)
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"error: {tmp_path / 'broken.mcap'}: damaged or truncated bag"), lines


if __name__ == "__main__":
    if sys.argv[1:2] != ["serve"] or len(sys.argv) != 3:
        sys.exit("usage: python -m tests.test_cli_failures serve ACTION")
    code = serve_main(sys.argv[2:])
    sys.stdout.flush()
    import os

    os._exit(code)  # no Fast DDS static teardown (as the node and tests.test_replay do)
