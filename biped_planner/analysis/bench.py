"""`biped-planner bench`: NLP size, build cost, solve times (default / random / warm start), a paper-like
baseline (finite-difference derivatives, quasi-Newton Hessian), and the gait library's rows (random
reachable requests from a library vs cold, grid points restored, build sequential vs Ray), side by side."""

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

from ..core.answer import plan_with_library
from ..core.config import PlannerParams, load_paper_planner
from ..core.derivatives import DERIVATIVE_OPTIONS
from ..core.errors import PlannerError, VerificationError
from ..core.gaits import GAIT_TYPES
from ..core.library.build import build_library
from ..core.library.lookup import GaitLibrary
from ..core.library.store import LibraryGrid, geometric_values
from ..core.planner import Planner
from ..core.pool import PlannerSpec, shutdown
from ..core.request import PlanRequest, random_requests, validate_request
from ..core.transcription import Mesh

GENERATED_END = "## Targets and the gap"  # docs/benchmark.md: the generated table stops above this heading


@dataclass
class BenchConfig:
    repeats: int = 5
    random_guesses: int = 10
    neighbours: tuple[float, ...] = (-0.10, -0.05, 0.05, 0.10)
    baseline_time_limit_s: float = 300.0
    intervals_per_phase: int | None = None  # None: the configured value
    classic: bool = True  # the rows above (NLP size ... baseline); False: the library rows only
    library: bool = False  # the gait library's rows (the command line turns them on)
    library_requests: int = 20  # random reachable requests (seeded), per gait
    library_spacing: float = 0.04  # relative grid spacing of the benchmark's library
    library_speeds_m_s: tuple[float, float] = (0.48, 0.55)  # the box it covers (around the paper case)
    library_step_lengths_m: tuple[float, float] = (0.38, 0.43)
    library_dir: str | None = None  # kept there (resumable); None: a temporary folder
    library_workers: int = 2
    pool_points: int = 8  # points built twice, sequentially and on Ray, for the ratio
    projected_points: int = 10_000
    projected_cores: int = 64
    seed: int = 0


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


def _first_mesh(planner: Planner, request: PlanRequest) -> tuple[bool, int, float, float | None, object]:
    """One solve on the first mesh only; a plan the gate refuses still counts as a converged solve here."""
    ok, it, wall, cost, res = _solve(planner, request, refine_mesh=False)
    if not ok and isinstance(res, VerificationError) and res.plan is not None:
        plan = res.plan
        return True, plan.solver.iterations, plan.solver.solve_time_s, plan.solver.objective, plan
    return ok, it, wall, cost, res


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
        **{k: v for k, v in gs.options.items() if k not in DERIVATIVE_OPTIONS},  # the FD oracle's own
        "ipopt.hessian_approximation": "limited-memory", "ipopt.max_wall_time": limit_s})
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
    params = _bench_params(cfg)
    t0 = time.perf_counter()
    planner = Planner(params=params)
    model_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    gs = planner.solver_for(gait)
    gs.variant("cold")  # the solver is built on first use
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
    first = [_first_mesh(planner, request) for _ in range(cfg.repeats)]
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
    report = {"machine": machine_info(), "config": vars(cfg) | {"neighbours": list(cfg.neighbours)},
              "results": [bench_gait(g, cfg, progress) for g in gaits] if cfg.classic else []}
    if cfg.library:
        report["library"] = bench_library(cfg, tuple(gaits), progress)
    return report


def _bench_params(cfg: BenchConfig) -> PlannerParams:
    params = load_paper_planner()  # the paper's NLP, as the baseline's
    return params.with_overrides(intervals_per_phase=cfg.intervals_per_phase) if cfg.intervals_per_phase else params


def _timed(fn, *args, **kw) -> tuple[object | None, float]:
    """(result or None on a PlannerError, wall s)."""
    t0 = time.perf_counter()
    try:
        return fn(*args, **kw), time.perf_counter() - t0
    except PlannerError:
        return None, time.perf_counter() - t0


def _median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


