"""`biped-planner bench`: NLP size, build cost, solve times (default / random / warm start) and a
paper-like baseline (finite-difference derivatives, quasi-Newton Hessian), measured side by side."""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from ..config import load_planner
from ..errors import PlannerError
from ..gaits import GAIT_TYPES
from ..planner import Planner
from ..request import PlanRequest, validate_request
from ..transcription import Mesh

GENERATED_END = "## Targets and the gap"  # docs/benchmark.md: the generated table stops above this heading


@dataclass
class BenchConfig:
    repeats: int = 5
    random_guesses: int = 10
    neighbours: tuple[float, ...] = (-0.10, -0.05, 0.05, 0.10)
    baseline_time_limit_s: float = 300.0
    intervals_per_phase: int | None = None  # None: the configured value


def _stats(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"min": None, "median": None, "max": None}
    return {"min": min(values), "median": statistics.median(values), "max": max(values)}


def machine_info() -> dict[str, str]:
    cpu = platform.processor() or "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": str(os.cpu_count()), "python": platform.python_version(),
            "casadi": ca.__version__, "numpy": np.__version__, "platform": platform.platform()}


def _solve(planner: Planner, request: PlanRequest, **kw) -> tuple[bool, int, float, float | None, object]:
    try:
        plan = planner.plan(request, **kw)
        return True, plan.solver.iterations, plan.solver.solve_time_s, plan.solver.objective, plan
    except PlannerError as exc:
        return False, getattr(exc, "iterations", -1), getattr(exc, "solve_time_s", float("nan")), None, exc


def _fd_baseline(planner: Planner, gait: str, request: PlanRequest, limit_s: float) -> dict:
    """Paper-like: derivatives by finite differences, limited-memory (quasi-Newton) Hessian."""
    gs = planner.solver_for(gait)
    tr = gs.transcription
    request = validate_request(request, planner.params)
    nlp_fn = ca.Function("nlp_fd", [tr.x, tr.p], [tr.objective, tr.g], ["x", "p"], ["f", "g"],
                         {"enable_fd": True, "enable_forward": False, "enable_reverse": False,
                          "enable_jacobian": False, "fd_method": "forward"})
    t0 = time.perf_counter()
    solver = ca.nlpsol("baseline", "ipopt", nlp_fn, {
        **gs.options, "ipopt.hessian_approximation": "limited-memory", "ipopt.max_wall_time": limit_s})
    build = time.perf_counter() - t0
    lbx, ubx = tr.bounds(request)
    mesh = Mesh.uniform(tr.counts)
    x0 = gs.guesses.default(request, lbx, ubx, mesh)
    t0 = time.perf_counter()
    solver(x0=x0, lbx=lbx, ubx=ubx, lbg=tr.lbg, ubg=tr.ubg, p=tr.nlp_parameters(request, mesh))
    wall = time.perf_counter() - t0
    st = solver.stats()
    return {"status": st["return_status"], "converged": st["return_status"] == "Solve_Succeeded",
            "iterations": int(st["iter_count"]), "median_s": wall, "build_s": build, "time_limit_s": limit_s}


