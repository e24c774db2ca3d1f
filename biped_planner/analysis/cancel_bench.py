"""How fast the node answers a cancelled PlanGait goal, against README's "Cancel answers CANCELLED within 200 ms":
`biped-planner bench --cancel N`. The node runs in its own process (as a caller meets it); each goal is cancelled at a
random moment of its solve (after its first "solving" feedback), and the figure is what the caller sees: from
sending the cancel request to receiving the goal's result, over DDS loopback. Printed as JSON; nothing is asserted.
"""

from __future__ import annotations

import os
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CANCEL_TARGET_MS = 200.0  # README, Interfaces: "Cancel answers CANCELLED within 200 ms"
STATUS_CANCELED = 5  # action_msgs/GoalStatus


def _spin(node, predicate, timeout_s: float) -> bool:
    import rclpy

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        rclpy.spin_once(node, timeout_sec=0.002)
    return predicate()


def cancel_trials(node, action_name: str, goals: int, gait: str = "three_phase", seed: int = 0,
                  delay_s: tuple[float, float] = (0.0, 1.0), progress=print) -> list[dict]:
    """Send `goals` goals to a PlanGait action server one after the other, cancel each a random delay (uniform in
    delay_s) after its first "solving" feedback; one row per goal (status "finished" when the solve ended first)."""
    from biped_planner_interfaces.action import PlanGait as PlanGaitAction
    from rclpy.action import ActionClient

    from ..core.config import load_planner

    params = load_planner()
    rng = random.Random(seed)
    client = ActionClient(node, PlanGaitAction, action_name)
    if not client.wait_for_server(timeout_sec=60.0):
        raise RuntimeError(f"no action server on {action_name}")
    rows = []
    try:
        for k in range(goals):
            delay = rng.uniform(*delay_s)
            goal = PlanGaitAction.Goal(gait_type=gait, speed=params.paper_speed_m_s,
                                       step_length=params.paper_step_length_m, num_steps=1,
                                       use_weight=True, weight=round(rng.uniform(0.2, 0.8), 3))
            row = _cancel_one(node, client, goal, delay)
            rows.append({"goal": k, **row})
            progress(f"goal {k}: {row['status']}"
                     + (f" {row['latency_ms']:.0f} ms after the cancel" if "latency_ms" in row else "")
                     + f" ({delay * 1e3:.0f} ms into the solve): {row.get('message', '')[:80]}")
    finally:
        client.destroy()
    return rows


def _cancel_one(node, client, goal, delay: float) -> dict:
    """One goal, cancelled `delay` s after its first "solving" feedback: its row."""
    stages: list[str] = []
    deadline = time.monotonic() + 30.0
    while True:  # a goal cancelled just before may hold the solve lock for a moment: rejected, sent again
        sent = client.send_goal_async(goal, feedback_callback=lambda m: stages.append(m.feedback.stage))
        if not _spin(node, sent.done, 10.0):
            raise RuntimeError("the goal was not answered")
        handle = sent.result()
        if handle.accepted or time.monotonic() > deadline:
            break
        _spin(node, lambda: False, 0.05)
    if not handle.accepted:
        raise RuntimeError("the node stayed busy")
    result = handle.get_result_async()
    if not _spin(node, lambda: "solving" in stages or result.done(), 300.0):
        raise RuntimeError("no solving feedback in 300 s")
    _spin(node, result.done, delay)
    if result.done():
        return {"delay_s": delay, "status": "finished"}
    t0 = time.monotonic()
    cancel = handle.cancel_goal_async()
    _spin(node, result.done, 10.0)
    t_result = time.monotonic()
    _spin(node, cancel.done, 2.0)
    wrapped = result.result() if result.done() else None
    message = wrapped.result.message if wrapped is not None else "no result in 10 s"
    row = {"delay_s": delay, "latency_ms": (t_result - t0) * 1e3,
           "status": "cancelled" if wrapped is not None and wrapped.status == STATUS_CANCELED else "other",
           "error_code": wrapped.result.error_code.val if wrapped is not None else -1,
           "points": len(wrapped.result.trajectory.points) if wrapped is not None else 0, "message": message}
    if "cancelled after " in message and " iterations" in message:
        row["iterations_run"] = int(message.split("cancelled after ")[1].split(" iterations")[0])
    return row


def summarize(rows: list[dict]) -> dict:
    """The latency figures (ms) of the cancelled goals, against CANCEL_TARGET_MS."""
    ms = sorted(r["latency_ms"] for r in rows if r["status"] == "cancelled")
    out = {"goals": len(rows), "cancelled": len(ms), "finished_first": sum(r["status"] == "finished" for r in rows),
           "other": sum(r["status"] == "other" for r in rows), "target_ms": CANCEL_TARGET_MS}
    if ms:
        out.update({"min_ms": ms[0], "median_ms": statistics.median(ms),
                    "p95_ms": ms[min(len(ms) - 1, max(0, round(0.95 * len(ms)) - 1))], "max_ms": ms[-1],
                    "within_target": sum(m <= CANCEL_TARGET_MS for m in ms)})
    return out


def measure_node_cancel(goals: int, gait: str = "three_phase", seed: int = 0, progress=print) -> dict:
    """Start biped_planner_node in its own process (no library: cold solves, long enough to cancel; no bags, no
    warm-up), run cancel_trials against it, stop it; the summary with the rows and the machine's load."""
    import rclpy

    exe = str(Path(sys.executable).parent / "biped_planner_node")
    tmp = Path(tempfile.mkdtemp(prefix="biped_cancel_"))
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    with open(tmp / "node.log", "w") as log:
        proc = subprocess.Popen([exe, "--ros-args", "-r", "__ns:=/cancel_bench", "-p", f"bag_dir:={tmp}",
                                 "-p", "library_dir:=none", "-p", "warm_up:=false", "-p", "record_bags:=false"],
                                stdout=log, stderr=subprocess.STDOUT, env=env)
    rclpy.init()
    node = rclpy.create_node("biped_planner_cancel_bench")
    try:
        load = os.getloadavg()
        rows = cancel_trials(node, "/cancel_bench/biped_planner/plan_gait", goals, gait, seed, progress=progress)
        return {**summarize(rows), "gait": gait, "cores": os.cpu_count(),
                "load_average_before": [round(x, 2) for x in load], "rows": rows}
    finally:
        node.destroy_node()
        rclpy.shutdown()
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
