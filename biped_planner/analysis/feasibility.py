"""`biped-planner feasibility`: the reachable range, measured. Every point of a speed x step-length grid is
planned (outside the configured reachable region too) and judged by the verification gate; the map is
written as JSON, a Markdown table and a figure, and the reachable region for planner.yaml is derived."""

from __future__ import annotations

import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..core.errors import PlannerError, SolverFailedError, VerificationError
from ..core.gaits import GAIT_TYPES

DEFAULT_STEP_LENGTHS_M = tuple(float(v) for v in np.round(np.linspace(0.15, 0.65, 8), 4))
DEFAULT_SPEEDS_M_S = tuple(float(v) for v in np.round(np.linspace(0.1, 1.3, 8), 4))


@dataclass
class MapPoint:
    """The outcome of one grid point."""

    gait: str
    step_length_m: float
    speed_m_s: float
    converged: bool
    verified: bool
    code: str  # "success" or the PlannerError code
    intervals_per_phase: list[int]
    iterations: int
    time_s: float
    min_margin_m: float | None
    objective: float | None
    message: str = ""


_worker_planner = None


def _plan_point(gait: str, step: float, speed: float, max_time_s: float) -> MapPoint:
    """Plan one grid point in a worker process (its own Planner, NLPs cached across points)."""
    global _worker_planner
    from ..core.config import load_paper_planner
    from ..core.planner import Planner
    from ..core.request import PlanRequest

    if _worker_planner is None:
        _worker_planner = Planner(params=load_paper_planner(), ipopt_options={"ipopt.max_wall_time": max_time_s})
    t0 = time.perf_counter()
    try:
        plan = _worker_planner.plan(PlanRequest(gait, speed, step), check_reachable=False)
        return MapPoint(gait, step, speed, True, True, "success", list(plan.intervals_per_phase),
                        plan.solver.iterations, time.perf_counter() - t0, plan.metrics["min_margin_m"],
                        plan.solver.objective)
    except VerificationError as exc:
        return MapPoint(gait, step, speed, True, False, exc.code, list(exc.intervals_per_phase), -1,
                        time.perf_counter() - t0, None, None, "; ".join(exc.failures))
    except SolverFailedError as exc:
        return MapPoint(gait, step, speed, False, False, exc.code, [], exc.iterations, time.perf_counter() - t0,
                        None, None, exc.status)
    except PlannerError as exc:
        return MapPoint(gait, step, speed, False, False, exc.code, [], -1, time.perf_counter() - t0, None, None,
                        str(exc))


def feasibility_map(step_lengths: tuple[float, ...] = DEFAULT_STEP_LENGTHS_M,
                    speeds: tuple[float, ...] = DEFAULT_SPEEDS_M_S, gaits: tuple[str, ...] = GAIT_TYPES,
                    workers: int = 2, max_time_s: float = 40.0, progress=print) -> list[MapPoint]:
    """Plan every grid point (worker processes, one Planner each); points in grid order."""
    jobs = [(g, s, v) for g in gaits for s in step_lengths for v in speeds]
    done: dict[tuple, MapPoint] = {}
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(_plan_point, g, s, v, max_time_s): (g, s, v) for g, s, v in jobs}
        for f in as_completed(futures):
            point = f.result()
            done[futures[f]] = point
            progress(f"[{len(done)}/{len(jobs)} {time.perf_counter() - t0:6.0f} s] {point.gait} step "
                     f"{point.step_length_m:.3f} m speed {point.speed_m_s:.3f} m/s: {point.code} "
                     f"({point.time_s:.1f} s, mesh {point.intervals_per_phase})")
    return [done[j] for j in jobs]


def region_columns(points: list[MapPoint], gait: str) -> list[list[float]]:
    """The verified region of a gait as columns [step length, slowest, fastest verified speed]: per step
    length, the contiguous run of verified speeds that holds the most points (planner.yaml's format)."""
    columns = []
    for step in sorted({p.step_length_m for p in points if p.gait == gait}):
        column = sorted((p for p in points if p.gait == gait and p.step_length_m == step), key=lambda p: p.speed_m_s)
        runs, current = [], []
        for p in column:
            if p.verified:
                current.append(p)
            elif current:
                runs.append(current)
                current = []
        if current:
            runs.append(current)
        if runs:
            best = max(runs, key=len)
            columns.append([step, best[0].speed_m_s, best[-1].speed_m_s])
    return columns


def _polygon(columns: list[list[float]]) -> np.ndarray:
    """Columns as a closed outline for drawing (lower ends, then upper ends reversed)."""
    if not columns:
        return np.full((1, 2), np.nan)
    return np.array([[s, lo] for s, lo, _ in columns] + [[s, hi] for s, _, hi in columns[::-1]])


