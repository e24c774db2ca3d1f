"""The latency of one re-plan from a measured state (issue 36): `biped-planner bench --replan N`.

Per gait: a walk at the stored gait nearest the paper case (its steps restored from the library, no solve), then N
measured toe-off states at the start of its first periodic step: the plan's toe-off state with each link's absolute
rate but the stance foot's off by Gaussian noise (seeded, sigma 0.1 rad/s: the issue's perturbation as one sigma),
as a perfect sensor reads it (the base twist follows from the flat stance foot at rest). Each state goes through
`core.state.to_model_state` (its checks may refuse it) and `core.state.replan_step` (the closed-loop study's `step`
mode: one transition from the state to where that step ends, through the gate), in this process, after one untimed
re-plan from the unperturbed state (the NLP built, as a warm node has it). The figure is replan_step's wall time
against the step it replaces. Nothing is asserted.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

RATE_SIGMA_RAD_S = 0.1
BEGIN, END = "<!-- replan-latency:begin -->", "<!-- replan-latency:end -->"


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def measure_replan(n: int, gaits: tuple[str, ...] = ("two_phase", "three_phase"), seed: int = 0,
                   progress: Callable[[str], None] = print) -> dict[str, Any]:
    from ..core.answer import plan_with_library
    from ..core.errors import PlannerError
    from ..core.library.lookup import load_library
    from ..core.library.pieces import library_steps
    from ..core.planner import Planner
    from ..core.state import measured_from_model, replan_step, to_model_state
    from ..core.walk import WalkRequest, WalkSegment, plan_walk, toe_off_state

    planner = Planner()
    library = load_library("default", planner.robot, planner.params).library
    params = planner.params
    rng = np.random.default_rng(seed)

    def periodic(r):  # a walk's periodic steps from the library, as the node plans them
        found = plan_with_library(planner, library, r)
        return found.plan, found.answer_path

    out: dict[str, Any] = {"replans_per_gait": n, "seed": seed, "rate_sigma_rad_s": RATE_SIGMA_RAD_S, "gaits": {}}
    for gait in gaits:
        request = WalkRequest(gait, (WalkSegment(params.paper_speed_m_s, params.paper_step_length_m, 3),),
                              grid_tolerance=params.walk.max_grid_tolerance)
        walk = plan_walk(planner, request, periodic=periodic, stored=library_steps(planner, library, request))
        step = next(i for i, s in enumerate(walk.steps) if s.kind == "periodic")
        plan = walk.steps[step].plan
        x = np.asarray(toe_off_state(plan))
        nominal = measured_from_model(x[:7], x[7:], "left", planner.robot, (0.0, 0.0))
        t0 = time.perf_counter()
        replan_step(planner, walk, step, to_model_state(nominal, planner.robot))
        progress(f"{gait}: walk at {plan.request.speed_m_s:.4f} m/s x {plan.request.step_length_m:.4f} m, "
                 f"step {step} ({plan.period_s:.3f} s); warm-up re-plan {time.perf_counter() - t0:.1f} s")
        rows = []
        for k in range(n):
            qd = x[7:].copy()  # the links' absolute rates; the stance foot's (index 0) stays 0: flat, at rest
            qd[1:] += rng.normal(0.0, RATE_SIGMA_RAD_S, 6)
            measured = measured_from_model(x[:7], qd, "left", planner.robot, (0.0, 0.0))
            rates = np.asarray(measured.velocity) - np.asarray(nominal.velocity)
            row: dict[str, Any] = {"k": k, "max_rate_change_rad_s": float(np.max(np.abs(rates))),
                                   "base_speed_change_m_s": measured.base.vx - nominal.base.vx}
            try:
                state = to_model_state(measured, planner.robot)
            except PlannerError as exc:
                rows.append({**row, "outcome": "refused", "message": str(exc)[:160]})
                progress(f"  {k}: refused ({str(exc)[:80]})")
                continue
            t0 = time.perf_counter()
            try:
                replanned = replan_step(planner, walk, step, state)
                wall = time.perf_counter() - t0
                first = replanned.steps[0].plan
                row.update(outcome="planned", wall_s=wall, iterations=int(first.solver.iterations),
                           ipopt_s=float(first.solver.solve_time_s))
            except PlannerError as exc:
                row.update(outcome="failed", wall_s=time.perf_counter() - t0, message=str(exc)[:160])
            rows.append(row)
            progress(f"  {k}: {row['outcome']} in {row['wall_s']:.2f} s"
                     + (f", {row['iterations']} iterations" if "iterations" in row else f": {row.get('message', '')}"))
        walls = [r["wall_s"] for r in rows if r["outcome"] == "planned"]
        its = [r["iterations"] for r in rows if r["outcome"] == "planned"]
        out["gaits"][gait] = {
            "speed_m_s": plan.request.speed_m_s, "step_length_m": plan.request.step_length_m,
            "step_duration_s": plan.period_s, "planned": len(walls),
            "failed": sum(r["outcome"] == "failed" for r in rows),
            "refused": sum(r["outcome"] == "refused" for r in rows),
            "wall_median_s": statistics.median(walls) if walls else None, "wall_p95_s": _percentile(walls, 95),
            "wall_max_s": max(walls) if walls else None,
            "iterations_median": statistics.median(its) if its else None,
            "within_one_step": sum(w <= plan.period_s for w in walls), "rows": rows}
    return out


def markdown(figures: dict[str, Any], command: str) -> str:
    lines = [f"`{command}` (seed {figures['seed']}): {figures['replans_per_gait']} measured toe-off states per gait, "
             f"the links' absolute rates (the stance foot's kept at 0) off by Gaussian noise (sigma "
             f"{figures['rate_sigma_rad_s']} rad/s), read by a perfect sensor; one `replan_step` each, in-process, "
             "warm (an untimed re-plan from the unperturbed state first).", "",
             "| gait | gait walked | step lasts (s) | planned / failed / refused | re-plan median / p95 / max (s) | "
             "iterations (median) | within one step |", "|---|---|---|---|---|---|---|"]
    for gait, g in figures["gaits"].items():
        def f(v: float | None) -> str:
            return "-" if v is None else f"{v:.2f}"
        lines.append(f"| {gait} | {g['speed_m_s']:.4f} m/s x {g['step_length_m']:.4f} m | {g['step_duration_s']:.3f} | "
                     f"{g['planned']} / {g['failed']} / {g['refused']} | {f(g['wall_median_s'])} / "
                     f"{f(g['wall_p95_s'])} / {f(g['wall_max_s'])} | {g['iterations_median']} | "
                     f"{g['within_one_step']} of {g['planned']} |")
    return "\n".join(lines) + "\n"


def write_section(path: Path, figures: dict[str, Any], command: str) -> None:
    from .predictor_bench import write_section as replace_section

    replace_section(Path(path), f"{BEGIN}\n{markdown(figures, command)}{END}", BEGIN, END)
