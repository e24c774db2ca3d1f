"""Studies that solve and record: the weight sweep (paper section 4.4) and the paper reproduction."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.config import load_paper_planner, load_robot
from ..core.errors import PlannerError
from ..core.model import BipedModel
from ..core.planner import Planner
from ..core.request import PlanRequest
from ..core.urdf import DEFAULT_JOINT_NAMES
from ..ros import conversions
from ..ros.recording import record_plan
from .bench import machine_info
from .report import fig_zmp, load_bag, plt, report_bag

WEIGHTS = (0.0, 0.25, 0.5, 0.75, 1.0)
GAITS = ("two_phase", "three_phase")
@dataclass
class Outcome:
    gait: str
    weight: float
    guess: str
    seed: int
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    objective: float | None = None
    energy_j: float | None = None
    transition_margin_m: float | None = None
    t_dsp1_s: float | None = None
    bag: str | None = None
    message: str = ""


def solve_and_record(planner: Planner, request: PlanRequest, bag_dir: Path | None) -> Outcome:
    """One solve; on success its bag (if bag_dir). Failures are outcomes, not exceptions."""
    w = planner.params.weight if request.weight is None else request.weight
    try:
        plan = planner.plan(request)
    except PlannerError as exc:
        return Outcome(request.gait_type, w, request.guess, request.seed, False, getattr(exc, "status", exc.code),
                       getattr(exc, "iterations", 0), getattr(exc, "solve_time_s", 0.0), message=str(exc))
    bag = None
    if bag_dir is not None:
        samples, traj, zmp, metrics, resolved = conversions.plan_messages(
            plan, 1, 100.0, list(DEFAULT_JOINT_NAMES), "left", "world", planner.params.friction_coefficient)
        bag = str(record_plan(bag_dir, resolved, traj, zmp, metrics, samples, "world"))
    m = plan.metrics
    return Outcome(request.gait_type, w, request.guess, request.seed, True, plan.solver.status,
                   plan.solver.iterations, plan.solver.solve_time_s, plan.solver.objective, m["energy_j"],
                   m["transition_margin_m"], m["t_dsp1_s"], bag)


def _progress(text: str) -> None:
    print(text, flush=True)


def sweep(planner: Planner, out: Path, bag_dir: Path, weights=WEIGHTS) -> list[Outcome]:
    """Both gaits for every weight: record, then energy vs w (fig. 12) and the ZMP per w (fig. 13)."""
    p = planner.params
    results = []
    for gait in GAITS:
        for w in weights:
            request = PlanRequest(gait, p.paper_speed_m_s, p.paper_step_length_m, weight=w)
            r = solve_and_record(planner, request, bag_dir)
            _progress(f"sweep {gait} w={w:g}: {r.status} ({r.iterations} it, {r.solve_time_s:.1f} s)"
                      + (f", energy {r.energy_j:.2f} J" if r.success else ""))
            results.append(r)
    out.mkdir(parents=True, exist_ok=True)
    draw_sweep(results, out)
    return results


def draw_sweep(results: list[Outcome], out: Path) -> list[Path]:
    """Fig. 12 (energy vs w) and fig. 13 (ZMP per w) from the sweep's bags."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for gait, marker in zip(GAITS, ("o-", "s-")):
        pts = [(r.weight, r.energy_j) for r in results if r.gait == gait and r.success]
        if pts:
            ax.plot(*zip(*pts), marker, label=gait)
        for r in results:
            if r.gait == gait and not r.success:
                ax.annotate(f"{gait}: no solution", (r.weight, ax.get_ylim()[0]), fontsize=7, rotation=90)
    ax.set_xlabel("weight w (eq. 32)")
    ax.set_ylabel("mechanical work per step (J)")
    ax.set_title("Energy against the weight w (paper fig. 12)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    energy_path = out / "energy_vs_weight.png"
    fig.savefig(energy_path, dpi=90)
    plt.close(fig)
    weights = sorted({r.weight for r in results})
    fig, axes = plt.subplots(len(weights), 2, figsize=(10, 2.6 * len(weights)), squeeze=False)
    for i, w in enumerate(weights):
        for j, gait in enumerate(GAITS):
            r = next((r for r in results if r.gait == gait and r.weight == w), None)
            ax = axes[i][j]
            if r is None or not r.success or not r.bag:
                ax.text(0.5, 0.5, f"{gait}, w = {w:g}: no solution\n({r.status if r else 'not run'})",
                        ha="center", va="center", transform=ax.transAxes)
                ax.set_axis_off()
                continue
            fig_zmp(load_bag(Path(r.bag)), Path(), ax=ax)
    fig.suptitle("ZMP per weight w (paper fig. 13): left two-phase, right three-phase")
    fig.tight_layout()
    zmp_path = out / "zmp_per_weight.png"
    fig.savefig(zmp_path, dpi=80)
    plt.close(fig)
    return [energy_path, zmp_path]


PROFILE_GAINS = (200.0, 400.0, 800.0, 1600.0)  # joint PD gains of the side-by-side simulations (N m/rad)
PROFILE_MASS_SCALES = (1.0, 1.05)  # simulated torso mass / Table 1's
PROFILE_SIM_STEPS = 20
PROFILE_FIGURES = ("objective", "torque_squared", "energy_j", "cost_of_transport", "peak_torque_n_m", "t_dsp1_s",
                   "min_margin_m", "transition_margin_m", "landing_cone_margin_m")


def landing_cone_margin(plan, rate_1_s: float, from_ssp_fraction: float, samples: int = 400) -> float:
    """min(swing heel height - |its horizontal speed| / rate) over the late SSP (m): >= 0 inside the robust
    profile's landing cone; for any plan (the paper profile has no such constraint)."""
    from ..core.model import POINT_NAMES

    ssp = next(ph for ph in plan.phases if ph.phase.group == "ssp")
    v = ssp.interpolate(np.linspace(from_ssp_fraction * ssp.duration, ssp.duration, samples))
    j = POINT_NAMES.index("swing_heel")
    height = np.array([float(plan.model.points(v["q"][:, k])[1, j]) for k in range(samples)])
    speed = np.array([float(plan.model.point_velocities(v["q"][:, k], v["qd"][:, k])[0, j]) for k in range(samples)])
    return float(np.min(height - np.abs(speed) / rate_1_s))


def profile_comparison(planner: Planner, profiles: tuple[str, ...] = ("paper", "robust"),
                       gains: tuple[float, ...] = PROFILE_GAINS, mass_scales: tuple[float, ...] = PROFILE_MASS_SCALES,
                       num_steps: int = PROFILE_SIM_STEPS) -> dict[str, dict]:
    """The paper case in each profile, per gait: the plan's figures and the steps it walks in MuJoCo under
    joint PD + feed-forward (biped_planner.sim) at each gain and torso mass; keyed 'gait/profile'."""
    from ..sim.reference import from_plan
    from ..sim.runner import SimConfig, simulate_reference

    p = planner.params
    cone = p.profile("robust")
    out = {}
    for gait in GAITS:
        for profile in profiles:
            key = f"{gait}/{profile}"
            try:
                plan = planner.plan(PlanRequest(gait, p.paper_speed_m_s, p.paper_step_length_m, profile=profile))
            except PlannerError as exc:
                out[key] = {"error": f"{exc.code}: {exc}"}
                _progress(f"profiles {key}: {exc.code}")
                continue
            row = {"objective": plan.solver.objective, **{k: plan.metrics[k] for k in PROFILE_FIGURES[1:-1]},
                   "landing_cone_margin_m": landing_cone_margin(plan, cone.landing_cone_rate_1_s,
                                                                cone.landing_cone_from_ssp_fraction),
                   "intervals_per_phase": list(plan.intervals_per_phase), "walked": {}}
            reference = from_plan(plan, num_steps, 100.0)
            for mass in mass_scales:
                for kp in gains:
                    run = simulate_reference(reference, SimConfig(kp_n_m_rad=kp, num_steps=num_steps,
                                                                  torso_mass_scale=mass))
                    row["walked"][f"{mass:g}/{kp:g}"] = [run.steps_walked, run.stop_reason]
            out[key] = row
            _progress(f"profiles {key}: objective {plan.solver.objective:.3f}, walked "
                      + ", ".join(f"{k} {v[0]}" for k, v in row["walked"].items()))
    return out


def profiles_markdown(comparison: dict[str, dict], num_steps: int = PROFILE_SIM_STEPS) -> list[str]:
    """The two profiles side by side on the paper case: plan figures, then closed-loop steps walked."""
    if not comparison:
        return []
    keys = [f"{g}/{prof}" for g in GAITS for prof in ("paper", "robust") if f"{g}/{prof}" in comparison]
    labels = {"objective": "objective (eq. 32)", "torque_squared": "torque-squared integral (N^2 m^2 s)",
              "energy_j": "mechanical work per step (J)", "cost_of_transport": "cost of transport",
              "peak_torque_n_m": "peak joint torque (N m)", "t_dsp1_s": "T_DSP1 (s)",
              "min_margin_m": "min ZMP margin over the step (m)",
              "transition_margin_m": "ZMP margin at DSP -> SSP (m)",
              "landing_cone_margin_m": "landing cone margin, late SSP (mm; < 0: outside the robust cone)"}
    scale = {"landing_cone_margin_m": 1e3}
    formats = {"torque_squared": "{:.1f}", "landing_cone_margin_m": "{:.1f}"}
    lines = ["## The two profiles side by side (paper case)", "",
             "`paper` is the paper's NLP (everything above); `robust`, the default of the node and the CLI, adds "
             "the landing cone of planner.yaml `profiles.robust` (docs/robustness.md): from half-way through the "
             "single support to heel strike the swing heel stays at least |its horizontal speed| / 20 s^-1 above "
             "the ground, so a timing error does not land it sliding. Both plans passed the verification gate. "
             f"Walked: steps of {num_steps} in MuJoCo under joint PD + feed-forward (`biped-planner simulate`, "
             "kd = 2 sqrt(0.1 kp)), with Table 1's torso and with a torso 5 % heavier (m1.05); bold: all of them.",
             "", f"| quantity | {' | '.join(k.replace('/', ', ') for k in keys)} |", f"|---|{'---|' * len(keys)}"]
    for field in PROFILE_FIGURES:
        cells = [_fmt(comparison[k][field] * scale.get(field, 1.0), formats.get(field, "{:.4f}"))
                 if "error" not in comparison[k] else "no plan" for k in keys]
        lines.append(f"| {labels[field]} | {' | '.join(cells)} |")
    walked = next((c["walked"] for c in comparison.values() if "walked" in c), {})
    for run in walked:
        mass, kp = run.split("/")
        cells = []
        for k in keys:
            n, reason = comparison[k]["walked"][run] if "walked" in comparison[k] else (None, "")
            cells.append("-" if n is None else f"**{n}**" if n >= num_steps else f"{n} ({reason})")
        lines.append(f"| walked, kp {kp}{' m' + mass if mass != '1' else ''} | {' | '.join(cells)} |")
    return lines + ["", "Per gain and request over the reachable range: docs/simulation.md.", ""]


def random_guess_study(planner: Planner, n: int = 10) -> list[Outcome]:
    """The paper's protocol: n seeded uniform-random initial guesses per gait (paper case)."""
    p = planner.params
    out = []
    for gait in GAITS:
        for seed in range(n):
            r = solve_and_record(planner, PlanRequest(gait, p.paper_speed_m_s, p.paper_step_length_m,
                                                      guess="random", seed=seed), None)
            _progress(f"random {gait} seed {seed}: {r.status} ({r.iterations} it, {r.solve_time_s:.1f} s)"
                      + (f", objective {r.objective:.4f}" if r.success else ""))
            out.append(r)
    return out


def _fmt(v, fmt: str = "{:.4f}") -> str:
    return "-" if v is None else fmt.format(v)


def machine() -> str:
    info = machine_info()
    return f"{info['cpu']}, {info['cores']} cores, Python {info['python']}, CasADi {info['casadi']}"


def reproduce(out: Path, bag_dir: Path, n_random: int = 10) -> Path:
    """Everything of the paper: both gaits, random guesses, sweep, figures and out/results.md."""
    t_start = time.perf_counter()
    out = Path(out)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    planner = Planner(params=load_paper_planner())  # the paper's NLP
    p = planner.params
    paper_case = {g: solve_and_record(planner, PlanRequest(g, p.paper_speed_m_s, p.paper_step_length_m), bag_dir)
                  for g in GAITS}
    model = BipedModel(load_robot())
    data = {}
    for g, r in paper_case.items():
        _progress(f"paper case {g}: {r.status} ({r.iterations} it, {r.solve_time_s:.1f} s)")
        if r.success:
            data[g] = load_bag(Path(r.bag))
            report_bag(data[g], fig_dir / g, model)
    comparison = profile_comparison(planner)
    randoms = random_guess_study(planner, n_random)
    sweep_results = sweep(planner, fig_dir, bag_dir)
    text = results_markdown(paper_case, data, randoms, sweep_results, time.perf_counter() - t_start,
                            comparison=comparison)
    path = out / "results.md"
    path.write_text(text)
    (out / "results.json").write_text(json.dumps({
        "elapsed_s": time.perf_counter() - t_start, "machine": machine(),
        "paper_case": {g: vars(r) for g, r in paper_case.items()},
        "random_guesses": [vars(r) for r in randoms], "sweep": [vars(r) for r in sweep_results],
        "profiles": comparison}, indent=1))
    return path


def differences_text(met: dict, randoms: list[Outcome], sweep_results: list[Outcome]) -> list[str]:
    """Where ours differs from the paper, and the reasons found (numbers from the same data as the table)."""
    out = ["## Where ours differs from the paper, and why", ""]
    if "two_phase" in met and "three_phase" in met:
        m2, m3 = met["two_phase"], met["three_phase"]
        out += [
            "- **Energy (eq. 31).** The paper's `power = sum_k |tau_k q_k|` multiplies torques by joint *angles*, "
            "not rates, and sums over collocation points without a time step: its unit is N m rad, it depends on "
            "N and on where each angle's zero is, so 915 J / 1040 J cannot be reproduced. We report the mechanical "
            f"work (integral of sum |u_i * joint rate_i| dt): {m2.energy:.2f} J and {m3.energy:.2f} J, a "
            f"three-/two-phase ratio of {m3.energy / m2.energy:.3f} where the paper's eq. 31 gives 1.14. The "
            f"torque-squared integral, which the optimiser minimises, is {m3.torque_squared:.1f} against "
            f"{m2.torque_squared:.1f}. "
            + (f"With our readings of the open points (friction 0.7, the desired ZMP of docs/model.md) the two gaits "
               f"cost the same work within {abs(m3.energy / m2.energy - 1):.1%}: the paper's 14 % is not confirmed."
               if abs(m3.energy / m2.energy - 1) < 0.02 else
               f"The three-phase gait costs {m3.energy / m2.energy - 1:+.1%} work."),
            f"- **T_DSP1.** {m3.t_dsp1:.4f} s ({m3.t_dsp1 / (0.25 * m3.period):.0%} of the DSP) against 0.1161 s "
            "(58 %). The optimum is local and shaped by choices the paper does not state (the desired ZMP, "
            "friction coefficient, joint limits)"
            + ("; the random starts find more than one optimum (table above)."
               if len({round(r.objective, 3) for r in randoms if r.success and r.gait == "three_phase"}) > 1
               else "."),
            f"- **ZMP margin at DSP -> SSP.** Three-phase {m3.transition_margin:.4f} m, as the paper's 0.053 m "
            "(one third of the foot). Two-phase: "
            f"{m2.transition_margin:.4f} m; the polygons meet in the heel point only, so this margin is at most 0 "
            "by definition, and the one-sided ZMP values sit within "
            f"{abs(m2.transition_margin) * 1000:.0f} mm of that point (the paper draws it on the point: 0).",
            f"- **Hip height.** Between {m2.hip_height_min:.3f} and {m2.hip_height_max:.3f} m (two-phase), "
            f"{m3.hip_height_min:.3f} and {m3.hip_height_max:.3f} m (three-phase); the maximum is the straight-leg "
            "hip height (0.612 m): the support knee reaches its limit 0 (the singular, straight knee the paper "
            "describes) and the hip draws an arc over it during the SSP (figures below).",
        ]
    ok = [r for r in sweep_results if r.success]
    for gait in GAITS:
        pts = sorted((r.weight, r.energy_j) for r in ok if r.gait == gait)
        if len(pts) >= 2:
            falls = all(b[1] <= a[1] + 1e-6 for a, b in zip(pts, pts[1:]))
            out.append(f"- **Sweep, {gait}.** Work {' -> '.join(f'{e:.2f}' for _, e in pts)} J for w = "
                       f"{', '.join(f'{w:g}' for w, _ in pts)}: "
                       + ("falls as w grows, as in the paper." if falls else "not monotonic in w, unlike the paper."))
    failed = [r for r in sweep_results if not r.success]
    two_w1 = next((r for r in sweep_results if r.gait == "two_phase" and r.weight == 1.0), None)
    if two_w1 is not None and two_w1.success:
        out.append("- **Sweep, w = 1.** The paper's two-phase gait did not converge at w = 1; ours did, with exact "
                   "derivatives (the ZMP then no longer follows the reference, see the ZMP figure per w).")
    if failed:
        listed = ", ".join(f"{r.gait} w={r.weight:g} ({r.status})" for r in failed)
        out.append(f"- Sweep points without a solution: {listed}.")
    rs = [r for r in randoms if r.success]
    if rs:
        out.append(f"- **Solver effort.** {len(rs)} of {len(randoms)} random starts converged, median "
                   f"{np.median([r.iterations for r in rs]):.0f} iterations; the paper averaged 593 (two-phase) and "
                   "1782 (three-phase) iterations with numerical derivatives. Times are of this machine (above), "
                   "not the paper's i7-8550U laptop.")
    return out + [""]


def rewrite_results(out: Path) -> Path:
    """results.md again from results.json and the recorded bags (no solving), e.g. after a text change."""
    out = Path(out)
    saved = json.loads((out / "results.json").read_text())
    paper_case = {g: Outcome(**r) for g, r in saved["paper_case"].items()}
    data = {g: load_bag(Path(r.bag)) for g, r in paper_case.items() if r.success}
    text = results_markdown(paper_case, data, [Outcome(**r) for r in saved["random_guesses"]],
                            [Outcome(**r) for r in saved["sweep"]], saved["elapsed_s"], saved.get("machine"),
                            saved.get("profiles"))
    path = out / "results.md"
    path.write_text(text)
    return path


def results_markdown(paper_case: dict, data: dict, randoms: list[Outcome], sweep_results: list[Outcome],
                     elapsed_s: float, machine_text: str | None = None, comparison: dict | None = None) -> str:
    """The comparison table and its notes; every number comes from the bags' metrics or the outcomes."""
    lines = ["# Reproducing Liu et al. 2021: results", "",
             f"Generated by `biped-planner reproduce` on {machine_text or machine()} in {elapsed_s / 60:.1f} min. "
             "Every number of ours below is read from the recorded bags (`GaitMetrics`) or the solver outcomes; "
             "figures are in `figures/`. Every plan counted as a solution passed the verification gate "
             "(`planner.yaml` `verification:`, on the dense resampling) after mesh refinement; iterations and "
             "solve times add up all refinement rounds.", "",
             "## Paper case (step length 0.4095 m, speed 0.5119 m/s, w = 0.5, default initial guess)", "",
             "| quantity | paper two-phase | ours two-phase | paper three-phase | ours three-phase |",
             "|---|---|---|---|---|"]
    met = {g: d.metrics for g, d in data.items()}

    def ours(g, field, fmt="{:.4f}"):
        return _fmt(getattr(met[g], field), fmt) if g in met else "no solution"

    def mesh(g):
        return ", ".join(str(n) for n in met[g].intervals_per_phase) if g in met else "no solution"

    e2 = met["two_phase"].energy if "two_phase" in met else None
    e3 = met["three_phase"].energy if "three_phase" in met else None
    rows = [
        ("T_DSP1 (s)", "- (0.2, whole DSP)", ours("two_phase", "t_dsp1"), "0.1161", ours("three_phase", "t_dsp1")),
        ("T_DSP1 / T_DSP", "-", "1", "0.58", _fmt(met["three_phase"].t_dsp1 / (0.25 * met["three_phase"].period),
                                                  "{:.2f}") if "three_phase" in met else "-"),
        ("ZMP margin at DSP -> SSP (m)", "0", ours("two_phase", "transition_margin"), "0.053",
         ours("three_phase", "transition_margin")),
        ("min ZMP margin over the step (m)", "-", ours("two_phase", "min_margin"), "-",
         ours("three_phase", "min_margin")),
        ("energy, eq. 31 (J)", "915", "not reproducible", "1040", "not reproducible"),
        ("mechanical work per step (J)", "-", ours("two_phase", "energy", "{:.2f}"), "-",
         ours("three_phase", "energy", "{:.2f}")),
        ("energy ratio gait2 / gait1", "1.14 (eq. 31)", "", "", _fmt(e3 / e2 if e2 and e3 else None, "{:.3f}")),
        ("torque-squared integral (N^2 m^2 s)", "-", ours("two_phase", "torque_squared", "{:.1f}"), "-",
         ours("three_phase", "torque_squared", "{:.1f}")),
        ("cost of transport", "-", ours("two_phase", "cost_of_transport"), "-",
         ours("three_phase", "cost_of_transport")),
        ("hip height min / max (m)", "cycloid-like arc",
         f"{ours('two_phase', 'hip_height_min')} / {ours('two_phase', 'hip_height_max')}", "cycloid-like arc",
         f"{ours('three_phase', 'hip_height_min')} / {ours('three_phase', 'hip_height_max')}"),
        ("iterations (default guess)", "593 (mean of 10 random)", ours("two_phase", "iterations", "{}"),
         "1782 (mean of 10 random)", ours("three_phase", "iterations", "{}")),
        ("solve time (s)", "181 (i7-8550U, MATLAB, numerical derivatives)", ours("two_phase", "solve_time", "{:.2f}"),
         "546", ours("three_phase", "solve_time", "{:.2f}")),
        ("dynamics residual, dense (rel.)", "-", ours("two_phase", "max_dynamics_residual", "{:.1e}"), "-",
         ours("three_phase", "max_dynamics_residual", "{:.1e}")),
        ("mesh: intervals per phase (refined until the gate passes)", "20 per phase",
         mesh("two_phase"), "20 per phase", mesh("three_phase")),
    ]
    lines += [f"| {' | '.join(r)} |" for r in rows]
    lines += ["", "## The paper's protocol: 10 random initial guesses per gait", "",
              "| gait | converged | iterations median / max | solve time median / max (s) | optimal costs min / max | "
              "distinct optima (to 1e-3) |", "|---|---|---|---|---|---|"]
    for g in GAITS:
        rs = [r for r in randoms if r.gait == g]
        ok = [r for r in rs if r.success]
        if ok:
            it = np.array([r.iterations for r in ok])
            ts = np.array([r.solve_time_s for r in ok])
            obj = np.array([r.objective for r in ok])
            distinct = len(np.unique(np.round(obj, 3)))
            lines.append(f"| {g} | {len(ok)} / {len(rs)} | {np.median(it):.0f} / {it.max()} | {np.median(ts):.1f} / "
                         f"{ts.max():.1f} | {obj.min():.4f} / {obj.max():.4f} | {distinct} |")
        else:
            lines.append(f"| {g} | 0 / {len(rs)} | - | - | - | - |")
    failures = sorted({r.status for r in randoms if not r.success})
    if failures:
        lines += ["", f"Failed random starts ended with: {', '.join(failures)}."]
    lines += ["", "## Weight sweep (paper section 4.4)", "", "| w | two-phase work (J) | two-phase ZMP margin (m) | "
              "three-phase work (J) | three-phase ZMP margin (m) |", "|---|---|---|---|---|"]
    for w in sorted({r.weight for r in sweep_results}):
        cells = [f"{w:g}"]
        for g in GAITS:
            r = next(r for r in sweep_results if r.gait == g and r.weight == w)
            cells += ([_fmt(r.energy_j, "{:.2f}"), _fmt(r.transition_margin_m)] if r.success
                      else [f"no solution ({r.status})", "-"])
        lines.append(f"| {' | '.join(cells)} |")
    lines += ["", "![energy vs w](figures/energy_vs_weight.png)", "", "![ZMP per w](figures/zmp_per_weight.png)", ""]
    lines += differences_text(met, randoms, sweep_results)
    lines += profiles_markdown(comparison or {})
    for g in data:
        lines += [f"## Figures: {g}", ""]
        for name, caption in (("joint_angles", "joint angles (paper figs. 3, 7)"),
                              ("joint_velocities", "joint velocities (figs. 4, 8)"),
                              ("stick_diagram", "stick diagram with the clearance curve (figs. 5, 9)"),
                              ("hip_height", "hip height (figs. 6, 10)"), ("zmp", "ZMP (fig. 11)"),
                              ("torques_forces", "torques and ground reactions with friction cones")):
            lines += [f"![{g} {caption}](figures/{g}/{name}.png)", ""]
    return "\n".join(lines) + "\n"
