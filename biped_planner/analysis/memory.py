"""`biped-planner bench --node-memory N`: resident memory of a real node process (from /proc): started, both
gaits built, after the paper case of each gait, after the largest allowed request (three times: 50 steps at
1 kHz with the longest step period of the reachable region), then after N more ordinary plans."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ..core.config import load_planner
from ..main_job import terminate
from ..ros.node import WARM_UP_DONE

MAX_STEPS = 50
MAX_RATE_HZ = 1000.0


def _status_mb(pid: int, key: str) -> float:
    """VmRSS / VmHWM of a process (MB)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024.0
    raise KeyError(key)


def longest_period_request(gait: str) -> tuple[float, float]:
    """(speed, step length) of the longest step period inside the configured reachable region."""
    p = load_planner()
    rows = p.region(gait) or ((p.reachable_step_length_m[1], p.reachable_speed_m_s[0],
                                             p.reachable_speed_m_s[1]),)
    step, v_min, _ = max(rows, key=lambda r: r[0] / r[1])
    speed = max(v_min, step / p.reachable_step_period_s[1])
    return speed, step


def measure_node_memory(plans: int, progress=print) -> dict[str, float | str]:
    """Run the node in its own process and read its memory at each stage (see the module docstring)."""
    import rclpy
    from biped_planner_interfaces.srv import PlanGait

    exe = str(Path(sys.executable).parent / "biped_planner_node")
    tmp = Path(tempfile.mkdtemp(prefix="biped_memory_"))
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.Popen([exe, "--ros-args", "-r", "__ns:=/memory", "-p", f"bag_dir:={tmp}"],
                            stdout=open(tmp / "node.log", "w"), stderr=subprocess.STDOUT, env=env)  # noqa: SIM115
    out: dict[str, float | str] = {}
    rclpy.init()
    node = rclpy.create_node("biped_planner_memory")
    try:
        client = node.create_client(PlanGait, "/memory/biped_planner/plan_gait")
        if not client.wait_for_service(timeout_sec=60.0):
            raise RuntimeError("the node's service did not come up")
        out["started_mb"] = _status_mb(proc.pid, "VmRSS")
        t0 = time.monotonic()
        while WARM_UP_DONE not in (tmp / "node.log").read_text() and time.monotonic() - t0 < 300:
            time.sleep(0.5)
        out["both_gaits_built_mb"] = _status_mb(proc.pid, "VmRSS")
        progress(f"both gaits built: {out['both_gaits_built_mb']:.0f} MB")

        def call(request: PlanGait.Request) -> PlanGait.Response:
            future = client.call_async(request)
            rclpy.spin_until_future_complete(node, future, timeout_sec=900.0)
            return future.result()

        p = load_planner()
        for gait in ("two_phase", "three_phase"):
            r = call(PlanGait.Request(gait_type=gait, speed=p.paper_speed_m_s, step_length=p.paper_step_length_m))
            out[f"after_paper_{gait}_mb"] = _status_mb(proc.pid, "VmRSS")
            progress(f"paper case {gait}: {r.success} ({r.message[:60]}), {out[f'after_paper_{gait}_mb']:.0f} MB")
        speed, step = longest_period_request("two_phase")
        out["largest_request"] = f"two_phase {speed:.3f} m/s x {step:.3f} m, {MAX_STEPS} steps at {MAX_RATE_HZ:g} Hz"
        for k in range(3):
            r = call(PlanGait.Request(gait_type="two_phase", speed=speed, step_length=step, num_steps=MAX_STEPS,
                                      sample_rate=MAX_RATE_HZ))
            out[f"largest_{k}_points"] = float(len(r.trajectory.points))
            out[f"largest_{k}_success"] = str(r.success)
            out[f"largest_{k}_mb"] = _status_mb(proc.pid, "VmRSS")
            progress(f"largest #{k}: {r.success}, {len(r.trajectory.points)} points, {out[f'largest_{k}_mb']:.0f} MB")
        out["peak_after_largest_mb"] = _status_mb(proc.pid, "VmHWM")
        for k in range(plans):
            gait = ("two_phase", "three_phase")[k % 2]
            call(PlanGait.Request(gait_type=gait, speed=p.paper_speed_m_s * (1 + 0.02 * (k % 5)),
                                  step_length=p.paper_step_length_m))
        out[f"after_{plans}_more_plans_mb"] = _status_mb(proc.pid, "VmRSS")
        out["peak_mb"] = _status_mb(proc.pid, "VmHWM")
        return out
    finally:
        node.destroy_node()
        rclpy.shutdown()
        terminate(proc)
