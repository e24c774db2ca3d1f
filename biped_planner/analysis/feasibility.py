"""`biped-planner feasibility`: the reachable range, measured. Every point of a speed x step-length grid is
planned (outside the configured reachable region too) and judged by the verification gate; the map is
written as JSON, a Markdown table and a figure, and the reachable region for planner.yaml is derived."""

from __future__ import annotations

import itertools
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
    from ..core.library.continuation_map import longest_run

    columns = []
    for step in sorted({p.step_length_m for p in points if p.gait == gait}):
        column = sorted((p for p in points if p.gait == gait and p.step_length_m == step), key=lambda p: p.speed_m_s)
        best = longest_run([p.verified for p in column])
        if best:
            columns.append([step, column[best[0]].speed_m_s, column[best[-1]].speed_m_s])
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


# --- the continuation map (issue 23): `biped-planner library map --doc docs` ---------------------------
@dataclass
class ContinuationCell:
    """One point of a continuation map, as rendered: how it verified, or what binds where it is refused."""

    gait: str
    profile: str
    step_length_m: float
    speed_m_s: float
    verified: bool
    code: str
    how: str  # "library entry ...", "continuation from ... in n solves", "cold", "refused", "not attempted"
    max_intervals: int
    time_s: float
    min_margin_m: float | None
    binding: str = ""  # the binding constraint line (continuation.binding) of a refused point
    edge: bool = False  # an edge probe between grid speeds (library.run_edges), not a grid point
    backoff: bool = False  # its plan was solved with joint limits backed off (GaitPlan.bound_backoff)

    @property
    def family(self) -> str:
        from ..core.continuation import binding_family

        return binding_family(self.binding) if self.binding else ""

    @property
    def weight(self) -> float | None:
        """The objective weight its plan was verified at when not the default (planner.yaml
        objective.fallback_weights), else None."""
        if not self.verified or "objective weight " not in self.how:
            return None
        return float(self.how.rsplit("objective weight ", 1)[1].split()[0])


def continuation_cells(folder: Path, grid) -> list[ContinuationCell]:
    """Every grid point of a continuation map folder (library.run_map), attempted or not, in grid order."""
    from ..core.library.continuation_map import edge_points
    from ..core.library.store import POINTS_DIR, GridPoint, LibraryEntry

    cells = []
    edges = {(p.gait, p.profile, p.step_length_m): [] for p in edge_points(folder, grid)}
    for p in edge_points(folder, grid):
        edges[(p.gait, p.profile, p.step_length_m)].append(p.speed_m_s)
    for gait in grid.gaits:
        for profile in grid.profiles:
            for step in grid.step_lengths_m:
                extra = edges.get((gait, profile, step), [])
                for speed in sorted((*grid.speeds_m_s, *extra)):
                    point = GridPoint(gait, profile, speed, step)
                    file = folder / POINTS_DIR / f"{point.key}.npz"
                    if not file.is_file():
                        cells.append(ContinuationCell(gait, profile, step, speed, False, "", "not attempted", 0,
                                                      0.0, None, "no verified neighbour to continue from"))
                        continue
                    e = LibraryEntry.read(file)
                    cells.append(ContinuationCell(gait, profile, step, speed, e.verified, e.status, e.source,
                                                  max(e.counts, default=0), e.solve_time_s,
                                                  e.metrics.get("min_margin_m"), e.binding, speed in extra,
                                                  bool(e.bound_backoff)))
    return cells


def box_of(cells: list[ContinuationCell], columns: dict[str, list[list[float]]]) -> dict[str, list[float]]:
    """planner.yaml's reachable box from the region rows: step lengths, speeds and the step periods they span
    (the periods of the verified points inside the rows, so the box never cuts a row)."""
    rows = [r for rs in columns.values() for r in rs]
    periods = [c.step_length_m / c.speed_m_s for c in cells if c.verified and any(
        r[0] == c.step_length_m and r[1] - 1e-9 <= c.speed_m_s <= r[2] + 1e-9 for r in columns.get(c.gait, []))]
    return {"step_length_m": [min(r[0] for r in rows), max(r[0] for r in rows)],
            "speed_m_s": [min(r[1] for r in rows), max(r[2] for r in rows)],
            "step_period_s": [round(min(periods), 3), round(max(periods), 3)]}


def refused_rows(cells: list[ContinuationCell]) -> dict[str, list[list]]:
    """Per gait, the refused points with their binding family: [step length, speed, family] (planner.yaml
    reachable.refused_by_profile, what an UNREACHABLE message cites)."""
    out: dict[str, list[list]] = {}
    for c in cells:
        if not c.verified and c.how != "not attempted":
            out.setdefault(c.gait, []).append([c.step_length_m, c.speed_m_s, c.family or c.code])
    return out


def fallback_rows(cells: list[ContinuationCell]) -> dict[str, list[list]]:
    """Per gait, the grid points verified only at a fallback objective weight: [step length, speed, weight]
    (planner.yaml reachable.fallback_by_profile: a request nearer one of them than any library entry tries that
    weight's continuation before the default weight's, library.map_weight_hint)."""
    out: dict[str, list[list]] = {}
    for c in cells:
        if c.weight is not None and not c.edge:
            out.setdefault(c.gait, []).append([c.step_length_m, c.speed_m_s, c.weight])
    return out


