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


def _p95(values: list[float]) -> float | None:
    return float(np.percentile(values, 95)) if values else None


SNAP_TOLERANCE = 0.07  # the "nearest stored gait" case: half the shipped grid's spacing (~14 %)
STORED_STEPS = 4  # periodic steps of a stored-gait walk


def stored_walks(node, n: int, gait: str, seed: int) -> list[list[tuple[float, float, int]]]:
    """n one-segment walks at library entries of the node's default profile whose initiation and termination are
    stored (seeded): walks the stored pieces cover."""
    from ..core.library.pieces import piece_key

    lib = node.library
    if lib is None:
        return []
    profile = node.planner.params.default_profile
    covered = sorted((e.request.speed_m_s, e.request.step_length_m) for e in lib.entries
                     if (e.request.gait_type, e.request.profile) == (gait, profile)
                     and all(piece_key(e.key, k) in lib.pieces for k in ("initiation", "termination")))
    rng = np.random.default_rng(seed)
    picked = rng.choice(len(covered), size=min(n, len(covered)), replace=False) if covered else []
    return [[(covered[i][0], covered[i][1], STORED_STEPS)] for i in picked]


def _stats(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["success"]]

    def median(key: str) -> float | None:
        values = [r[key] for r in ok if r[key] is not None]
        return statistics.median(values) if values else None

    def p95(key: str) -> float | None:
        return _p95([r[key] for r in ok if r[key] is not None])

    return {"walks": len(rows), "succeeded": len(ok),
            "round_trip_median_s": median("round_trip_s"), "round_trip_p95_s": p95("round_trip_s"),
            "first_step_median_s": median("first_step_s"), "first_step_p95_s": p95("first_step_s"),
            "rtf_median": median("rtf"), "rtf_p95": p95("rtf"),
            "rtf_max": max((r["rtf"] for r in ok if r["rtf"] is not None), default=None),
            "stream_min_margin_s": min((r["stream_min_margin_s"] for r in ok
                                        if r["stream_min_margin_s"] is not None), default=None),
            "stored_steps_median": median("stored_steps"),
            "ipopt_transient_median_s": median("ipopt_transient_s"),
            "ipopt_periodic_median_s": median("ipopt_periodic_s"), "rows": rows}


CASES = {"stored": "stored gaits", "nearest": "nearest stored gait", "asked": "as asked"}  # --cases: short names