def bench_library(cfg: BenchConfig, gaits: tuple[str, ...], progress=print) -> dict:
    """The library's rows: build (sequential vs Ray), then per gait, random requests from the library
    against the cold path, cost case by case, and grid points restored. One process, same run."""
    import tempfile

    params = _bench_params(cfg)
    spec = PlannerSpec(params=params)
    grid = LibraryGrid(geometric_values(*cfg.library_speeds_m_s, cfg.library_spacing),
                       geometric_values(*cfg.library_step_lengths_m, cfg.library_spacing), gaits)
    points = grid.points(params)
    with tempfile.TemporaryDirectory() as tmp:
        # The same points built cold twice: this process alone, then Ray with library_workers actors.
        pool_grid = _pool_grid(grid, params, cfg.pool_points)
        n_pool = len(pool_grid.points(params))
        walls = {}
        for label, workers in (("sequential", 1), ("ray", cfg.library_workers)):
            t0 = time.perf_counter()
            build_library(Path(tmp) / label, pool_grid, spec=spec, workers=workers, neighbour_passes=0)
            walls[label] = time.perf_counter() - t0
            progress(f"library: {n_pool} points cold, {label}: {walls[label]:.1f} s")
        shutdown()
        folder = Path(cfg.library_dir) if cfg.library_dir else Path(tmp) / "library"
        summary = build_library(folder, grid, spec=spec, workers=cfg.library_workers)
        shutdown()
        progress(f"library: {summary.line()}")
        library = GaitLibrary.load(folder, params=params)
        planner = Planner(params=params)
        out = {"grid": {"speeds_m_s": list(cfg.library_speeds_m_s), "step_lengths_m": list(cfg.library_step_lengths_m),
                        "spacing": cfg.library_spacing, "points": len(points)},
               "build": _build_figures(cfg, walls, n_pool, summary, library), "size_bytes": library.size_bytes(),
               "gaits": {g: _bench_library_gait(cfg, planner, library, g, params, progress) for g in gaits}}
    return out


