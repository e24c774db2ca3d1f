"""Walks in closed loop, and `biped-planner walk-study`: docs/walking.md (plans, gate figures, figures, MuJoCo).

A walk is simulated from standing still at its first sample, tracked with joint PD + feed-forward through its
whole length, then its last posture is held for HOLD_S; it "stood" when it did not fall and the base is at rest
over the last second of the hold.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..core.walk import WalkPlan, WalkRequest, WalkSegment
from .reference import Reference, from_walk
from .runner import SimConfig, SimRun, simulate_reference

HOLD_S = 2.0  # the last posture held after a walk (s)
REST_WINDOW_S = 1.0  # "at rest": over the last second of the hold ...
REST_TRAVEL_M = 0.005  # ... the base moves less than this (x and z range, m) ...
REST_PITCH_RAD = 0.01  # ... and the torso pitch changes less than this (rad)
REQUIRED_GAINS = (800.0, 1600.0)  # N m/rad: must walk and stand (docs/robustness.md: no uniform PD below ~310)
REPORTED_GAINS = (200.0, 400.0)  # reported, not required
TORSO_MASS_SCALES = (0.95, 1.0, 1.05)
KD_INERTIA_KG_M2 = 0.1  # Kd = 2 sqrt(0.1 Kp)


@dataclass
class WalkSimResult:
    """One closed-loop run of a walk."""

    kp_n_m_rad: float
    torso_mass_scale: float
    walked: bool  # tracked the whole walk and its hold without a fall
    stood: bool  # walked, and at rest at the end
    stop_reason: str
    t_stop_s: float
    final_base_speed_m_s: float  # largest over the last REST_WINDOW_S
    final_travel_m: float  # base x / z range over the last REST_WINDOW_S
    final_pitch_range_rad: float


# The sample rate's section: its figures are made by `walk-study --variants` (sim/walk_variants.py); shown always.
SAMPLE_RATE_NOTES = """### Sample rate and model variants

