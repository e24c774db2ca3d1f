"""The main job (`scripts/main.sh`; like cli.py it composes every part: ros, sim, core): start the real node,
plan both gaits of the paper case through its service, record bags, re-simulate them, print the two gaits side
by side. `python -m biped_planner.main_job [--bag-dir DIR]` (or `biped-planner-main`)."""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

import rclpy
from biped_planner_interfaces.srv import PlanGait

from .core.config import load_planner
from .core.summary import format_table

# GaitMetrics field -> key of the core's summary (the table's rows).
METRIC_KEYS = {
    "gait_type": "gait", "solver_status": "status", "iterations": "iterations", "solve_time": "solve_time_s",
    "build_time": "build_time_s", "t_dsp1": "t_dsp1_s", "transition_margin": "transition_margin_m",
    "min_margin": "min_margin_m", "energy": "energy_j", "torque_squared": "torque_squared",
    "cost_of_transport": "cost_of_transport", "peak_torque": "peak_torque_n_m",
    "hip_height_min": "hip_height_min_m", "hip_height_max": "hip_height_max_m",
    "max_dynamics_residual": "max_dynamics_residual", "max_constraint_violation": "max_constraint_violation",
    "max_path_violation_between_points": "max_path_violation_between_points",
    "max_contact_drift": "max_contact_drift_m", "periodicity_error": "periodicity_error",
}


def summary_from_metrics(msg) -> dict:
    """The core summary's keys from a GaitMetrics message (the mesh and every verification figure too)."""
    out = {key: getattr(msg, field) for field, key in METRIC_KEYS.items()}
    out.update(zip(msg.verification_names, (float(v) for v in msg.verification_values)))
    out["intervals_per_phase"] = [int(n) for n in msg.intervals_per_phase]
    return out


def simulation_line(gait: str, bag: Path, kp: float) -> str:
    """The node's recorded trajectory re-simulated in MuJoCo (joint PD + feed-forward): one line."""
    try:
        from .sim.reference import from_bag
        from .sim.runner import SimConfig, simulate_reference
    except ImportError as exc:  # mujoco missing
        return f"{gait}: not simulated ({exc})"
    ref = from_bag(bag)
    run = simulate_reference(ref, SimConfig(kp_n_m_rad=kp, num_steps=ref.num_steps))
    return (f"{gait}: walked {run.steps_walked} of {ref.num_steps} steps in simulation (MuJoCo, kp {kp:g} N m/rad; "
            f"{'completed' if not run.fell else 'stopped: ' + run.stop_reason + f' at {run.t_stop_s:.2f} s'})")