def bench_gait(gait: str, cfg: BenchConfig, progress=print) -> dict:
    """All figures for one gait, each measured in this process."""
    params = load_planner()
    if cfg.intervals_per_phase:
        params = params.with_overrides(intervals_per_phase=cfg.intervals_per_phase)
    t0 = time.perf_counter()
    planner = Planner(params=params)
    model_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    gs = planner.solver_for(gait)
    build_s = time.perf_counter() - t0
    tr = gs.transcription
    jac_nnz = gs.solver.get_function("nlp_jac_g").sparsity_out(1).nnz()
    hess_nnz = gs.solver.get_function("nlp_hess_l").sparsity_out(0).nnz()
    request = PlanRequest(gait, params.paper_speed_m_s, params.paper_step_length_m)
    out: dict = {"gait": gait, "nlp_variables": tr.layout.size, "nlp_constraints": int(tr.g.numel()),
                 "jacobian_nonzeros": int(jac_nnz), "hessian_nonzeros": int(hess_nnz),
                 "intervals_per_phase": params.intervals_per_phase,
                 "model_build_s": model_s, "build_s": build_s}
    # The first mesh alone (intervals_per_phase, no refinement: not verified), repeated.
    first = [_solve(planner, request, refine_mesh=False) for _ in range(cfg.repeats)]
    first_ok = [r for r in first if r[0]]
    out["first_mesh"] = {"converged": len(first_ok), "runs": cfg.repeats,
                         "iterations": first_ok[0][1] if first_ok else None,
                         "passes_gate": bool(first_ok) and not first_ok[0][4].verification_failures,
                         **{f"{k}_s": v for k, v in _stats([r[2] for r in first_ok]).items()}}
    # Default guess through the gate (refined mesh, every round's solve time), repeated; the first call
    # also builds the refined meshes' NLPs (cached after it, as in a running node).
    times, walls, iters, base_plan = [], [], [], None
    for _ in range(cfg.repeats):
        t0 = time.perf_counter()
        ok, it, wall, _, plan = _solve(planner, request)
        if ok:
            times.append(wall)
            walls.append(time.perf_counter() - t0)
            iters.append(it)
            base_plan = plan
    out["default_guess"] = {"converged": len(times), "runs": cfg.repeats, "iterations": iters[0] if iters else None,
                            **{f"{k}_s": v for k, v in _stats(times).items()},
                            "plan_call_median_s": statistics.median(walls[1:] or walls) if walls else None,
                            "mesh": list(base_plan.intervals_per_phase) if base_plan else None,
                            "round_iterations": list(base_plan.solver.round_iterations) if base_plan else None,
                            "per_iteration_s": (statistics.median(times) / iters[0]) if iters else None}
    if base_plan is not None:
        out["verification"] = {k: base_plan.verification[k] for k in (
            "max_dynamics_residual", "max_constraint_violation", "periodicity_error", "max_contact_drift_m")}
        st = gs.solver.stats()
        out["default_guess"]["profile_s"] = {k[7:]: round(v, 3) for k, v in st.items() if k.startswith("t_wall_")}
    progress(f"{gait}: default guess median {out['default_guess']['median_s']} s")
    # The paper's protocol: seeded random guesses within the bounds.
    r_times, r_iters, r_costs, statuses = [], [], [], []
    for seed in range(cfg.random_guesses):
        ok, it, wall, cost, res = _solve(planner, PlanRequest(gait, params.paper_speed_m_s, params.paper_step_length_m,
                                                              guess="random", seed=seed))
        statuses.append("Solve_Succeeded" if ok else getattr(res, "status", "error"))
        if ok:
            r_times.append(wall)
            r_iters.append(it)
            r_costs.append(cost)
        progress(f"{gait}: random seed {seed}: {statuses[-1]} ({it} it, {wall:.1f} s)")
    out["random_guess"] = {
        "runs": cfg.random_guesses, "converged": len(r_times), "statuses": statuses,
        "iterations_median": statistics.median(r_iters) if r_iters else None,
        "iterations_max": max(r_iters) if r_iters else None,
        "median_s": statistics.median(r_times) if r_times else None, "max_s": max(r_times) if r_times else None,
        "cost_min": min(r_costs) if r_costs else None, "cost_max": max(r_costs) if r_costs else None,
        "cost_spread_relative": ((max(r_costs) - min(r_costs)) / min(r_costs)) if r_costs else None}
    # Warm-started re-planning from the converged plan: neighbouring speed and step length.
    w_times, w_iters, w_ok = [], [], 0
    if base_plan is not None:
        for field in ("speed_m_s", "step_length_m"):
            for d in cfg.neighbours:
                kw = {"speed_m_s": request.speed_m_s, "step_length_m": request.step_length_m}
                kw[field] *= 1 + d
                ok, it, wall, _, _ = _solve(planner, PlanRequest(gait, **kw), warm_start=base_plan)
                w_ok += ok
                if ok:
                    w_times.append(wall)
                    w_iters.append(it)
    out["warm_start"] = {"runs": 2 * len(cfg.neighbours), "converged": w_ok,
                         "iterations_median": statistics.median(w_iters) if w_iters else None,
                         "iterations_max": max(w_iters) if w_iters else None,
                         "median_s": statistics.median(w_times) if w_times else None,
                         "max_s": max(w_times) if w_times else None}
    progress(f"{gait}: warm start median {out['warm_start']['median_s']} s")
    out["baseline"] = _fd_baseline(planner, gait, request, cfg.baseline_time_limit_s)
    progress(f"{gait}: baseline {out['baseline']['status']} in {out['baseline']['median_s']:.1f} s")
    median = out["default_guess"]["median_s"]
    out["speedup_vs_baseline"] = (out["baseline"]["median_s"] / median) if median else None
    out["speedup_is_lower_bound"] = not out["baseline"]["converged"]
    return out


def run_bench(cfg: BenchConfig, gaits=GAIT_TYPES, progress=print) -> dict:
    return {"machine": machine_info(), "config": vars(cfg) | {"neighbours": list(cfg.neighbours)},
            "results": [bench_gait(g, cfg, progress) for g in gaits]}


def _f(v, fmt="{:.3f}") -> str:
    return "-" if v is None else fmt.format(v)