def draw_continuation_map(cells: list[ContinuationCell], columns: dict[str, list[list[float]]], path: Path) -> Path:
    """One panel per gait: verified (how: library seed or continuation), refused (binding family), region."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gaits = sorted({c.gait for c in cells}, key=GAIT_TYPES.index)
    fig, axes = plt.subplots(1, len(gaits), figsize=(6.6 * len(gaits), 7.4), squeeze=False)
    families = sorted({c.family for c in cells if not c.verified})
    markers = dict(zip(families, itertools.cycle("xv^<>sPD*hpX8d")))
    for ax, gait in zip(axes[0], gaits):
        mine = [c for c in cells if c.gait == gait]
        seeded = [c for c in mine if c.verified and not c.edge and not c.how.startswith("continuation")]
        continued = [c for c in mine if c.verified and not c.edge and c.how.startswith("continuation")]
        ax.scatter([c.step_length_m for c in seeded], [c.speed_m_s for c in seeded], c="tab:green", marker="o",
                   s=50, label=f"verified from a library entry / cold ({len(seeded)})")
        ax.scatter([c.step_length_m for c in continued], [c.speed_m_s for c in continued], c="tab:blue",
                   marker="o", s=50, label=f"verified by continuation ({len(continued)})")
        probes = [c for c in mine if c.edge and c.verified]
        if probes:
            ax.scatter([c.step_length_m for c in probes], [c.speed_m_s for c in probes], c="tab:blue", marker=".",
                       s=30, label=f"verified edge probe ({len(probes)})")
        for family in families:
            sel = [c for c in mine if not c.verified and c.family == family]
            if sel:
                ax.scatter([c.step_length_m for c in sel], [c.speed_m_s for c in sel], c="tab:red",
                           marker=markers[family], s=60, label=f"refused: {family} ({len(sel)})")
        poly = _polygon(columns.get(gait, []))
        ax.fill(poly[:, 0], poly[:, 1], color="tab:green", alpha=0.12, label="reachable region (planner.yaml)")
        ax.set_ylim(0.0, max(c.speed_m_s for c in mine) * 1.1)
        ax.set_xlabel("step length (m)")
        ax.set_ylabel("speed (m/s)")
        profile = mine[0].profile
        grid_cells = [c for c in cells if c.gait == gait and not c.edge]
        ax.set_title(f"{gait}, {profile} profile: {sum(c.verified for c in grid_cells)} of {len(grid_cells)} "
                     "grid points verified")
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2)  # below: the map stays visible
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


# What the refused points are, measured beside the map (issue 23; the commands are given). Kept with the renderer
# so that a regenerated feasibility.md keeps them; edit when a measurement is repeated.
MEASURED_NOTES = """## Why points stay refused (measured beside the map)

