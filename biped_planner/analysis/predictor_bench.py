"""Issue 24's figures: how far an entry's tangential predictor carries, and the node's round trip with and
without it. `biped-planner bench --predictor N [--markdown docs/benchmark.md]` (N random requests per gait).

Two parts:
- the predictor's radius (in-process, no ROS): for an entry per gait, requests at growing relative offsets in
  speed and in step length; the predicted point's NLP violation against the entry's own, and the IPOPT
  iterations from the prediction (corrector) against the plain nearest-entry start;
- through the node (service round trip, the shipped library, the node's start-up warm-up done first): N seeded
  random requests per gait over the region, each answered with `library_predictor` true, then false (the
  nearest-entry start, measured in the same run), the paper case both ways, a grid point with its bag, and
  the optimum of a cold solve of every request for comparison.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..core.answer import ANSWER_PATHS as SOURCES
from ..core.answer import predict_from_entry
from ..core.config import load_planner
from ..core.errors import PlannerError
from ..core.library.lookup import GaitLibrary
from ..core.library.store import library_path
from ..core.planner import Planner
from ..core.request import PlanRequest, random_requests, validate_request

OFFSETS = (0.0025, 0.005, 0.01, 0.02, 0.04, 0.07)  # relative offsets of the radius study
BEGIN, END = "<!-- predictor-bench:begin -->", "<!-- predictor-bench:end -->"


def radius_study(library: GaitLibrary, gaits: tuple[str, ...] = ("two_phase", "three_phase"),
                 offsets: tuple[float, ...] = OFFSETS, progress=print) -> list[dict]:
    """Per gait, the robust entry nearest the paper case on its common mesh; requests offset by each relative
    offset in speed, then in step length: predicted vs the entry's violation, corrector vs library-start
    iterations and IPOPT time."""
    planner = Planner()
    params = planner.params
    rows = []
    for gait in gaits:
        paper = validate_request(PlanRequest(gait, params.paper_speed_m_s, params.paper_step_length_m), params)
        entry, _ = library.nearest(paper, on_common_mesh_within=10.0)
        planner.solver_for(gait, entry.counts, entry.request.profile).variant("predicted")
        start = library.start_plan(planner, entry)
        for name in ("speed_m_s", "step_length_m"):
            for offset in offsets:
                r = replace(entry.request, **{name: getattr(entry.request, name) * (1 + offset)})
                pred = predict_from_entry(planner, entry, r)
                row = {"gait": gait, "entry": entry.key, "parameter": name, "offset": offset,
                       "predicted_violation": pred.violation, "entry_violation": pred.entry_violation,
                       "active_set": pred.active_set}
                for label, kwargs in (("corrector", {"initial_point": pred.point, "mesh": entry.mesh}),
                                      ("library_start", {"start_from": start})):
                    try:
                        plan = planner.plan(r, check_reachable=False, **kwargs)
                        row[label] = {"iterations": plan.solver.iterations, "ipopt_s": plan.solver.solve_time_s,
                                      "objective": plan.solver.objective, "rounds": plan.solver.rounds}
                    except PlannerError as exc:
                        row[label] = {"error": type(exc).__name__}
                rows.append(row)
                progress(f"radius {gait} {name} +{100 * offset:g} %: violation {pred.violation:.1e} (entry "
                         f"{pred.entry_violation:.1e}), corrector {row['corrector'].get('iterations')} it, "
                         f"library start {row['library_start'].get('iterations')} it")
    return rows


def measure_node_predictor(n: int, gaits: tuple[str, ...] = ("two_phase", "three_phase"), seed: int = 0,
                           library_dir: str = "default", cold: bool = True, progress=print) -> dict:
    """Through the node: N seeded random requests per gait, with and without the predictor (same run), the
    paper case, a grid point with its bag; the cold optimum of each request (cold=True)."""
    import rclpy
    import rclpy.parameter
    from biped_planner_interfaces.srv import PlanGait

    from .latency import served_node

    params = load_planner()
    out: dict = {"gaits": {}}
    settings = {"warm_up": False, "record_bags": False, "library_dir": library_dir,
                "bag_dir": "/tmp/biped_planner_predictor_bags"}
    with served_node(settings, "predictor_bench_client") as (node, client_node):
        client = client_node.create_client(PlanGait, "/biped_planner/plan_gait")
        if not client.wait_for_service(timeout_sec=10):
            raise RuntimeError("the node's plan_gait service did not appear")

        def call(r: PlanRequest):
            t = time.perf_counter()
            future = client.call_async(PlanGait.Request(gait_type=r.gait_type, speed=r.speed_m_s,
                                                        step_length=r.step_length_m, num_steps=1))
            rclpy.spin_until_future_complete(client_node, future, timeout_sec=600)
            return time.perf_counter() - t, future.result()

        t0 = time.perf_counter()
        node.warm_up()
        out["warm_up_s"] = time.perf_counter() - t0
        out["library"] = str(library_path(library_dir))
        progress(f"node warm-up {out['warm_up_s']:.1f} s")

        def answer(r: PlanRequest, predictor: bool) -> dict:
            node.set_parameters([rclpy.parameter.Parameter("library_predictor", value=predictor)])
            wall, resp = call(r)
            return {"success": resp.success, "round_trip_s": wall, "source": resp.answer_path,
                    "iterations": resp.metrics.iterations, "ipopt_s": resp.metrics.solve_time,
                    "objective": resp.metrics.objective, "message": resp.message[:300]}

        for gait in gaits:
            rows = []
            draw = params.with_overrides(default_profile=params.default_profile)
            requests = random_requests(draw, gait, n, params.reachable_speed_m_s, params.reachable_step_length_m,
                                       seed)
            paper = PlanRequest(gait, params.paper_speed_m_s, params.paper_step_length_m)
            for i, r in enumerate([*requests, paper]):
                row = {"speed_m_s": r.speed_m_s, "step_length_m": r.step_length_m, "paper": r is paper}
                for mode in (("predictor", "nearest_entry") if i % 2 == 0 else ("nearest_entry", "predictor")):
                    row[mode] = answer(r, mode == "predictor")  # alternating which goes first
                if cold:
                    try:
                        plan = node.planner.plan(r)
                        row["cold"] = {"objective": plan.solver.objective, "ipopt_s": plan.solver.solve_time_s,
                                       "iterations": plan.solver.iterations}
                    except PlannerError as exc:
                        row["cold"] = {"error": type(exc).__name__}
                rows.append(row)
                p, q = row["predictor"], row["nearest_entry"]
                progress(f"{gait} {r.speed_m_s:.4f} x {r.step_length_m:.4f}: predictor {p['source']} "
                         f"{p['round_trip_s']:.2f} s {p['iterations']} it | nearest entry {q['source']} "
                         f"{q['round_trip_s']:.2f} s {q['iterations']} it")
            entry = next(e for e in node.library.entries
                         if (e.request.gait_type, e.request.profile) == (gait, params.default_profile))
            node.set_parameters([rclpy.parameter.Parameter("record_bags", value=True)])
            grid = [call(entry.request)[0] for _ in range(5)]
            node.set_parameters([rclpy.parameter.Parameter("record_bags", value=False)])
            out["gaits"][gait] = {"rows": rows, "grid_point_with_bag_ms": [1e3 * t for t in grid]}
    return out


def _median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def summarize(figures: dict) -> dict:
    """Per gait and mode: median / p95 round trip, median iterations, sources, optimum vs cold."""
    out = {}
    for gait, d in figures["gaits"].items():
        rows = [r for r in d["rows"] if not r["paper"]]
        g = {}
        for mode in ("predictor", "nearest_entry"):
            ok = [r[mode] for r in rows if r[mode]["success"]]
            times = [a["round_trip_s"] for a in ok]
            gaps = [(r[mode]["objective"] - r["cold"]["objective"]) / abs(r["cold"]["objective"])
                    for r in rows if r[mode]["success"] and "objective" in r.get("cold", {})]
            g[mode] = {"answered": len(ok), "of": len(rows), "median_s": _median(times),
                       "p95_s": float(np.percentile(times, 95)) if times else float("nan"),
                       "median_iterations": _median([a["iterations"] for a in ok]),
                       "sources": {s: sum(a["source"] == s for a in ok) for s in SOURCES},
                       "worst_objective_gap_vs_cold": max(gaps) if gaps else float("nan"),
                       "above_cold_1e6": sum(x > 1e-6 for x in gaps), "below_cold_1e6": sum(x < -1e-6 for x in gaps),
                       "cold_refused": sum("error" in r.get("cold", {}) for r in rows)}
        paper = next(r for r in d["rows"] if r["paper"])
        g["paper"] = {m: paper[m] for m in ("predictor", "nearest_entry")}
        g["cold_ipopt_median_s"] = _median([r["cold"]["ipopt_s"] for r in rows if "ipopt_s" in r.get("cold", {})])
        g["grid_point_with_bag_median_ms"] = _median(d["grid_point_with_bag_ms"])
        out[gait] = g
    return out


def markdown(figures: dict, radius: list[dict], command: str) -> str:
    """The generated section of docs/benchmark.md."""
    s = summarize(figures)
    gaits = list(s)
    lines = [BEGIN, "## Predictor-corrector starts (issue 24)", "",
             f"Generated by `{command}` on this machine (2 cores, shared; times are noisy). Library: "
             f"`{figures.get('library')}` (format 2: every entry holds its multipliers and its sensitivities "
             "d(primal-dual optimum)/d(speed, step length), from the condensed barrier KKT matrix at the optimum: "
             "`biped_planner/core/sensitivity.py`).", "",
             "**How far the tangential predictor carries** (in-process; the robust entry nearest the paper case, "
             "requests offset in one parameter; violation = the largest NLP constraint or bound violation at the "
             "collocation points; iterations through the gate, refinement rounds included):", "",
             "| gait | parameter | offset | predicted violation | entry's violation | corrector it | "
             "nearest-entry start it |", "|---|---|---|---|---|---|---|"]
    for r in radius:
        c, ls = r["corrector"], r["library_start"]
        lines.append(f"| {r['gait']} | {r['parameter']} | {100 * r['offset']:g} % | {r['predicted_violation']:.1e} | "
                     f"{r['entry_violation']:.1e} | {c.get('iterations', c.get('error'))} | "
                     f"{ls.get('iterations', ls.get('error'))} |")
    lines += ["", f"**Through the node**: {len(figures['gaits'][gaits[0]]['rows']) - 1} seeded random requests per "
              "gait over the reachable region, each answered twice in the same run: `library_predictor` true "
              "(the entry's prediction; the answer when it passes the gate, else IPOPT from it with the smallest "
              "barrier when its violation is under 2x the entry's, else the nearest-entry start) and false "
              "(the nearest-entry start of before), alternating which goes first. An answer is a plan that "
              "passed the gate (the node publishes nothing else); the optimum is compared with a cold solve of the "
              "same request in the same process.", "",
              "| row | " + " | ".join(gaits) + " | target |", "|---|" + "---|" * len(gaits) + "---|"]

    def row(label: str, fn, target: str = "") -> None:
        lines.append(f"| {label} | " + " | ".join(fn(s[g]) for g in gaits) + f" | {target} |")

    row("answered, with the predictor", lambda g: f"{g['predictor']['answered']} / {g['predictor']['of']}")
    row("round trip median (s), predictor / nearest entry",
        lambda g: f"{g['predictor']['median_s']:.2f} / {g['nearest_entry']['median_s']:.2f}", "0.25 / 0.5")
    row("ratio of the medians (predictor / nearest entry)",
        lambda g: f"{g['predictor']['median_s'] / g['nearest_entry']['median_s']:.2f}")
    row("95th percentile (s), predictor / nearest entry",
        lambda g: f"{g['predictor']['p95_s']:.2f} / {g['nearest_entry']['p95_s']:.2f}", "<= 2x median")
    row("IPOPT iterations median, predictor / nearest entry",
        lambda g: f"{g['predictor']['median_iterations']:g} / {g['nearest_entry']['median_iterations']:g}", "<= 5")
    row("answered by the predictor alone (no solve)", lambda g: f"{g['predictor']['sources']['predictor']}")
    row("paths taken with the predictor",
        lambda g: ", ".join(f"{k} {v}" for k, v in g["predictor"]["sources"].items() if v))
    row("paper case round trip (s), predictor / nearest entry",
        lambda g: f"{g['paper']['predictor']['round_trip_s']:.2f} ({g['paper']['predictor']['source']}, "
                  f"{g['paper']['predictor']['iterations']} it) / {g['paper']['nearest_entry']['round_trip_s']:.2f}")
    row("grid point with its bag recorded, median (ms)", lambda g: f"{g['grid_point_with_bag_median_ms']:.0f}", "50")
    row("cold path, IPOPT median (s)", lambda g: f"{g['cold_ipopt_median_s']:.2f}")
    row("worst optimum vs the cold solve's (relative; < 0: lower)",
        lambda g: f"{g['predictor']['worst_objective_gap_vs_cold']:+.1e}", "<= 1e-6")
    row("requests above the cold optimum by > 1e-6, predictor / nearest entry",
        lambda g: f"{g['predictor']['above_cold_1e6']} / {g['nearest_entry']['above_cold_1e6']}")
    row("requests below the cold optimum by > 1e-6 (another local optimum), predictor",
        lambda g: f"{g['predictor']['below_cold_1e6']}")
    row("requests the cold path refuses (answered from the library)", lambda g: f"{g['predictor']['cold_refused']}")
    lines += ["", "**Reading.** " + _reading(radius, s), "", END]
    return "\n".join(lines)


def _reading(radius: list[dict], s: dict) -> str:
    """What the radius study says, from its rows: how far a prediction still answers in <= 5 iterations."""
    reach = {}
    for r in radius:
        it = r["corrector"].get("iterations")
        key = (r["gait"], r["parameter"])
        reach.setdefault(key, 0.0)
        if it is not None and it <= 5 and r["offset"] > reach[key]:
            reach[key] = r["offset"]
    parts = [f"{g} {p.split('_')[0]} {100 * v:g} %" for (g, p), v in reach.items()]
    used = {g: d["predictor"]["sources"]["predictor"] + d["predictor"]["sources"]["predictor_corrector"]
            for g, d in s.items()}
    return ("The prediction is exact to first order (its violation falls with the square of the offset), but the "
            "optimum bends fast: inequality rows enter and leave the active set within about 1 % of speed or step "
            "length. A start from the prediction takes at most 5 iterations only up to an offset of "
            + ", ".join(parts) + " (the largest offset measured with <= 5); beyond about 2 % the prediction is "
            "less feasible than the entry itself and the corrector is not tried. The shipped grid is 15 % apart "
            "(requests up to about 7 % from an entry), so random requests mostly take the nearest-entry start "
            "(prediction or correction used for " + ", ".join(f"{n} {g}" for g, n in used.items()) + " of the "
            "random requests). Meeting <= 5 iterations everywhere would take an entry within about 0.5 % of every "
            "request: a grid about 1 % apart, some 30,000 entries per gait and profile over the region "
            "(about 8 GB at 280 kB each, and about a day of solves per gait and profile on this machine at 3 s "
            "per entry), which is not shipped.")


def write_section(path: Path, section: str, begin: str = BEGIN, end: str = END) -> None:
    """Replace (or append) the generated section (from `begin` to `end`, both in `section`) in a Markdown file."""
    text = path.read_text() if path.is_file() else ""
    if begin in text and end in text:
        text = text[:text.index(begin)] + section + text[text.index(end) + len(end):]
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    path.write_text(text)


def load(library_dir: str = "default") -> GaitLibrary:
    return GaitLibrary.load(library_path(library_dir))