def walk_from_standing(node, params, args: argparse.Namespace) -> int:
    """A walk through the node's ~/plan_walk: standing -> walk_steps at the paper case -> standing (three-phase),
    then simulated from standing still with its last posture held 2 s."""
    from biped_planner_interfaces.msg import WalkSegment
    from biped_planner_interfaces.srv import PlanWalk

    client = node.create_client(PlanWalk, "/biped_planner/plan_walk")
    segment = WalkSegment(speed=params.paper_speed_m_s, step_length=params.paper_step_length_m, steps=args.walk_steps)
    future = client.call_async(PlanWalk.Request(gait_type="three_phase", segments=[segment]))
    t0 = time.monotonic()
    print(f"walk: standing -> {args.walk_steps} steps at the paper case -> standing (three-phase) ...", flush=True)
    while not future.done():
        rclpy.spin_once(node, timeout_sec=0.5)
        if time.monotonic() - t0 > args.timeout:
            print(f"error: the walk did not answer in {args.timeout:.0f} s", file=sys.stderr)
            return 1
    r = future.result()
    if not r.success:
        print(f"error: walk failed (code {r.error_code.val}): {r.message}", file=sys.stderr)
        return 1
    print(f"walk: {len(r.step_kinds)} steps ({', '.join(r.step_kinds)}) planned in {time.monotonic() - t0:.1f} s; "
          f"bag: {r.bag_path}")
    try:
        from .sim.reference import from_walk_bag
        from .sim.runner import SimConfig
        from .sim.walking import simulate_walk
    except ImportError as exc:  # mujoco missing
        print(f"walk: not simulated ({exc})")
        return 0
    result, _ = simulate_walk(from_walk_bag(Path(r.bag_path)), SimConfig(kp_n_m_rad=args.sim_kp))
    print(f"walk: in simulation (MuJoCo, kp {args.sim_kp:g} N m/rad, from standing still): "
          f"{'walked it' if result.walked else 'fell: ' + result.stop_reason}, "
          f"{'stood 2 s at the end' if result.stood else 'did not stand still at the end'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--bag-dir", default="bags")
    parser.add_argument("--timeout", type=float, default=900.0, help="s per plan")
    parser.add_argument("--sim-steps", type=int, default=10, help="steps per plan, re-simulated in MuJoCo (0: no)")
    parser.add_argument("--walk-steps", type=int, default=2,
                        help="then a walk from standing with this many periodic steps (0: no walk)")
    parser.add_argument("--sim-kp", type=float, default=800.0,
                        help="joint PD gain of the simulation (N m/rad; docs/robustness.md: below ~800 joint PD "
                             "alone does not hold every plan)")
    args = parser.parse_args(argv)
    params = load_planner()
    exe = shutil.which("biped_planner_node", path=str(Path(sys.executable).parent)) or "biped_planner_node"
    bag_dir = Path(args.bag_dir).resolve()
    print(f"starting {exe} (bags -> {bag_dir})", flush=True)
    node_proc = subprocess.Popen([exe, "--ros-args", "-p", f"bag_dir:={bag_dir}"])
    rclpy.init()
    node = rclpy.create_node("biped_planner_main_job")
    try:
        client = node.create_client(PlanGait, "/biped_planner/plan_gait")
        if not client.wait_for_service(timeout_sec=60.0):
            print("error: the node's service did not come up", file=sys.stderr)
            return 1
        summaries, bags = [], []
        for gait in ("two_phase", "three_phase"):
            request = PlanGait.Request(gait_type=gait, speed=params.paper_speed_m_s,
                                       step_length=params.paper_step_length_m, num_steps=max(args.sim_steps, 1))
            future = client.call_async(request)
            t0, shown = time.monotonic(), 0.0
            tty = sys.stdout.isatty()
            while not future.done():
                rclpy.spin_once(node, timeout_sec=0.5)
                elapsed = time.monotonic() - t0
                if tty:
                    print(f"\r{gait}: planning ... {elapsed:6.1f} s", end="", flush=True)
                elif elapsed - shown >= 5.0:
                    shown = elapsed
                    print(f"{gait}: planning ... {elapsed:6.1f} s", flush=True)
                if time.monotonic() - t0 > args.timeout:
                    print(f"\nerror: {gait} did not answer in {args.timeout:.0f} s", file=sys.stderr)
                    return 1
            response = future.result()
            text = response.message if response.message.startswith(f"{gait}:") else f"{gait}: {response.message}"
            print(f"\r{text}" if tty else text)
            if not response.success:
                print(f"error: {gait} failed (code {response.error_code.val}): {response.message}", file=sys.stderr)
                return 1
            summaries.append(summary_from_metrics(response.metrics))
            bags.append(response.bag_path)
        print()
        print(f"paper case: step length {params.paper_step_length_m} m, speed {params.paper_speed_m_s} m/s")
        print(format_table(summaries))
        print()
        for b in bags:
            print(f"bag: {b}")
        if args.sim_steps > 0:
            print()
            for gait, b in zip(("two_phase", "three_phase"), bags):
                print(simulation_line(gait, Path(b), args.sim_kp), flush=True)
        if args.walk_steps > 0:
            print()
            return walk_from_standing(node, params, args)
        return 0
    finally:
        node.destroy_node()
        rclpy.shutdown()
        terminate(node_proc)


def terminate(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """SIGTERM a child process; SIGKILL it if it has not exited after timeout_s."""
    proc.terminate()
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()


if __name__ == "__main__":
    sys.exit(main())