def draw_map(points: list[MapPoint], path: Path) -> Path:
    """One panel per gait: verified / converged but refused by the gate / not converged, with the mesh."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gaits = sorted({p.gait for p in points}, key=GAIT_TYPES.index)
    fig, axes = plt.subplots(1, len(gaits), figsize=(6.2 * len(gaits), 5.2), squeeze=False)
    styles = {"verified": ("tab:green", "o"), "refused by the gate": ("tab:orange", "s"),
              "not converged": ("tab:red", "x")}
    for ax, gait in zip(axes[0], gaits):
        mine = [p for p in points if p.gait == gait]
        for label, (color, marker) in styles.items():
            sel = [p for p in mine if (p.verified if label == "verified" else
                                       (p.converged and not p.verified) if label == "refused by the gate"
                                       else not p.converged)]
            ax.scatter([p.step_length_m for p in sel], [p.speed_m_s for p in sel], c=color, marker=marker, s=60,
                       label=f"{label} ({len(sel)})")
        for p in mine:
            if p.verified:
                ax.annotate(str(max(p.intervals_per_phase)), (p.step_length_m, p.speed_m_s), fontsize=7,
                            xytext=(4, 4), textcoords="offset points")
        poly = _polygon(region_columns(points, gait))
        ax.fill(poly[:, 0], poly[:, 1], color="tab:green", alpha=0.12, label="reachable region (planner.yaml)")
        steps = np.linspace(min(p.step_length_m for p in mine), max(p.step_length_m for p in mine), 50)
        for period in (0.4, 2.0):
            ax.plot(steps, steps / period, "k:", lw=0.8)
            ax.annotate(f"T = {period} s", (steps[-1], steps[-1] / period), fontsize=7)
        ax.set_ylim(0.0, max(p.speed_m_s for p in mine) * 1.08)
        ax.set_xlabel("step length (m)")
        ax.set_ylabel("speed (m/s)")
        ax.set_title(f"{gait}: verified plans (label: largest intervals per phase)")
        ax.legend(fontsize=7, loc="upper left")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def markdown(points: list[MapPoint], figure: str, commands: list[tuple[str, float]]) -> str:
    """The map as tables, one per gait: a cell per grid point."""
    ran = "; ".join(f"`{c}` ({w / 60:.1f} min)" for c, w in commands)
    lines = ["# The reachable range, measured", "",
             f"Generated by {ran} on this machine ({os.cpu_count()} cores, other jobs running: times are noisy, "
             "and a point whose solves exceed the time limit counts as not converged). Every grid point is "
             "planned from the default guess with mesh refinement and judged by the verification gate (`planner.yaml`, "
             "`verification`). Cells: `V n` verified with at most n intervals in a phase, then solve time (s) and "
             "the smallest ZMP margin over the step (mm); `G` converged but refused by the gate; `F` not converged "
             "(or time limit). The `reachable: region:` of `planner.yaml` is derived from this map: per step "
             "length, the longest run of verified speeds (linear between the measured step lengths).", "",
             f"![feasibility map]({figure})", ""]
    for gait in sorted({p.gait for p in points}, key=GAIT_TYPES.index):
        mine = [p for p in points if p.gait == gait]
        steps = sorted({p.step_length_m for p in mine})
        speeds = sorted({p.speed_m_s for p in mine})
        verified = sum(p.verified for p in mine)
        lines += [f"## {gait}: {verified} of {len(mine)} verified", "",
                  "| speed (m/s) \\ step (m) | " + " | ".join(f"{s:.3f}" for s in steps) + " |",
                  "|---|" + "---|" * len(steps)]
        for v in speeds[::-1]:
            cells = []
            for s in steps:
                p = next(q for q in mine if q.step_length_m == s and q.speed_m_s == v)
                if p.verified:
                    cells.append(f"V {max(p.intervals_per_phase)}, {p.time_s:.1f} s, {1e3 * p.min_margin_m:.0f}")
                else:
                    cells.append(f"{'G' if p.converged else 'F'} ({p.time_s:.0f} s)")
            lines.append(f"| {v:.3f} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines) + "\n"


def main_feasibility(args) -> int:
    """CLI entry: run the map, write JSON / Markdown / figure, print the region for planner.yaml."""
    out = Path(args.out)
    t0 = time.perf_counter()
    steps = tuple(args.step_lengths) if args.step_lengths else DEFAULT_STEP_LENGTHS_M
    speeds = tuple(args.speeds) if args.speeds else DEFAULT_SPEEDS_M_S
    points = feasibility_map(steps, speeds, tuple(args.gait or GAIT_TYPES), args.workers, args.max_time,
                             progress=lambda s: print(s, file=sys.stderr, flush=True))
    wall = time.perf_counter() - t0
    command = f"biped-planner feasibility --out {args.out} --max-time {args.max_time:g}" + "".join(
        f" --gait {g}" for g in (args.gait or ()))
    commands = [(command, wall)]
    if args.merge:  # keep the other gaits' points of an earlier run (its own command and time)
        earlier = json.loads(Path(args.merge).read_text())
        ran = {p.gait for p in points}
        points = [MapPoint(**d) for d in earlier["points"] if d["gait"] not in ran] + points
        commands = [tuple(c) for c in earlier.get("commands", [])] + commands
    figure = draw_map(points, out / "figures" / "feasibility.png")
    regions = {g: region_columns(points, g) for g in sorted({p.gait for p in points}, key=GAIT_TYPES.index)}
    (out / "feasibility.json").write_text(json.dumps({"points": [asdict(p) for p in points], "regions": regions,
                                                      "commands": commands, "cpus": os.cpu_count()}, indent=1))
    (out / "feasibility.md").write_text(markdown(points, os.path.relpath(figure, out), commands))
    print(json.dumps(regions))
    return 0
