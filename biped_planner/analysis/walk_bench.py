"""The node's walk round trip: seeded two-segment walks through ~/plan_walk (service), with the shipped gait
library, each step's IPOPT time and the rest. Printed by `biped-planner bench --node-walks N`."""

from __future__ import annotations

import statistics
import time

import numpy as np
import rclpy
from biped_planner_interfaces.msg import WalkSegment
from biped_planner_interfaces.srv import PlanWalk

from .latency import served_node

SPEEDS_M_S = (0.42, 0.6)  # the walks' segments are drawn in this box (inside both gaits' regions)
STEP_LENGTHS_M = (0.38, 0.47)
STEPS_PER_SEGMENT = 2


def random_walks(n: int, seed: int) -> list[list[tuple[float, float, int]]]:
    """n two-segment walks, speeds and step lengths uniform in the box (seeded)."""
    rng = np.random.default_rng(seed)
    return [[(round(float(rng.uniform(*SPEEDS_M_S)), 4), round(float(rng.uniform(*STEP_LENGTHS_M)), 4),
              STEPS_PER_SEGMENT) for _ in range(2)] for _ in range(n)]


def measure_node_walks(n: int, gaits: tuple[str, ...], seed: int = 0, progress=print) -> dict:
    """Per gait: round trip of n seeded walks through the node's service (bags recorded), and its parts."""
    with served_node({"warm_up": False, "record_bags": True, "bag_dir": "/tmp/biped_planner_walk_bench_bags"},
                     "walk_bench_client") as (node, client_node):
        client = client_node.create_client(PlanWalk, "/biped_planner/plan_walk")
        assert client.wait_for_service(timeout_sec=10)
        t0 = time.perf_counter()
        node.warm_up()
        progress(f"NLPs built as at the node's start-up: {time.perf_counter() - t0:.1f} s")
        out: dict = {"walks_per_gait": n, "seed": seed, "box": {"speed_m_s": SPEEDS_M_S,
                                                               "step_length_m": STEP_LENGTHS_M}, "gaits": {}}
        for gait in gaits:
            rows = []
            for segments in random_walks(n, seed):
                req = PlanWalk.Request(gait_type=gait, segments=[WalkSegment(speed=v, step_length=s, steps=k)
                                                                 for v, s, k in segments])
                t1 = time.perf_counter()
                future = client.call_async(req)
                rclpy.spin_until_future_complete(client_node, future, timeout_sec=900)
                wall = time.perf_counter() - t1
                resp = future.result()
                kinds = list(resp.step_kinds)
                seen, transient, periodic = set(), 0.0, 0.0
                for kind, seg, m in zip(kinds, resp.step_segments, resp.metrics):
                    if kind == "periodic":
                        if seg not in seen:  # a segment's periodic step is planned once
                            seen.add(seg)
                            periodic += m.solve_time
                    else:
                        transient += m.solve_time
                rows.append({"segments": segments, "success": resp.success, "round_trip_s": wall,
                             "steps": len(kinds), "transient_steps": sum(k != "periodic" for k in kinds),
                             "ipopt_transient_s": transient, "ipopt_periodic_s": periodic,
                             "rest_s": wall - transient - periodic, "message": resp.message[:160]})
                progress(f"{gait} {segments}: {'ok' if resp.success else 'FAILED'} {wall:.1f} s "
                         f"({rows[-1]['transient_steps']} transient steps, IPOPT {transient:.1f} + {periodic:.1f} s)")
            ok = [r for r in rows if r["success"]]

            def median(key: str, rows: list = ok) -> float | None:
                return statistics.median([r[key] for r in rows]) if rows else None

            out["gaits"][gait] = {"walks": len(rows), "succeeded": len(ok),
                                  "round_trip_median_s": median("round_trip_s"),
                                  "ipopt_transient_median_s": median("ipopt_transient_s"),
                                  "ipopt_periodic_median_s": median("ipopt_periodic_s"),
                                  "rest_median_s": median("rest_s"), "rows": rows}
        return out
