"""What the node adds to a solve: service round trip minus IPOPT's solve time (node in this process,
client over DDS loopback). Printed by `biped-planner bench --node-latency N`."""

from __future__ import annotations

import statistics
import threading
import time

import rclpy
from biped_planner_interfaces.srv import PlanGait
from rclpy.executors import MultiThreadedExecutor

from ..config import load_planner
from ..ros.node import PlannerNode


def measure_node_overhead(calls: int = 5, gait: str = "two_phase", record_bags: bool = True,
                          bag_dir: str = "/tmp/biped_planner_latency_bags") -> dict:
    params = load_planner()
    rclpy.init()
    node = PlannerNode(parameter_overrides=[
        rclpy.parameter.Parameter("warm_up", value=False), rclpy.parameter.Parameter("bag_dir", value=bag_dir),
        rclpy.parameter.Parameter("record_bags", value=record_bags)])
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    client_node = rclpy.create_node("latency_client")
    client = client_node.create_client(PlanGait, "/biped_planner/plan_gait")
    try:
        assert client.wait_for_service(timeout_sec=10)
        node.planner.warm_up((gait,))
        overheads, ipopt, rounds = [], [], []
        for _ in range(calls):
            t0 = time.perf_counter()
            future = client.call_async(PlanGait.Request(gait_type=gait, speed=params.paper_speed_m_s,
                                                        step_length=params.paper_step_length_m))
            rclpy.spin_until_future_complete(client_node, future, timeout_sec=300)
            rt = time.perf_counter() - t0
            r = future.result()
            assert r.success, r.message
            rounds.append(rt)
            ipopt.append(r.metrics.solve_time)
            overheads.append(rt - r.metrics.solve_time)
        # The core's own share (initial guess, verification, metrics): plan() wall time minus IPOPT's.
        from ..request import PlanRequest

        core = []
        for _ in range(calls):
            t0 = time.perf_counter()
            plan = node.planner.plan(PlanRequest(gait, params.paper_speed_m_s, params.paper_step_length_m))
            core.append(time.perf_counter() - t0 - plan.solver.solve_time_s)
        node_only = [o - statistics.median(core) for o in overheads]
        return {"gait": gait, "calls": calls, "record_bags": record_bags,
                "core_overhead_median_ms": 1e3 * statistics.median(core),
                "node_only_median_ms": 1e3 * statistics.median(node_only),
                "round_trip_median_s": statistics.median(rounds), "ipopt_median_s": statistics.median(ipopt),
                "overhead_median_ms": 1e3 * statistics.median(overheads), "overhead_max_ms": 1e3 * max(overheads)}
    finally:
        client_node.destroy_node()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown()
