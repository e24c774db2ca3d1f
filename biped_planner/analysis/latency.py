"""What the node adds to a solve: service round trip minus IPOPT's solve time (node in this process,
client over DDS loopback). Printed by `biped-planner bench --node-latency N`."""

from __future__ import annotations

import statistics
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import rclpy
from biped_planner_interfaces.srv import PlanGait
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node

from ..core.answer import ANSWER_PATHS as SOURCES
from ..core.config import load_planner
from ..ros.node import PlannerNode


@contextmanager
def served_node(parameters: dict[str, object], client_name: str) -> Iterator[tuple[PlannerNode, Node]]:
    """A planning node spinning in this process (ROS parameters `parameters`) and a client node; both destroyed
    and rclpy shut down at the end."""
    rclpy.init()
    node = PlannerNode(parameter_overrides=[rclpy.parameter.Parameter(k, value=v) for k, v in parameters.items()])
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    client_node = rclpy.create_node(client_name)
    try:
        yield node, client_node
    finally:
        client_node.destroy_node()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown()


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
        from ..core.request import PlanRequest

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


def _shown_path(path: Path) -> str:
    """A path relative to the working directory when it lies below it (reports carry no machine's paths)."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def measure_node_library(requests_per_gait: int = 20, library_dir: str = "default", gaits=("two_phase", "three_phase"),
                         seed: int = 0, record_bags: bool = False, profile: str = "", progress=print) -> dict:
    """The node's round trip with its gait library: random reachable requests (seeded, the whole region) and
    requests on grid points, through the service; median, sources (restored / library start / cold), and
    per request the wall time. The NLPs the node builds at start-up are built first (not timed).
    profile: the requests' constraint profile ("": the node's default)."""
    from ..core.request import PlanRequest, random_requests

    params = load_planner()
    profile = profile or params.default_profile
    lo_v, hi_v = params.reachable_speed_m_s
    lo_s, hi_s = params.reachable_step_length_m
    rclpy.init()
    node = PlannerNode(parameter_overrides=[
        rclpy.parameter.Parameter("warm_up", value=False), rclpy.parameter.Parameter("record_bags", value=record_bags),
        rclpy.parameter.Parameter("library_dir", value=library_dir),
        rclpy.parameter.Parameter("bag_dir", value="/tmp/biped_planner_latency_bags")])
    if node.library is None:
        raise RuntimeError(f"no usable gait library at {library_dir!r} (see the node's log)")
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    client_node = rclpy.create_node("library_latency_client")
    client = client_node.create_client(PlanGait, "/biped_planner/plan_gait")

    def call(r: PlanRequest) -> tuple[float, PlanGait.Response]:
        t0 = time.perf_counter()
        future = client.call_async(PlanGait.Request(gait_type=r.gait_type, speed=r.speed_m_s,
                                                    step_length=r.step_length_m, num_steps=1, profile=profile))
        rclpy.spin_until_future_complete(client_node, future, timeout_sec=600)
        return time.perf_counter() - t0, future.result()

    try:
        assert client.wait_for_service(timeout_sec=10)
        out = {"library": _shown_path(node.library.path), "entries": len(node.library), "profile": profile,
               "gaits": {}}
        for gait in gaits:
            if gait == gaits[0]:  # what the node does at start-up: first meshes and the library's common meshes
                t0 = time.perf_counter()
                node.warm_up()
                progress(f"NLPs built as at the node's start-up: {time.perf_counter() - t0:.1f} s")
            rows = []
            draw = params.with_overrides(default_profile=profile)  # inside that profile's region
            for r in random_requests(draw, gait, requests_per_gait, (lo_v, hi_v), (lo_s, hi_s), seed):
                wall, resp = call(r)
                source = resp.answer_path
                rows.append({"speed_m_s": r.speed_m_s, "step_length_m": r.step_length_m, "success": resp.success,
                             "round_trip_s": wall, "source": source, "ipopt_s": resp.metrics.solve_time,
                             "iterations": resp.metrics.iterations, "objective": resp.metrics.objective})
                progress(f"{gait} {r.speed_m_s:.4f} m/s {r.step_length_m:.4f} m: {source} {wall:.2f} s "
                         f"({resp.metrics.iterations} it){'' if resp.success else ' FAILED ' + resp.message[:80]}")
            grid, grid_bag = [], []
            entries = [e for e in node.library.entries
                       if (e.request.gait_type, e.request.profile) == (gait, profile)][:requests_per_gait]
            for bag, times in ((record_bags, grid), (True, grid_bag)):
                node.set_parameters([rclpy.parameter.Parameter("record_bags", value=bag)])
                for e in entries:
                    wall, resp = call(e.request)
                    times.append(wall if resp.success and resp.answer_path == "restored" else float("nan"))
            node.set_parameters([rclpy.parameter.Parameter("record_bags", value=record_bags)])
            ok = [row["round_trip_s"] for row in rows if row["success"]]
            out["gaits"][gait] = {
                "random_requests": len(rows), "succeeded": len(ok),
                "round_trip_median_s": statistics.median(ok) if ok else None,
                "sources": {s: sum(row["source"] == s for row in rows) for s in SOURCES},
                "library_start_median_s": statistics.median(
                    [row["round_trip_s"] for row in rows if row["success"] and row["source"] == "library_start"]
                    or [float("nan")]),
                "grid_point_median_ms": 1e3 * statistics.median(grid) if grid else None, "grid_points": len(grid),
                "grid_point_with_bag_median_ms": 1e3 * statistics.median(grid_bag) if grid_bag else None,
                "rows": rows}
        return out
    finally:
        client_node.destroy_node()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown()