def measure_node_walks(n: int, gaits: tuple[str, ...], seed: int = 0, progress=print,
                       cases: tuple[str, ...] | None = None) -> dict:
    """Per gait: n seeded walks through the node's service (bags recorded), in three cases: random two-segment
    walks as asked, the same walks at the nearest stored gait (grid_tolerance SNAP_TOLERANCE: stored initiations
    and terminations, transitions planned), and one-segment walks at stored gaits (every step stored). Per walk:
    the round trip, the time until its first step arrived on ~/walk_stream, each streamed chunk's margin before the
    previous one ran out (< 0: a controller following the stream would have reached the end of what it had),
    the real-time factor (round trip / the walk's duration) and how many of its steps were stored. cases: only
    these (CASES' short names; default all three)."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from trajectory_msgs.msg import JointTrajectory

    with served_node({"warm_up": False, "record_bags": True, "bag_dir": "/tmp/biped_planner_walk_bench_bags"},
                     "walk_bench_client") as (node, client_node):
        client = client_node.create_client(PlanWalk, "/biped_planner/plan_walk")
        assert client.wait_for_service(timeout_sec=10)
        chunks: list[tuple[float, float, float]] = []  # (arrival, stamp, covered walk s), node clock

        def on_chunk(m: JointTrajectory) -> None:
            last = m.points[-1].time_from_start if m.points else None
            chunks.append((client_node.get_clock().now().nanoseconds * 1e-9,
                           m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec,
                           (last.sec + 1e-9 * last.nanosec) if last is not None else 0.0))

        client_node.create_subscription(JointTrajectory, "/biped_planner/walk_stream", on_chunk,
                                        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        t0 = time.perf_counter()
        node.warm_up()
        warm_up_s = time.perf_counter() - t0
        progress(f"node warm-up (as at its start-up): {warm_up_s:.1f} s")
        t0 = time.perf_counter()
        for f in node.walk_pool_warm_up:  # then the planner processes' NLP builds: no walk competes with them
            try:
                f.result(timeout=600)
            except Exception:  # noqa: BLE001  the node logs it; the walks are planned all the same
                pass
        pool_s = time.perf_counter() - t0
        progress(f"planner processes' warm-up: {pool_s:.1f} s more")
        out: dict = {"walks_per_gait": n, "seed": seed, "warm_up_s": warm_up_s, "pool_warm_up_s": pool_s,
                     "walk_workers": getattr(node.walk_pool, "workers", 0),
                     "stored_pieces": len(node.library.pieces) if node.library is not None else 0,
                     "box": {"speed_m_s": SPEEDS_M_S, "step_length_m": STEP_LENGTHS_M},
                     "snap_tolerance": SNAP_TOLERANCE, "cases": {}}

        def one_walk(gait: str, segments: list[tuple[float, float, int]], tolerance: float) -> dict:
            req = PlanWalk.Request(gait_type=gait, segments=[WalkSegment(speed=v, step_length=s, steps=k)
                                                             for v, s, k in segments], grid_tolerance=tolerance)
            chunks.clear()
            t1 = time.perf_counter()
            sent = client_node.get_clock().now().nanoseconds * 1e-9
            future = client.call_async(req)
            rclpy.spin_until_future_complete(client_node, future, timeout_sec=900)
            wall = time.perf_counter() - t1
            end = time.monotonic() + 0.3  # the last chunk may trail the response
            while time.monotonic() < end:
                rclpy.spin_once(client_node, timeout_sec=0.05)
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
            points = resp.trajectory.points
            duration = (points[-1].time_from_start.sec + 1e-9 * points[-1].time_from_start.nanosec
                        if points else float("nan"))
            mine = [c for c in chunks if c[0] >= sent]
            margins = [prev[1] + prev[2] - c[0] for prev, c in zip(mine, mine[1:])]
            paths = list(resp.step_answer_paths)
            r = {"segments": segments, "success": resp.success, "round_trip_s": wall,
                 "duration_s": duration, "rtf": wall / duration if duration > 0 else None,
                 "first_step_s": mine[0][0] - sent if mine else None,
                 "stream_chunks": len(mine), "stream_min_margin_s": min(margins) if margins else None,
                 "steps": len(kinds), "transient_steps": sum(k != "periodic" for k in kinds),
                 "stored_steps": sum(p == "stored" for p in paths), "answer_paths": paths,
                 "bag": bool(resp.bag_path), "ipopt_transient_s": transient, "ipopt_periodic_s": periodic,
                 "message": resp.message[:160]}
            progress(f"{gait} {segments} (tolerance {tolerance:g}): {'ok' if resp.success else 'FAILED'} {wall:.2f} s "
                     f"for {duration:.2f} s of walk (RTF {r['rtf'] or float('nan'):.2f}), first step after "
                     f"{r['first_step_s'] if r['first_step_s'] is not None else float('nan'):.2f} s, "
                     f"{r['stored_steps']} of {len(kinds)} steps stored, IPOPT {transient:.1f} + {periodic:.1f} s"
                     + ("" if resp.success else f": {resp.message[:120]}"))
            return r

        every = [("stored gaits", 0.0, lambda gait: stored_walks(node, n, gait, seed)),
                 ("nearest stored gait", SNAP_TOLERANCE, lambda gait: random_walks(n, seed)),
                 ("as asked", 0.0, lambda gait: random_walks(n, seed))]
        wanted = {CASES[c] for c in cases} if cases else {name for name, _, _ in every}
        for name, tolerance, walks in (c for c in every if c[0] in wanted):
            out["cases"][name] = {"tolerance": tolerance,
                                  "gaits": {gait: _stats([one_walk(gait, segments, tolerance)
                                                          for segments in walks(gait)]) for gait in gaits}}
        return out


def markdown(figures: dict) -> str:
    """The generated rows of docs/benchmark.md's "Walks through the node" section."""
    def f(v, fmt="{:.1f}") -> str:
        return "-" if v is None else fmt.format(v)

    lines = [f"`biped-planner bench --node-walks {figures['walks_per_gait']}` (seed {figures['seed']}): node warm-up "
             f"{f(figures.get('warm_up_s'))} s, {figures.get('walk_workers', 0)} planner processes for the transient "
             f"steps, {figures.get('stored_pieces', 0)} stored walk pieces. Cases: **stored gaits**, one segment of "
             f"{STORED_STEPS} steps at a library entry whose initiation and termination are stored; **nearest stored "
             f"gait**, the random two-segment walks with grid_tolerance {figures.get('snap_tolerance', 0):g} (each "
             "segment at the nearest entry: initiation and termination stored, the transition planned); **as "
             "asked**, the same walks at their own speeds and step lengths.", "",
             "| case | gait | walks planned | steps stored (median) | round trip median / p95 (s) | first step "
             "median / p95 (s) | RTF median / p95 / max | smallest stream margin (s) | IPOPT median (s): transient "
             "steps (summed over processes) / periodic |",
             "|---|---|---|---|---|---|---|---|---|"]
    for case, c in figures["cases"].items():
        for gait, g in c["gaits"].items():
            lines.append(f"| {case} | {gait} | {g['succeeded']} of {g['walks']} | "
                         f"{f(g['stored_steps_median'], '{:.0f}')} | {f(g['round_trip_median_s'], '{:.2f}')} / "
                         f"{f(g['round_trip_p95_s'], '{:.2f}')} | "
                         f"{f(g['first_step_median_s'], '{:.2f}')} / {f(g['first_step_p95_s'], '{:.2f}')} | "
                         f"{f(g['rtf_median'], '{:.2f}')} / {f(g['rtf_p95'], '{:.2f}')} / {f(g['rtf_max'], '{:.2f}')}"
                         f" | {f(g['stream_min_margin_s'], '{:.2f}')} | {f(g['ipopt_transient_median_s'])} / "
                         f"{f(g['ipopt_periodic_median_s'])} |")
    return "\n".join(lines) + "\n"


BEGIN, END = "<!-- node-walks:begin -->", "<!-- node-walks:end -->"


def write_section(path, figures: dict) -> None:
    """Replace (or append) the generated rows between BEGIN and END in docs/benchmark.md."""
    from pathlib import Path

    from .predictor_bench import write_section as replace_section

    replace_section(Path(path), f"{BEGIN}\n{markdown(figures)}{END}", BEGIN, END)