Walks are published at planner.yaml `walk.sample_rate_hz` (the node's `walk_sample_rate_hz`), 200 Hz; single plans
at the node's `sample_rate_hz`, 100 Hz. Where contacts switch, a plan's accelerations and torques jump, and the
cubic Hermite interpolation of its samples (what the simulation does between points, as a spline-interpolating
controller would) misses the plan's own joint velocity around each jump; at Kp 800 that miss is a spurious damping
torque. How far, per rate, and how three-phase 'speeding up' fares in MuJoCo at 100 and 200 Hz under variants of the
model and the simulation (torso mass, physics step, contact time constant): [walking/variants.md](walking/variants.md),
made by `biped-planner walk-study --variants --out docs` (today's figures; 200 Hz was chosen when that walk fell at
Kp 800 at 100 Hz, this page's git history)."""


def standing_at_end(run: SimRun) -> tuple[float, float, float]:
    """Over the last REST_WINDOW_S of a run: largest base speed (m/s), base travel (larger of the x and z ranges,
    m) and torso pitch range (rad)."""
    last = run.t >= run.t[-1] - REST_WINDOW_S
    speed = float(np.max(np.hypot(run.qvel[last, 0], run.qvel[last, 1])))
    travel = float(np.max(np.ptp(run.qpos[last, :2], axis=0)))
    pitch = float(np.ptp(run.qpos[last, 2]))
    return speed, travel, pitch


def simulate_walk(ref: Reference, config: SimConfig) -> tuple[WalkSimResult, SimRun]:
    """Track a walk's reference (with its hold) from standing still; did it walk, did it stand at the end?"""
    run = simulate_reference(ref, config)
    speed, travel, pitch = standing_at_end(run)
    walked = not run.fell
    stood = walked and travel < REST_TRAVEL_M and pitch < REST_PITCH_RAD
    return WalkSimResult(config.kp_n_m_rad, config.torso_mass_scale, walked, stood, run.stop_reason, run.t_stop_s,
                         speed, travel, pitch), run


# --- the study -------------------------------------------------------------------------------------------
# The walk, and walks that speed up and slow down over the reachable region (m/s, m, steps).
STUDY_WALKS: tuple[tuple[str, tuple[tuple[float, float, int], ...]], ...] = (
    ("paper case, then faster", ((0.5119, 0.4095, 4), (0.62, 0.45, 4))),
    ("speeding up", ((0.45, 0.4, 3), (0.7, 0.5, 3))),
    ("slowing down", ((0.75, 0.5, 3), (0.5, 0.4, 3))),
    ("three segments", ((0.5, 0.4, 2), (0.6, 0.45, 2), (0.5, 0.4, 2))),
    ("one segment", ((0.55, 0.42, 4),)),
)


def _figures(walk: WalkPlan, out: Path, stem: str, rate_hz: float) -> list[str]:
    """Stick diagram, joint angles and efforts with step boundaries, ZMP in the support polygon."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..core.urdf import DEFAULT_JOINT_NAMES

    s = walk.samples(rate_hz, list(DEFAULT_JOINT_NAMES))
    boundaries = np.cumsum([0.0] + [st.plan.period_s for st in walk.steps])
    names = []
    fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=True)
    for j, name in enumerate(s.joint_names):
        axes[0].plot(s.t, s.positions[j], lw=1.0, label=name)
        axes[1].plot(s.t, s.efforts[j], lw=1.0, label=name)
    axes[0].set(ylabel="joint angle (rad)", title="joint angles (step boundaries dotted)")
    axes[1].set(ylabel="effort (N m)", title="feed-forward efforts")
    axes[2].fill_between(s.t, s.support_min_x, s.support_max_x, color="0.85", step="mid", label="support polygon")
    axes[2].plot(s.t, s.zmp_x, color="k", lw=1.0, label="ZMP")
    axes[2].set(xlabel="t (s)", ylabel="x (m)", title="ZMP inside the support polygon")
    for ax in axes:
        for b in boundaries:
            ax.axvline(b, color="0.6", lw=0.6, ls=":")
        ax.legend(fontsize=7, ncol=3, loc="upper left")
    fig.tight_layout()
    names.append(f"{stem}_joints.png")
    fig.savefig(out / names[-1], dpi=80)
    plt.close(fig)
    # Stick diagram from the sampled link angles (planned points, world frame).
    fig, ax = plt.subplots(figsize=(14, 4))
    t_all, x0 = 0.0, 0.0
    for k, st in enumerate(walk.steps):
        plan = st.plan
        times = np.linspace(0.0, plan.period_s, max(3, int(plan.period_s / 0.1)))
        pts = plan.sample(times).points  # (2, 10, n): model POINT_NAMES, labels of the step's start, step frame
        support, swing = ("tab:blue", "tab:red") if k % 2 == 0 else ("tab:red", "tab:blue")
        for i in range(times.size):
            p = pts[:, :, i]
            for chain, colour in (([1, 0, 2, 1], support), ([2, 3, 4], support), ([4, 6, 7], swing),
                                  ([7, 8, 9, 7], swing), ([4, 5], "0.3")):
                ax.plot(p[0, chain] + x0, p[1, chain], color=colour, lw=0.6, alpha=0.7)
        x0 += plan.request.landing_distance_m
        t_all += plan.period_s
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_aspect("equal")
    ax.set(xlabel="x (m)", ylabel="z (m)", title="planned stick diagram, standing to standing, every 0.1 s")
    fig.tight_layout()
    names.append(f"{stem}_stick.png")
    fig.savefig(out / names[-1], dpi=80)
    plt.close(fig)
    return names


def run_study(out: Path, gaits: tuple[str, ...] = ("two_phase", "three_phase"), rate_hz: float | None = None,
              walks: tuple = STUDY_WALKS, progress=print) -> dict[str, Any]:
    """Plan every study walk per gait (the node's way: periodic steps from the gait library), check, simulate;
    rate_hz None: the walks' default (planner.yaml walk.sample_rate_hz)."""
    from ..core.answer import plan_with_library
    from ..core.library.lookup import load_library
    from ..core.planner import Planner
    from ..core.walk import plan_walk

    out = Path(out)
    (out / "walking").mkdir(parents=True, exist_ok=True)
    planner = Planner()
    library = load_library("default", planner.robot, planner.params).library
    rate_hz = planner.params.walk.sample_rate_hz if rate_hz is None else rate_hz

    def periodic(r):
        found = plan_with_library(planner, library, r)
        return found.plan, found.answer_path

    rows: list[dict[str, Any]] = []
    for gait in gaits:
        for label, segments in walks:
            request = WalkRequest(gait, tuple(WalkSegment(v, s, n) for v, s, n in segments))
            stem = f"{gait}_{label.replace(' ', '_').replace(',', '')}"
            progress(f"[walk-study] {gait}: {label}")
            t0 = time.perf_counter()
            try:
                walk = plan_walk(planner, request, periodic=periodic)
            except Exception as exc:  # a PlannerError: reported in the table, the study goes on
                rows.append({"gait": gait, "label": label, "segments": segments, "error": f"{type(exc).__name__}: "
                             f"{str(exc)[:300]}", "plan_time_s": time.perf_counter() - t0})
                (out / "walking" / "study.json").write_text(json.dumps(rows, indent=1, default=float))
                continue
            plan_time = time.perf_counter() - t0
            figures = _figures(walk, out / "walking", stem, rate_hz)
            ref = from_walk(walk, rate_hz, hold_s=HOLD_S)
            sims = []
            for kp in REQUIRED_GAINS:
                for scale in TORSO_MASS_SCALES:
                    cfg = SimConfig(kp_n_m_rad=kp, kd_inertia_kg_m2=KD_INERTIA_KG_M2, torso_mass_scale=scale,
                                    rate_hz=rate_hz)
                    sims.append(dataclasses.asdict(simulate_walk(ref, cfg)[0]) | {"required": True})
            for kp in REPORTED_GAINS:
                cfg = SimConfig(kp_n_m_rad=kp, kd_inertia_kg_m2=KD_INERTIA_KG_M2, rate_hz=rate_hz)
                sims.append(dataclasses.asdict(simulate_walk(ref, cfg)[0]) | {"required": False})
            rows.append({"gait": gait, "label": label, "segments": segments, "plan_time_s": plan_time,
                         "summary": walk.summary(), "figures": figures, "sims": sims,
                         "duration_s": walk.duration_s, "anchors": anchor_stability(walk, rate_hz)})
            (out / "walking" / "study.json").write_text(json.dumps(rows, indent=1, default=float))
    return {"rows": rows, "rate_hz": rate_hz}


def anchor_stability(walk: WalkPlan, rate_hz: float) -> list[dict[str, Any]]:
    """Per periodic plan of the walk (its anchors), the spectral radius of the step-to-step map at each required
    gain (sim.returnmap, torso mass nominal): above 1, an error the transient steps leave grows step by step."""
    from .returnmap import plan_return_map

    out = {}
    for plan in walk.periodic_plans:
        key = (plan.request.speed_m_s, plan.request.step_length_m)
        if key in out:  # a segment that comes back (e.g. 0.5 -> 0.6 -> 0.5 m/s) plans the same step
            continue
        radii = {f"{kp:g}": plan_return_map(plan, SimConfig(kp_n_m_rad=kp, kd_inertia_kg_m2=KD_INERTIA_KG_M2,
                                                             rate_hz=rate_hz)).spectral_radius
                 for kp in REQUIRED_GAINS}
        out[key] = {"speed_m_s": key[0], "step_length_m": key[1], "spectral_radius": radii}
    return list(out.values())


def _fmt(v: float | None, f: str = "{:.2g}") -> str:
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f.format(v)


def markdown(report: dict[str, Any], command: str) -> str:
    """docs/walking.md from run_study's report."""
    rows = report["rows"]
    lines = [
        "# Walks: from standing, through speed changes, to standing",
        "",
        f"Generated by `{command}` (plans through the gait library, as the node plans them; closed loop in MuJoCo).",
        "",
        "A walk is one trajectory: an **initiation** step (standing, both feet flat side by side, at rest -> the "
        "first segment's periodic state at toe-off), each segment's periodic step repeated, a **transition** "
        "step between segments (two, through a periodic state half-way, when speed or step length change by more "
        "than planner.yaml `walk.max_change_per_transition`), and a **termination** step (the last periodic state "
        "-> the swing foot down flat `walk.termination_step_fraction` of a step length ahead of the support foot, "
        "then a standing phase of `walk.termination_stand_duration_s` in which the centre of mass settles over the "
        "feet, at rest). A walk starts into and stops from periodic walking at most "
        "`walk.max_start_stop_speed_m_s` fast, and stops from steps at most `walk.max_stop_step_length_m` long: "
        "a faster or longer-stepped end segment is left through a transition to such a stop anchor. Every step is "
        "its own NLP with the "
        "periodic step's model, contacts, ZMP, friction, clearance, joint limits and landing cone, boundary states "
        "in place of periodicity, and passes the same verification gate with mesh refinement. See "
        "docs/model.md (Walks) for the boundary conditions.",
        "",
        "## Walks and their steps",
        "",
        "| gait | walk | segments (m/s x m x steps) | steps | duration (s) | plan time (s) | transient steps: "
        "kind, plan time (s), iterations, mesh, worst dense figure / threshold, boundary error |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        segs = ", ".join(f"{v:g} x {s:g} x {n}" for v, s, n in r["segments"])
        if "error" in r:
            lines.append(f"| {r['gait']} | {r['label']} | {segs} | - | - | {r['plan_time_s']:.1f} | "
                         f"refused: {r['error']} |")
            continue
        steps = r["summary"]["steps"]
        transient = "; ".join(
            f"{st['kind']} {st['plan_time_s']:.1f} s, {st['iterations']} it, {tuple(st['intervals_per_phase'])}, "
            f"{_fmt(st['verification'].get('max_path_violation_ratio'))}, "
            f"{_fmt(st['verification'].get('boundary_error'))}"
            for st in steps if st["kind"] != "periodic")
        lines.append(f"| {r['gait']} | {r['label']} | {segs} | {len(steps)} | {r['duration_s']:.2f} | "
                     f"{r['plan_time_s']:.1f} | {transient} |")
    lines += ["", "Gate figures of every step (max over the dense resampling; each below its threshold, or the "
              "step would not be in the walk):", "",
              "| gait | walk | step | kind | dynamics residual (rel.) | ZMP outside (m) | friction (BW) | "
              "boundary / periodicity | end acceleration (rad/s^2) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            continue
        seen = set()
        for st in r["summary"]["steps"]:
            key = (st["kind"], st["segment"], st["period_s"])
            if st["kind"] == "periodic" and key in seen:
                continue
            seen.add(key)
            v = st["verification"]
            closure = v.get("boundary_error", v.get("periodicity_error"))
            lines.append(f"| {r['gait']} | {r['label']} | {st['index']} | {st['kind']} | "
                         f"{_fmt(v.get('max_dynamics_residual'))} | {_fmt(v.get('max_zmp_outside_support_m'))} | "
                         f"{_fmt(v.get('max_friction_violation_body_weights'))} | {_fmt(closure)} | "
                         f"{_fmt(v.get('end_acceleration_rad_s2'))} |")
    lines += ["", "## Closed loop in MuJoCo", "",
              f"Started standing still at the first sample, joint PD + feed-forward (Kd = 2 sqrt({KD_INERTIA_KG_M2:g} "
              f"Kp)), the whole walk, then the last posture held {HOLD_S:g} s. *stood*: no fall and, over the last "
              f"{REST_WINDOW_S:g} s, the base moved less than {REST_TRAVEL_M * 1e3:g} mm and the torso pitch changed "
              f"less than {REST_PITCH_RAD:g} rad. The reference: the walk sampled at {report['rate_hz']:g} Hz, "
              "interpolated (cubic Hermite) at every physics step. Kp 800 and 1600 with the torso mass nominal and "
              "+-5 % are required; "
              "Kp 200 and 400 are reported (docs/robustness.md: a uniform joint PD cannot hold single support below "
              "about 310 N m/rad).", "",
              "| gait | walk | Kp (N m/rad) | torso mass | walked | stood | stop | last second: base travel (mm), "
              "largest base speed (m/s) |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for sim in r.get("sims", []):
            kp = f"{sim['kp_n_m_rad']:g}" + ("" if sim["required"] else " (reported)")
            walked, stood = ("yes" if sim[k] else "no" for k in ("walked", "stood"))
            lines.append(f"| {r['gait']} | {r['label']} | {kp} | {sim['torso_mass_scale']:g} | {walked} | {stood} | "
                         f"{sim['stop_reason']} at {sim['t_stop_s']:.2f} s | "
                         f"{sim['final_travel_m'] * 1e3:.2f}, {sim['final_base_speed_m_s']:.3g} |")
    required = [(r, s) for r in rows for s in r.get("sims", []) if s["required"]]
    falls = [(r, s) for r, s in required if not s["stood"]]
    lines += ["", f"Required runs standing at the end: {len(required) - len(falls)} / {len(required)}."
              + "".join(f" {r['gait']} '{r['label']}' at Kp {s['kp_n_m_rad']:g}, torso mass {s['torso_mass_scale']:g}"
                        f" x nominal: {s['stop_reason']} at {s['t_stop_s']:.2f} s." for r, s in falls), ""]
    lines += [SAMPLE_RATE_NOTES, ""]
    lines += [
              "### The periodic steps' own stability", "",
              "Each periodic plan of a walk (its segments' and its anchors'), repeated alone: the spectral radius of "
              "its linearised step-to-step map under the same joint PD + feed-forward, torso mass nominal "
              "(`biped-planner simulate --gait G --speed V --step-length L --kp KP --return-map 2`; "
              "docs/robustness.md; perturbations of 2 mrad and 20 mrad/s). Below 1, a small error the transient steps "
              "leave dies out from step to step; above 1 it grows, and a plan that walks alone from its own "
              "periodic state (no error to grow) can still fall inside a walk. It is a linearisation, and a rough "
              "one: where a perturbation moves a contact event the figure can be large although the walk stands "
              "(compare the closed-loop table above), and it moves with the perturbation's size and the step it "
              "starts from, so it is an indication, not a prediction.", "",
              "| gait | walk | periodic plan (m/s x m) | spectral radius, Kp " + " / ".join(
                  f"{kp:g}" for kp in REQUIRED_GAINS) + " |", "|---|---|---|---|"]
    for r in rows:
        for a in r.get("anchors", []):
            radii = " / ".join(f"{a['spectral_radius'][f'{kp:g}']:.3f}" for kp in REQUIRED_GAINS)
            lines.append(f"| {r['gait']} | {r['label']} | {a['speed_m_s']:g} x {a['step_length_m']:g} | {radii} |")
    lines += ["", "## Figures", ""]
    for r in rows:
        for f in r.get("figures", []):
            lines.append(f"- {r['gait']}, {r['label']}: ![{f}](walking/{f})")
    return "\n".join(lines) + "\n"