def _pool_grid(grid: LibraryGrid, params: PlannerParams, n_points: int) -> LibraryGrid:
    """About n_points of the grid for the sequential / Ray comparison: spread speeds at the middle step length."""
    per_gait = max(1, n_points // len(grid.gaits))
    speeds = grid.speeds_m_s[:: max(1, len(grid.speeds_m_s) // per_gait)][:per_gait]
    return LibraryGrid(speeds, (grid.step_lengths_m[len(grid.step_lengths_m) // 2],), grid.gaits, grid.profiles)


def _build_figures(cfg: BenchConfig, walls: dict[str, float], pool_points: int, summary,
                   library: GaitLibrary) -> dict:
    """Sequential vs Ray, per-point cost, and the projection to a large library on a cluster."""
    ratio = walls["sequential"] / walls["ray"]
    efficiency = min(1.0, ratio / cfg.library_workers)
    # In-worker wall time of every solve of a point (cold and neighbour passes; on-demand NLP builds included).
    point_s = statistics.fmean(e.solve_time_s for e in library.entries) if library.entries else float("nan")
    ideal_s = cfg.projected_points * point_s / cfg.projected_cores
    return {"pool_points": pool_points, "sequential_s": walls["sequential"], "ray_s": walls["ray"],
            "workers": cfg.library_workers, "ratio": ratio, "efficiency": efficiency, "core_s_per_point": point_s,
            "summary": summary.line(), "verified": summary.verified, "total": summary.total,
            "projected_points": cfg.projected_points, "projected_cores": cfg.projected_cores,
            "projected_ideal_s": ideal_s, "projected_s": ideal_s / efficiency}


def _bench_library_gait(cfg: BenchConfig, planner: Planner, library: GaitLibrary, gait: str,
                        params: PlannerParams, progress) -> dict:
    """Random requests: cold (through the gate) and from the library, case by case; grid points restored."""
    requests = random_requests(params, gait, cfg.library_requests, cfg.library_speeds_m_s,
                               cfg.library_step_lengths_m, cfg.seed)
    # NLP builds are not part of a request's time (a node builds them at start-up): the meshes the cold path
    # refines the paper case to, and every mesh of the library's entries.
    _timed(planner.plan, PlanRequest(gait, params.paper_speed_m_s, params.paper_step_length_m))
    library.warm_up(planner, (gait,))
    cold, lib, restore_start, relative, sources = [], [], [], [], []
    for i, request in enumerate(requests):
        found = library.nearest(validate_request(request, params))
        if found is not None:  # the start entry restored once (a node keeps it): timed apart
            restore_start.append(_timed(library.start_plan, planner, found[0], fresh=True)[1])
        answer, t_lib = _timed(plan_with_library, planner, library, request)
        plan, t_cold = _timed(planner.plan, request)
        if answer is not None:
            lib.append((t_lib, answer.plan.solver.iterations, answer.plan.solver.solve_time_s))
            sources.append(answer.source)
        if plan is not None:
            cold.append((t_cold, plan.solver.iterations, plan.solver.solve_time_s))
        if answer is not None and plan is not None:
            relative.append((answer.plan.solver.objective - plan.solver.objective) / plan.solver.objective)
        progress(f"{gait} [{i + 1}/{len(requests)}] v {request.speed_m_s} L {request.step_length_m}: "
                 f"library {answer.source if answer else 'failed'} {t_lib:.2f} s, cold {t_cold:.2f} s, "
                 f"cost {relative[-1] if relative and answer and plan else float('nan'):+.1e}")
    restored = []
    entries = [e for e in library.entries if e.request.gait_type == gait]
    for entry in (entries * cfg.library_requests)[: cfg.library_requests]:
        answer, wall = _timed(plan_with_library, planner, library, entry.request)
        if answer is not None and answer.source == "restored":
            restored.append(wall)

    def block(rows: list[tuple[float, int, float]]) -> dict:
        return {"ok": len(rows), "median_s": _median([r[0] for r in rows]), "max_s": max((r[0] for r in rows),
                                                                                         default=None),
                "ipopt_median_s": _median([r[2] for r in rows]), "iterations_median": _median([r[1] for r in rows])}

    return {"requests": len(requests), "cold": block(cold), "library": block(lib),
            "start_restore_median_s": _median(restore_start),
            "sources": {k: sources.count(k) for k in sorted(set(sources))},
            "cost": {"compared": len(relative), "not_higher": sum(r <= 1e-6 for r in relative),
                     "lower": sum(r < -1e-6 for r in relative), "median_relative": _median(relative),
                     "max_relative": max(relative, default=None), "min_relative": min(relative, default=None)},
            "restored": {"ok": len(restored), "runs": cfg.library_requests, "median_s": _median(restored),
                         "max_s": max(restored, default=None)}}


def _f(v, fmt="{:.3f}") -> str:
    return "-" if v is None else fmt.format(v)


def markdown(report: dict) -> str:
    """docs/benchmark.md from a bench report."""
    m = report["machine"]
    lines = ["# Benchmark", "", f"Machine: {m['cpu']}, {m['cores']} cores; Python {m['python']}, CasADi {m['casadi']} "
             f"(IPOPT + MUMPS), NumPy {m['numpy']}. Command: `biped-planner bench --markdown docs/benchmark.md`.",
             "Paper case: step length 0.4095 m, speed 0.5119 m/s, w = 0.5. Profile: `paper` (the paper's NLP, as the "
             "baseline's; the default profile `robust` through the node: \"The shipped library through the node\").",
             ""]
    if report["results"]:
        lines += _classic_markdown(report)
    if "library" in report:
        lines += _library_markdown(report["library"])
    return "\n".join(lines) + "\n"


def _library_markdown(lib: dict) -> list[str]:
    """The gait library's table: per gait, the same random requests from the library and cold."""
    g, b = lib["grid"], lib["build"]
    gaits = list(lib["gaits"])
    lines = ["## Gait library", "",
             f"Library: speeds {g['speeds_m_s'][0]}-{g['speeds_m_s'][1]} m/s x step lengths {g['step_lengths_m'][0]}-"
             f"{g['step_lengths_m'][1]} m, {100 * g['spacing']:.0f} % apart, {g['points']} points "
             f"({lib['size_bytes'] / 1e6:.1f} MB); build: {b['summary']}. Requests: log-uniform in that box, inside "
             "the reachable region, seeded; each answered from the library, then cold, in the same run. Times are "
             "wall times of the core call (NLPs built beforehand).", "",
             "| figure | " + " | ".join(gaits) + " | target |", "|---|" + "---|" * len(gaits) + "---|"]

    def row(label: str, fn, target: str = "") -> None:
        lines.append(f"| {label} | " + " | ".join(fn(lib["gaits"][k]) for k in gaits) + f" | {target} |")

    def values(block: str, keys: tuple[str, ...], fmt: str, scale: float = 1.0):
        return lambda r: " / ".join(_f(r[block][k] * scale if r[block][k] is not None and scale != 1.0
                                       else r[block][k], fmt) for k in keys)

    row("from the library: answered / requests", lambda r: f"{r['library']['ok']} / {r['requests']}")
    row("from the library: wall median / max (s)", values("library", ("median_s", "max_s"), "{:.2f}"),
        "three-phase <= 0.5, two-phase <= 0.25")
    row("from the library: iterations median", values("library", ("iterations_median",), "{:.0f}"))
    row("from the library: IPOPT time median (s)", values("library", ("ipopt_median_s",), "{:.2f}"))
    row("restore of the start entry, once per entry (s)", lambda r: _f(r["start_restore_median_s"], "{:.3f}"))
    row("paths taken", lambda r: ", ".join(f"{k} {v}" for k, v in r["sources"].items()))
    row("cold (default guess, through the gate): answered", lambda r: f"{r['cold']['ok']} / {r['requests']}")
    row("cold: wall median / max (s)", values("cold", ("median_s", "max_s"), "{:.2f}"),
        "three-phase <= 2, two-phase <= 1")
    row("cold: iterations median", values("cold", ("iterations_median",), "{:.0f}"))
    row("cost vs cold: not higher (+1e-6 rel.) / lower / compared", values(
        "cost", ("not_higher", "lower", "compared"), "{}"), "all")
    row("cost vs cold: relative min / median / max", values(
        "cost", ("min_relative", "median_relative", "max_relative"), "{:+.1e}"))
    row("grid point restored (gate, no solve): median / max (ms)", values("restored", ("median_s", "max_s"),
                                                                          "{:.0f}", 1e3), "<= 50")
    lines += ["", f"Build, the same {b['pool_points']} points cold: sequential (this process) "
              f"{b['sequential_s']:.1f} s, Ray with {b['workers']} workers {b['ray_s']:.1f} s: **{b['ratio']:.2f}x** "
              "(each worker builds its own NLPs: few points favour the sequential run). Cost per point on one core "
              f"(cold + neighbour re-solves, in-worker wall time): {b['core_s_per_point']:.1f} s. Projected "
              f"{b['projected_points']:,} points on {b['projected_cores']} cores: **{b['projected_s'] / 60:.0f} min** "
              f"at the measured parallel efficiency ({b['efficiency']:.2f}), {b['projected_ideal_s'] / 60:.0f} min "
              "at 1.", ""]
    return lines


def _classic_markdown(report: dict) -> list[str]:
    """The table of today's path: NLP size, first mesh, through the gate, random, warm start, baseline."""
    lines = ["| figure | " + " | ".join(r["gait"] for r in report["results"]) + " |",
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
    return lines + [""]


def add_library_arguments(parser) -> None:
    """The bench command's flags for the library rows (registered with the library commands)."""
    parser.add_argument("--library-only", action="store_true", help="only the gait library's rows")
    parser.add_argument("--no-library", action="store_true", help="skip the gait library's rows")
    parser.add_argument("--library-requests", type=int, default=20, help="random requests per gait")
    parser.add_argument("--library-dir", default=None, help="keep the benchmark's library here (resumable)")
    parser.add_argument("--library-workers", type=int, default=2, help="Ray workers of the library build")
    parser.add_argument("--pool-points", type=int, default=8, help="points built sequentially and on Ray")
    parser.add_argument("--seed", type=int, default=0, help="of the random requests")


def main_bench(args) -> int:
    cfg = BenchConfig(repeats=args.repeats, random_guesses=args.random_guesses,
                      baseline_time_limit_s=args.baseline_time_limit, intervals_per_phase=args.intervals,
                      classic=not getattr(args, "library_only", False),
                      library=not getattr(args, "no_library", False),
                      library_requests=getattr(args, "library_requests", 20),
                      library_dir=getattr(args, "library_dir", None),
                      library_workers=getattr(args, "library_workers", 2),
                      pool_points=getattr(args, "pool_points", 8), seed=getattr(args, "seed", 0))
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