**Steps shorter than the foot (the 0.15 m column).** In double support the rear toe sits at x = l_f - L and the
front heel at 0 (support-heel frame, L the step length, l_f = 0.16 m the foot length), so for L < l_f the rear toe
is ahead of the front heel. The planar model is the sagittal view of legs side by side (the swing leg passes the
stance leg in every step; no collision is modelled), so overlapping feet are no collision, and the physical condition
is the ZMP inside the hull of the two contacts. The ZMP row of every support polygon is that hull
(`core/transcription.py`, `fmin` / `fmax` of its two points; the gate's samples, `core/solution.py`, the same), the
same rows as before wherever L >= l_f. Until then the row read `rear toe <= ZMP <= front heel` by point name, which
is empty for L < l_f, and the whole column was refused. The column was re-run with the hull into its own map folder
(the command above: cold seeds, then the rounds along the column) and merged into the earlier map of the other
columns with `library map --render-only --earlier docs/feasibility.json` (their NLPs are unchanged). It verified 7
of 10 points per gait, 0.1-0.9 m/s, 3-20 s each cold (three_phase 0.1 m/s: refused cold, unilateral force 10 x its
threshold, then verified by continuation from 0.2333 m/s in 7 solves); 1.0333-1.3 m/s stay refused (infeasible or
60 s time-outs cold, and by continuation from 0.9 m/s swing clearance binds, as in the 0.2056 m column above 1.03
m/s).

**Slow, long steps converge by continuation and fail the gate; neither a longer time limit nor a finer mesh cap
changes that.** The 0.1 m/s points at 0.3722-0.65 m had only been tried cold (30 s, no verified neighbour). Tried by
continuation with `--far` (from the nearest verified point, 150 s per path, 60 s per solve) they reached 0.101 m/s
and either timed out on the last step or converged and failed the gate (two_phase 0.1 m/s x 0.3722 m: contact drift
168 x its threshold; from 0.1 m/s x 0.2056 m in 5 solves, 80 s: dynamics residual 0.32, contact drift 34 mm, ZMP 57
mm outside its polygon). The same failure at 0.2333 m/s x 0.3722 m (two_phase) with the count ladder raised to 5 x
20 = 100 intervals per phase: unilateral force 0.088 body weights below zero (0.084 at 60 intervals). In each such
plan the flat support foot's toe load drops from 0.8-1.0 to 0.02 body weights within one interval 20-45 ms into the
single support, where refinement has shrunk the intervals to 0.1-1 ms, and the force interpolant overshoots below
zero: the optimum asks for a force step inside a phase that the transcription's interpolants cannot hold between
collocation points. A stricter NLP does not move it: with the minimum normal load of the collocation points raised
from 0.002 to 0.02 body weights (the gate unchanged) the toe load at 0.2333 m/s x 0.3722 m still steps from 0.99 to
0.031 within a 1 ms interval 20 ms into the single support and the interpolant reaches -0.085. Not a time limit and
not the interval count (at several of these points a plan that passes exists under another objective: next
paragraph). The same signature refuses points inside the box: two_phase 0.7667 m/s x 0.5944 m (the hole that splits
the 0.5944 m row; one direct step from 0.7667 m/s x 0.5389 m, 90 s per solve, converged: friction cone 85 x its
threshold, the rear toe load 0.69 -> 0.019 body weights within 0.1 ms at 97 % of DSP1), three_phase 0.7667 m/s x
0.5944 m with the count ladder raised to 80 intervals (friction cone 19.7 x, a normal force step of ~1.4 body
weights inside DSP2). Longer limits alone do not reach the other time-outs: three_phase 0.2333 m/s x 0.5944 m from
0.3667 m/s (420 s per path, 90 s per solve) reached 0.2411 m/s, then three time-outs of the last step.

**Several of these gate refusals are the objective's, not the robot's, and the node now plans them.** With less
weight on ZMP tracking (eq. 32: request weight w = 0.5 by default, `objective.k_zmp` = 1e4) the same paths verify.
First measured by hand (w = 0.9, `continue_to` from the same neighbour, the NLP's constraints and the gate
unchanged): 7 of the 15 points tried verified, and two_phase 0.2333 m/s x 0.3722 m also with w = 0.5 and k_zmp = 1e3.
planner.yaml `objective.fallback_weights: [0.9]` makes it the planner's rule: a request that names no weight, where
no plan at w = 0.5 passes the gate, is planned by continuation at w = 0.9 (`plan_with_library`, after the library
start and the continuation at w = 0.5; the answer's request carries w = 0.9), and the map counts such a point as
verified (cells `w 0.9`). Those points were first verified by `library map --retry-refused` over an earlier render
(the wider box's run then verified every one of them again, from the library entries and neighbours):
each of its 26 two-phase and 28 three-phase refused grid points was tried at w = 0.9 from its verified neighbours
there (at most two, planned through the shipped library), slowest first, then the neighbour rounds among them (both
runs stopped in those rounds after 73 min each, with 2 and 5 round jobs done, none verified). Verified: 7
two-phase points (0.1 m/s x 0.2611 and 0.3167 m, 0.2333 m/s x 0.3722 and 0.4278 m, 0.3667 m/s x 0.65 m, 0.7667
m/s x 0.5944 m, 1.1667 m/s x 0.4278 m) and 10 three-phase points (0.1 m/s x 0.2611 and 0.3167 m, 0.3667 m/s x 0.65
m, 0.7667 and 0.9 m/s x 0.5944 m, 1.1667 m/s x 0.2611, 0.4278 and 0.4833 m, 1.3 m/s x 0.4833 and 0.5944 m), in
11-102 s each, ZMP margins 0-46 mm. The slow long steps (0.1 m/s from 0.3722 m, 0.2333 m/s from 0.4833 m two-phase
and 0.5389 m three-phase), the fast short ones (1.03-1.3 m/s at 0.15 and 0.2056 m, 1.3 m/s x 0.2611 m) and a few
at 1.3 m/s (joint velocity, landing cone, friction, ZMP) stay refused at w = 0.9 as well, each cell's binding
naming the default weight's constraint first, then w = 0.9's.

**Joint limits overshot between collocation points.** Several refusals were a joint position limit 1.4-5.4 mrad or a
joint velocity limit 0.015-0.3 rad/s past its tolerance on the dense samples, with every collocation point inside:
the interpolants bulge past a bound the optimum rides (a straight knee, a joint at 20 rad/s), and a finer mesh does
not remove the bulge. Mesh refinement now also backs such rows off at the collocation points (docs/model.md,
joint-limit back-off; the gate unchanged). `library map --retry-refused docs/feasibility.json --retry-all-weights`
then re-tried the refused grid points at w = 0.5, 0.9 and also 1.0 (no ZMP tracking: before the back-off, a hand
measurement had verified two_phase 1.3 m/s x 0.65 m and three_phase 1.3 m/s x 0.3722 m at w = 1.0 only), the
joint-limit refusals first, then fastest first; both runs were stopped in the fast short steps, which time out at
every weight (while on two_phase 1.3 m/s x 0.2611 m and three_phase 1.3 m/s x 0.2056 m), with 4 two-phase and 6
three-phase grid points tried.
Verified, each with the back-off: two_phase 1.3 m/s x 0.4833 m and 0.65 m at w = 0.5 (velocity back-off 0.13 and
0.5 rad/s), 1.3 m/s x 0.5389 m and 0.2333 m/s x 0.4833 m at w = 0.9; three_phase 1.3 m/s x 0.3722 and 0.5389 m
(velocity back-off 0.07 and 0.24 rad/s) and 0.2333 m/s x 0.5389 m (position back-off 4.9 mrad), all at w = 0.5;
29-397 s each, ZMP margins 0.5-31 mm. The holes the edge probes had left in region rows (a refused probe between two
verified grid points: retried first, from those two) all verified: two_phase 0.2029 m/s x 0.3167 m, 0.3189 m/s x
0.4833 m, 0.7826 m/s x 0.5944 m, 0.3781 m/s x 0.65 m, three_phase 0.2773 m/s x 0.5389 m and 0.3781 m/s x 0.65 m
(68-479 s, four of them at w = 0.9, two with the back-off). No point needed w = 1.0, so `objective.fallback_weights`
stays [0.9] (each weight tried is one more failing path for a request nothing plans).
""".splitlines()


# Both profiles' pages, when the grid has the wider box around the 10 x 10 one (measured on the maps of today).
WIDER_BOX_NOTES = """## The wider box (measured beside the maps)

Around the 10 x 10 grid: speeds 0.05 and 1.5 m/s, step lengths 0.1 and 0.7 m (`--extra-speeds 0.05 1.5
--extra-steps 0.1 0.7`), both gaits; the new points' continuation paths had 45 s each (the inner grid's 90 s), so a
time-out here (3 robust, 7 paper points, `timeout` in the tables) may plan with more time. What the two maps found:
- **0.05 m/s** verifies at 0.1 and 0.15 m (step periods 2 and 3 s) in both profiles and gaits. From 0.2056 m on
  (4 s and more) the gate refuses a plan that converged: the contact drift (236-1010 x its threshold), the ZMP, the
  landing cone, the minimum normal load or the swing clearance, with a joint position limit carrying most of the
  multipliers; the longer steps behind them at 0.05 m/s have no verified neighbour and are not attempted, as they are
  at 0.1 m/s from 0.3722 m.
- **0.1 m steps** verify from 0.05 to 0.63 m/s (robust) and 0.77 m/s (paper). Faster, the swing clearance binds
  (the foot must rise 55 mm within a step of 0.13 s or less), then the friction cone; where the 0.15 m row is
  refused too (robust from 1.03 m/s, paper from 1.17 m/s) the 0.1 m points are not attempted.
- **0.7 m steps** verify from 0.37 m/s up to 1.5 m/s (two-phase robust to 1.3: the landing cone refuses 1.5); at
  0.2333 m/s the contact drift binds (413-848 x its threshold), as on the 0.65 m row.
- **1.5 m/s** verifies from 0.2611 m up in the paper profile (at 0.2056 m the swing clearance and the DSP duration
  bounds time out); with the landing cone (robust) on some longer steps only (two-phase 0.4833, 0.5389 and 0.65 m;
  three-phase 0.3722, 0.4278 and 0.5944-0.7 m): the ZMP, the friction cone and the landing cone refuse the others.
""".splitlines()


# The other profiles' maps (feasibility_<profile>.md): what differs from the default profile's.
PROFILE_NOTES = {"paper": """## The paper profile's map

The paper profile is the robust one without the landing cone (planner.yaml `profiles`), so every robust plan is a
feasible start for it: `--seed-profile paper --seed-profile robust` seeds each point from the nearest paper entry of
the shipped library, else the nearest robust one (within one library grid step), then the rounds run as for the
robust map. Requests of the paper profile are judged against these rows (planner.yaml
`reachable.region_by_profile.paper`).
""".splitlines()}


def continuation_markdown(cells: list[ContinuationCell], figures: list[str], command: str, summary: dict | None,
                          columns: dict[str, list[list[float]]], box: dict[str, list[float]],
                          notes: list[str] = MEASURED_NOTES, inner: tuple | None = None) -> str:
    """The continuation map as tables, one per gait and profile, then every refused point with its binding.
    inner: ((step lo, hi) m, (speed lo, hi) m/s), a grid inside a wider box: its coverage is given too."""
    profiles = sorted({c.profile for c in cells})
    took = (f" (its last run {summary['wall_s'] / 60:.1f} min, {summary['jobs']} jobs in {summary['rounds']} rounds)"
            if summary else "")
    work = sum(c.time_s for c in cells)  # every solve of every point, all runs (in-worker wall time)
    lines = ["# The reachable range, measured (continuation map)", "",
             f"Generated by `{command}`{took}, on this machine ({os.cpu_count()} cores shared with other jobs: "
             f"times are noisy); the points' solves took {work / 60:.1f} min in all (the sum over every point of its "
             "solves' wall time, resumed runs included: the map's build time on one worker); rendered from the map "
             "folder by `biped-planner library map --render-only --doc docs`. Profile(s): " + ", ".join(profiles)
             + ".", "",
             "How a point is planned (`biped_planner/core/library/continuation_map.py` `run_map`, "
             "`biped_planner/core/continuation.py`): "
             "a point within one library grid step of a verified entry of the shipped library starts from it (the "
             "node's library start); every point not verified then is re-solved by **continuation** from each "
             "verified grid neighbour (both directions along both axes): steps of at most 15 % in speed and step "
             "length, each from the previous step's plan, halved down to 2 % when a step does not converge; only "
             "the point itself must pass the verification gate (with mesh refinement, and where the dense samples "
             "overshoot a joint position or velocity limit between the collocation points, those rows tightened at "
             "the points: docs/model.md, joint-limit back-off; the gate is unchanged). "
             "A point refused at the default objective weight is tried again from the same starts at each of "
             "planner.yaml `objective.fallback_weights` (what the node does for a request without a weight of its "
             "own); `--retry-refused` does only that, for the points an earlier render refused, starting from their "
             "verified neighbours there (with `--retry-all-weights`, the default weight too, after a change of the "
             "planner). "
             "Rounds repeat until no point has a verified neighbour it was not tried from. For a point that stays "
             "refused, the **binding constraint**: the gate figure furthest over its threshold when its own plan "
             "converged, else the constraint family carrying the largest share of the multipliers (each row's "
             "|multiplier| x the gate's tolerance of that family) in the last plan that converged on the way.", "",
             "`--edges`: from each row's slowest (and fastest) verified speed, up to two probes 15 % further "
             "toward the refused grid point beyond it, each by continuation from the last verified one; the region "
             "rows end at the last verified probe. `--far`: each refused point that no verified grid neighbour "
             "reaches (the slow corner, diagonals, points only ever tried cold) is tried once by continuation from "
             "the verified point nearest in grid steps (log speed, log step length), and the rounds go on from what "
             "verifies. `--extra-speeds` / `--extra-steps`: values outside the grid's ranges widen the box around "
             "the same grid (its points' files are reused: a resumed run solves only the new ones). "
             "`--carry-refused`: an earlier render's refused points are stored refused, with its binding, as tried "
             "from the neighbours it verified; they are re-solved only from neighbours that verify in this run. "
             "Coverage counts grid points only. "
             "Cells: `V n` verified, at most n intervals in a phase, `L` from a library entry / `C k` by continuation "
             "in k solves, `w x` at objective weight x (planner.yaml objective.fallback_weights: no plan at the "
             "default weight passed the gate), `b` solved with joint limits backed off, then the smallest ZMP "
             "margin (mm); `R` refused, with its binding "
             "family; `-` never "
             "attempted (no verified neighbour).", ""]
    lines += [f"![continuation map]({f})" for f in figures] + [""]
    lines += notes + [""]
    for gait in sorted({c.gait for c in cells}, key=GAIT_TYPES.index):
        for profile in profiles:
            mine = [c for c in cells if c.gait == gait and c.profile == profile and not c.edge]
            probes = [c for c in cells if c.gait == gait and c.profile == profile and c.edge]
            if not mine:
                continue
            steps = sorted({c.step_length_m for c in mine})
            speeds = sorted({c.speed_m_s for c in mine})
            verified = sum(c.verified for c in mine)
            within = ""
            if inner is not None:
                (s_lo, s_hi), (v_lo, v_hi) = inner
                core = [c for c in mine if s_lo <= c.step_length_m <= s_hi and v_lo <= c.speed_m_s <= v_hi]
                n_core = sum(c.verified for c in core)
                within = (f"; inside {s_lo:g}-{s_hi:g} m x {v_lo:g}-{v_hi:g} m/s {n_core} of {len(core)} "
                          f"({n_core / len(core):.0%})") if core else ""
            lines += [f"## {gait}, {profile}: {verified} of {len(mine)} verified ({verified / len(mine):.0%}){within}",
                      "",
                      "| speed (m/s) \\ step (m) | " + " | ".join(f"{s:.3f}" for s in steps) + " |",
                      "|---|" + "---|" * len(steps)]
            for v in speeds[::-1]:
                row = []
                for s in steps:
                    c = next(q for q in mine if q.step_length_m == s and q.speed_m_s == v)
                    if c.verified:
                        how = c.how.split(" in ")[-1].split(" ")[0] if c.how.startswith("continuation") else ""
                        tag = f"C {how}" if how else ("cold" if c.how == "cold" else "L")
                        if c.weight is not None:
                            tag += f" w {c.weight:g}"
                        if c.backoff:
                            tag += " b"
                        margin = "" if c.min_margin_m is None else f", {1e3 * c.min_margin_m:.0f}"
                        row.append(f"V {c.max_intervals} {tag}{margin}")
                    elif c.how == "not attempted":
                        row.append("-")
                    else:
                        row.append(f"R {c.family}")
                lines.append(f"| {v:.3f} | " + " | ".join(row) + " |")
            lines += ["", f"Region rows (planner.yaml `reachable.region_by_profile.{profile}.{gait}`, per step length "
                          "the longest run of verified speeds): " + ", ".join(
                              f"{r[0]:.4g} m: {r[1]:.4g}-{r[2]:.4g} m/s" for r in columns.get(gait, [])) + ".", ""]
            if probes:
                lines += ["Edge probes (between grid speeds, from the row's last verified speed, 15 % per probe): "
                          + ", ".join(f"{c.speed_m_s:.4g} m/s x {c.step_length_m:.4g} m "
                                      f"{'verified' if c.verified else 'refused: ' + c.family}" for c in probes)
                          + ".", ""]
            refused = [c for c in mine + probes if not c.verified and c.how != "not attempted"]
            if refused:
                lines += ["| refused point | code | binding constraint |", "|---|---|---|"]
                lines += [f"| {c.speed_m_s:.4g} m/s x {c.step_length_m:.4g} m | {c.code or '-'} | "
                          f"{c.binding.replace('|', '/')} |" for c in refused]
                lines.append("")
    lines += [f"Reachable box (planner.yaml `reachable`): step length {box['step_length_m'][0]:g}-"
              f"{box['step_length_m'][1]:g} m, speed {box['speed_m_s'][0]:g}-{box['speed_m_s'][1]:g} m/s, step "
              f"period {box['step_period_s'][0]:g}-{box['step_period_s'][1]:g} s (the verified points inside the "
              "rows).", ""]
    return "\n".join(lines) + "\n"


def merged_cells(cells: list[ContinuationCell], earlier: Path) -> list[ContinuationCell]:
    """`cells` (a map folder's), with each point the folder never attempted, and each edge probe of a row the folder
    holds no probe of, taken from an earlier render's feasibility.json (e.g. a map re-run over one column only)."""
    old = [ContinuationCell(**c) for c in json.loads(Path(earlier).read_text())["cells"]]
    mine = {(c.gait, c.profile, c.step_length_m, c.speed_m_s): c for c in cells if c.how != "not attempted"}
    probed_rows = {(c.gait, c.profile, c.step_length_m) for c in mine.values() if c.edge}
    out = dict(mine)
    for c in old:
        key = (c.gait, c.profile, c.step_length_m, c.speed_m_s)
        if key not in mine and not (c.edge and key[:3] in probed_rows):
            out[key] = c
    for c in cells:  # never attempted anywhere
        out.setdefault((c.gait, c.profile, c.step_length_m, c.speed_m_s), c)
    return sorted(out.values(), key=lambda c: (GAIT_TYPES.index(c.gait), c.profile, c.step_length_m, c.speed_m_s))


CARRIED = "refused in an earlier render"  # the source of a refusal carried_refusals() stores


def carried_refusals(earlier: Path, grid, params) -> list:
    """`library map --carry-refused`: a refused LibraryEntry for each grid point of `grid` that an earlier render
    refused (not its edge probes), with its code, binding and time there, and `tried` = the grid neighbours it had
    verified there (run_map's rounds went on until it was tried from each of them). Stored in a map folder before
    a run, they are re-solved only from neighbours that verify in this run (a wider box around an earlier map whose
    folder is gone), not again from the ones that failed to reach them."""
    from ..core.library.store import GridPoint, LibraryEntry
    from ..core.request import validate_request

    cells = [ContinuationCell(**c) for c in json.loads(Path(earlier).read_text())["cells"]]
    old = {(c.gait, c.profile, c.speed_m_s, c.step_length_m): c for c in cells if not c.edge}
    out = []
    for gait in grid.gaits:
        for profile in grid.profiles:
            for step in grid.step_lengths_m:
                for speed in grid.speeds_m_s:
                    c = old.get((gait, profile, speed, step))
                    if c is None or c.verified or c.how == "not attempted":
                        continue
                    point = GridPoint(gait, profile, speed, step)
                    tried = tuple(n.key for n in grid.neighbours(point)
                                  if (q := old.get((n.gait, n.profile, n.speed_m_s, n.step_length_m))) is not None
                                  and q.verified)
                    out.append(LibraryEntry(point.key, validate_request(point.request(), params,
                                                                        check_reachable=False),
                                            c.code or "solver_failed", source=CARRIED, solve_time_s=c.time_s,
                                            message=f"{CARRIED}: {Path(earlier).name}", tried=tried,
                                            binding=c.binding))
    return out


RETRY_STARTS = 2  # retry_points: verified points each refused point starts from, nearest first


# A refusal whose gate figure is a joint limit's (the binding text the map writes).
JOINT_GATE_TEXTS = ("joint position limit (gate figure", "joint velocity limit (gate figure")


def retry_points(earlier: Path, grid, all_weights: bool = False) -> list[tuple]:
    """`library map --retry-refused`: (GridPoint, start GridPoints, binding) for each grid point of `grid` that an
    earlier render refused. Starts: its verified grid neighbours there, else the verified point nearest in grid
    steps (log speed, log step length); at most RETRY_STARTS, nearest first. Slowest points first.

    all_weights (`--retry-all-weights`, after a change of the planner itself): the default weight is tried again
    too (binding ""), the refused edge probes that lie between two verified grid points of their row (holes in a
    region row) are retried as well, from those two, and the order is those holes first, then the points refused by
    a joint limit's gate figure (what the joint-limit back-off acts on), then fastest first, longest step first (the
    fast rows' gate figures were 1.5-30 x their thresholds, the slow rows' 20-3000 x)."""
    from ..core.library.store import GridPoint

    cells = [ContinuationCell(**c) for c in json.loads(Path(earlier).read_text())["cells"]]
    unit = np.array(grid.log_steps())
    out = []
    for gait in grid.gaits:
        for profile in grid.profiles:
            mine = {(c.speed_m_s, c.step_length_m): c for c in cells
                    if (c.gait, c.profile) == (gait, profile) and not c.edge}
            verified = [GridPoint(gait, profile, v, s) for (v, s), c in mine.items() if c.verified]
            for step in grid.step_lengths_m:
                for speed in grid.speeds_m_s:
                    c = mine.get((speed, step))
                    if c is None or c.verified or c.how == "not attempted":
                        continue
                    point = GridPoint(gait, profile, speed, step)
                    near = [n for n in grid.neighbours(point) if n in verified]

                    def distance(q: GridPoint, here: GridPoint = point) -> float:
                        return float(np.hypot(*(np.log([q.speed_m_s / here.speed_m_s,
                                                        q.step_length_m / here.step_length_m]) / unit)))

                    starts = sorted(near or verified, key=distance)[:RETRY_STARTS]
                    out.append((point, tuple(starts), c.binding or c.code))
    if not all_weights:
        return sorted(out, key=lambda r: (r[0].speed_m_s, r[0].step_length_m))  # slowest first: most verify there
    holes = []
    for c in cells:
        if not c.edge or c.verified or c.gait not in grid.gaits or c.profile not in grid.profiles:
            continue
        row = sorted((q for q in cells if not q.edge and (q.gait, q.profile, q.step_length_m) == (
            c.gait, c.profile, c.step_length_m)), key=lambda q: q.speed_m_s)
        below = [q for q in row if q.speed_m_s < c.speed_m_s][-1:]
        above = [q for q in row if q.speed_m_s > c.speed_m_s][:1]
        if below and above and below[0].verified and above[0].verified:  # both grid points beside it verified
            starts = tuple(GridPoint(c.gait, c.profile, q.speed_m_s, q.step_length_m) for q in below + above)
            holes.append((GridPoint(c.gait, c.profile, c.speed_m_s, c.step_length_m), starts, ""))
    joint = [any(t in why for t in JOINT_GATE_TEXTS) for _, _, why in out]
    order = sorted(range(len(out)), key=lambda i: (not joint[i], -out[i][0].speed_m_s, -out[i][0].step_length_m))
    return holes + [(out[i][0], out[i][1], "") for i in order]


def write_continuation_docs(folder: Path, grid, out: Path, command: str, earlier: Path | None = None,
                            inner: tuple | None = None) -> dict:
    """Render a continuation map folder: out/feasibility.md, feasibility.json, figures/feasibility.png (for a
    profile other than planner.yaml's default, feasibility_<profile>.*); returns what planner.yaml's reachable
    section takes (box, region rows, refused points with their binding). earlier: an earlier render's
    feasibility.json filling the points the folder does not hold (merged_cells). inner: the grid inside a wider box
    (continuation_markdown)."""
    from ..core.config import load_planner

    profile = grid.profiles[0]
    stem = "feasibility" if profile == load_planner().default_profile else f"feasibility_{profile}"
    cells = continuation_cells(folder, grid)
    if earlier is not None:
        cells = merged_cells(cells, earlier)
    columns = {g: region_columns(cells, g) for g in sorted({c.gait for c in cells}, key=GAIT_TYPES.index)}
    box = box_of(cells, columns)
    figure = draw_continuation_map(cells, columns, out / "figures" / f"{stem}.png")
    summary_file = folder / "map_summary.json"
    summary = json.loads(summary_file.read_text()) if summary_file.is_file() else None
    notes = (MEASURED_NOTES if stem == "feasibility" else PROFILE_NOTES.get(profile, [])) + (
        WIDER_BOX_NOTES if inner is not None else [])
    (out / f"{stem}.md").write_text(continuation_markdown(cells, [os.path.relpath(figure, out)], command,
                                                          summary, columns, box, notes, inner))
    reachable = {"box": box, "profile": profile, "region": columns, "refused": refused_rows(cells),
                 "fallback": fallback_rows(cells)}
    (out / f"{stem}.json").write_text(json.dumps({"cells": [asdict(c) for c in cells], "reachable": reachable,
                                                      "command": command, "summary": summary,
                                                      "cpus": os.cpu_count()}, indent=1))
    return reachable


def _flow(row: list) -> str:
    return "[" + ", ".join(json.dumps(float(v) if isinstance(v, int) else v) for v in row) + "]"


def reachable_section(reachable: dict, current: dict) -> str:
    """planner.yaml's reachable section (with its comment) from a continuation map's `reachable` (see
    write_continuation_docs) for its profile, keeping `current`'s other rows (the yaml as loaded): the box
    covers both the map's rows and every region kept."""
    profile = reachable["profile"]
    box = {k: list(v) for k, v in reachable["box"].items()}
    kept = [current.get("region") or {}]
    kept += [rows for p, rows in (current.get("region_by_profile") or {}).items() if p != profile]
    for rows in (r for regions in kept for r in regions.values() if r):
        box["step_length_m"] = [min(box["step_length_m"][0], rows[0][0]), max(box["step_length_m"][1], rows[-1][0])]
        box["speed_m_s"] = [min(box["speed_m_s"][0], min(r[1] for r in rows)),
                            max(box["speed_m_s"][1], max(r[2] for r in rows))]

    def span(interval: list) -> str:
        return f"{interval[0]:g}-{interval[1]:g}"

    old_period = current.get("step_period_s", box["step_period_s"])
    box["step_period_s"] = [min(box["step_period_s"][0], old_period[0]), max(box["step_period_s"][1], old_period[1])]
    lines = [
        "# Requests outside the reachable region are refused before any solve (UNREACHABLE). The region is measured.",
        "# Each profile's rows (region_by_profile.<profile>) come from its continuation map, `biped-planner library",
        "# map --profile P --doc docs` (docs/feasibility.md for the default profile, docs/feasibility_<profile>.md for",
        f"# the others: a grid over step {span(reachable['box']['step_length_m'])} m x speed "
        f"{span(reachable['box']['speed_m_s'])} m/s, each point",
        "# from a library entry or by continuation from its verified neighbours, judged by the verification gate);",
        "# per gait and grid step length, the longest run of verified",
        "# speeds as [step length (m), slowest, fastest speed (m/s)], linear between the step lengths. `region`: a",
        "# profile without rows of its own (the earlier cold 8 x 8 map's).",
        "# The box covers every row (its step periods: those of the verified points inside the rows); the rows",
        "# decide. refused_by_profile: the map's refused points [step length (m), speed (m/s), binding constraint],",
        "# cited by an UNREACHABLE message (the refused point nearest the request). fallback_by_profile: the points",
        "# verified only at a fallback objective weight [step length (m), speed (m/s), weight]: a request naming no",
        "# weight that is nearer one of them than any library entry tries that weight's continuation right after",
        "# its library start, before the default weight's (library.map_weight_hint). Written by",
        "# biped_planner/analysis/feasibility.py (reachable_section); do not edit by hand.",
        "reachable:",
        f"  step_length_m: {_flow(box['step_length_m'])}",
        f"  speed_m_s: {_flow(box['speed_m_s'])}",
        f"  step_period_s: {_flow(box['step_period_s'])}",
        f"  clearance_height_m: {_flow(list(current.get('clearance_height_m', [0.0, 0.5])))}"
        "    # coarse: the solver is the judge of what the leg can lift",
    ]

    def block(name: str, regions: dict, indent: str) -> None:
        lines.append(f"{indent}{name}:")
        for gait, rows in regions.items():
            lines.append(f"{indent}  {gait}:")
            lines.extend(f"{indent}    - {_flow(list(r))}" for r in rows)

    if current.get("region"):
        block("region", current["region"], "  ")
    by_profile = {p: rows for p, rows in (current.get("region_by_profile") or {}).items() if p != profile}
    by_profile[profile] = {g: rows for g, rows in reachable["region"].items() if rows}
    lines.append("  region_by_profile:")
    for p, regions in by_profile.items():
        block(p, regions, "    ")
    refused = {p: rows for p, rows in (current.get("refused_by_profile") or {}).items() if p != profile}
    refused[profile] = reachable["refused"]
    lines.append("  refused_by_profile:")
    for p, regions in refused.items():
        block(p, regions, "    ")
    fallback = {p: rows for p, rows in (current.get("fallback_by_profile") or {}).items() if p != profile}
    fallback[profile] = reachable.get("fallback") or {}
    lines.append("  fallback_by_profile:")
    for p, regions in fallback.items():
        block(p, regions, "    ")
    return "\n".join(lines) + "\n"


def update_planner_yaml(path: Path, reachable: dict) -> None:
    """Replace planner.yaml's reachable section (and the comment lines right above it) with
    reachable_section's; every other line stays as it is."""
    import yaml

    text = path.read_text().splitlines(keepends=True)
    start = next(i for i, line in enumerate(text) if line.startswith("reachable:"))
    end = next((i for i in range(start + 1, len(text)) if text[i][:1] not in (" ", "\n", "")), len(text))
    while start > 0 and text[start - 1].startswith("#"):
        start -= 1
    current = yaml.safe_load("".join(text))["reachable"]
    path.write_text("".join(text[:start]) + reachable_section(reachable, current) + "".join(text[end:]))