def markdown(report: dict) -> str:
    """docs/benchmark.md from a bench report."""
    m = report["machine"]
    lines = ["# Benchmark", "", f"Machine: {m['cpu']}, {m['cores']} cores; Python {m['python']}, CasADi {m['casadi']} "
             f"(IPOPT + MUMPS), NumPy {m['numpy']}. Command: `biped-planner bench --markdown docs/benchmark.md`.",
             "Paper case: step length 0.4095 m, speed 0.5119 m/s, w = 0.5.", "",
             "| figure | " + " | ".join(r["gait"] for r in report["results"]) + " |",
             "|---|" + "---|" * len(report["results"])]

    def row(label, fn):
        lines.append(f"| {label} | " + " | ".join(fn(r) for r in report["results"]) + " |")

    row("NLP variables / constraints", lambda r: f"{r['nlp_variables']} / {r['nlp_constraints']}")
    row("Jacobian / Hessian non-zeros", lambda r: f"{r['jacobian_nonzeros']} / {r['hessian_nonzeros']}")
    row("build NLP + solver, once per process (s)", lambda r: _f(r["build_s"], "{:.2f}"))
    row("first mesh only (20 intervals, unverified): iterations", lambda r: _f(r["first_mesh"]["iterations"], "{}"))
    row("first mesh only: solve min / median / max (s)", lambda r: " / ".join(
        _f(r["first_mesh"][k], "{:.2f}") for k in ("min_s", "median_s", "max_s")))
    row("first mesh only: passes the verification gate", lambda r: "yes" if r["first_mesh"]["passes_gate"] else "no")
    row("through the gate: mesh used (intervals per phase)", lambda r: str(r["default_guess"]["mesh"]))
    row("through the gate: iterations per round", lambda r: str(r["default_guess"]["round_iterations"]))
    row("through the gate: IPOPT time, all rounds, min / median / max (s)", lambda r: " / ".join(
        _f(r["default_guess"][k], "{:.2f}") for k in ("min_s", "median_s", "max_s")))
    row("through the gate: plan() call, NLPs built (s)", lambda r: _f(r["default_guess"]["plan_call_median_s"],
                                                                      "{:.2f}"))
    row("default guess: time per iteration (ms)", lambda r: _f(
        r["default_guess"]["per_iteration_s"] and 1e3 * r["default_guess"]["per_iteration_s"], "{:.0f}"))
    def pair(label: str, block: str, keys: tuple[str, str], fmts: tuple[str, str]) -> None:
        row(label, lambda r: " / ".join(_f(r[block][k], f) for k, f in zip(keys, fmts)))

    pair("random guesses converged", "random_guess", ("converged", "runs"), ("{}", "{}"))
    pair("random: iterations median / max", "random_guess", ("iterations_median", "iterations_max"), ("{:.0f}", "{}"))
    pair("random: wall median / max (s)", "random_guess", ("median_s", "max_s"), ("{:.1f}", "{:.1f}"))
    pair("random: optimal cost min / max", "random_guess", ("cost_min", "cost_max"), ("{:.4f}", "{:.4f}"))
    pair("warm start (+-5 %, +-10 % speed, step): converged", "warm_start", ("converged", "runs"), ("{}", "{}"))
    pair("warm start: iterations median / max", "warm_start", ("iterations_median", "iterations_max"),
         ("{:.0f}", "{}"))
    pair("warm start: wall median / max (s)", "warm_start", ("median_s", "max_s"), ("{:.2f}", "{:.2f}"))
    row("baseline (finite differences + quasi-Newton)", lambda r: f"{r['baseline']['status']}, "
        f"{r['baseline']['iterations']} it, {r['baseline']['median_s']:.1f} s")
    row("speed-up vs baseline", lambda r: ("> " if r["speedup_is_lower_bound"] else "") + _f(
        r["speedup_vs_baseline"], "{:.0f}x"))
    row("dynamics residual (dense, rel.)", lambda r: _f(r.get("verification", {}).get("max_dynamics_residual"),
                                                        "{:.1e}"))
    lines += ["", "Where the time of one default-guess solve goes (s, CasADi's timers):", ""]
    for r in report["results"]:
        lines.append(f"- {r['gait']}: {r['default_guess'].get('profile_s')}")
    return "\n".join(lines) + "\n"


def main_bench(args) -> int:
    cfg = BenchConfig(repeats=args.repeats, random_guesses=args.random_guesses,
                      baseline_time_limit_s=args.baseline_time_limit, intervals_per_phase=args.intervals)
    gaits = tuple(args.gait) if args.gait else GAIT_TYPES
    if args.node_latency:
        from .latency import measure_node_overhead

        print(json.dumps([measure_node_overhead(args.node_latency, g, rec) for g in ("two_phase",)
                          for rec in (False, True)], indent=1))
        return 0
    report = run_bench(cfg, gaits, progress=lambda s: print(s, flush=True))
    text = json.dumps(report, indent=1, default=float)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text)
    if args.markdown:
        write_markdown(Path(args.markdown), markdown(report))
    return 0


def write_markdown(path: Path, generated: str) -> None:
    """Replace the generated part of the page, keep the hand-written analysis from GENERATED_END on."""
    old = path.read_text() if path.exists() else ""
    kept = old[old.index(GENERATED_END):] if GENERATED_END in old else ""
    path.write_text(generated + ("\n" + kept if kept else ""))
