"""`biped-planner closed-loop-study`: open loop against re-planned from the measured state, in MuJoCo
-> docs/closed_loop.md (issue 36).

Per walk and variant (gain, torso mass, contact model, push, joint-state noise) three runs: the walk tracked open
loop; re-planned at the chosen toe-offs with zero latency (the bound); re-planned with the planner's measured
latency (the simulation keeps tracking the old trajectory meanwhile). A run "stood" as in walking.md: no fall,
and over the last second of the 2 s hold the base moved less than 5 mm and the torso pitch less than 0.01 rad.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..core.walk import WalkRequest, WalkSegment
from .replan import ReplanConfig, Replanner, simulate_replanned
from .runner import SimConfig

KD_INERTIA_KG_M2 = 0.1


@dataclass(frozen=True)
class Variant:
    """One model / simulation / disturbance variant (units in the names)."""

    kp_n_m_rad: float = 800.0
    torso_mass_scale: float = 1.0
    sphere_radius_m: float = 0.002
    contact_time_constant_s: float = 0.004
    cone: str = "pyramidal"
    push_n_s: float = 0.0
    noise_position_rad: float = 0.0
    noise_velocity_rad_s: float = 0.0

    def label(self) -> str:
        parts = [f"Kp {self.kp_n_m_rad:g}", f"torso x{self.torso_mass_scale:g}"]
        if self.sphere_radius_m != 0.002:
            parts.append(f"sphere {self.sphere_radius_m * 1e3:g} mm")
        if self.contact_time_constant_s != 0.004:
            parts.append(f"contact {self.contact_time_constant_s * 1e3:g} ms")
        if self.cone != "pyramidal":
            parts.append(f"{self.cone} cone")
        parts.append(f"push {self.push_n_s:g} N s" if self.push_n_s else "no push")
        if self.noise_position_rad or self.noise_velocity_rad_s:
            parts.append(f"noise {self.noise_position_rad:g} rad / {self.noise_velocity_rad_s:g} rad/s")
        return ", ".join(parts)


def default_variants() -> list[Variant]:
    """The matrix run here: Kp x torso mass x push (contact nominal, no noise), then contact models, noise and push
    sizes at Kp 800, torso nominal, 10 N s."""
    out = [Variant(kp, m, push_n_s=push) for kp in (800.0, 1600.0) for m in (0.9, 1.0, 1.1) for push in (0.0, 10.0)]
    base = Variant(800.0, 1.0, push_n_s=10.0)
    out += [dataclasses.replace(base, sphere_radius_m=0.004), dataclasses.replace(base, contact_time_constant_s=0.008),
            dataclasses.replace(base, cone="elliptic"),
            dataclasses.replace(base, noise_position_rad=0.002, noise_velocity_rad_s=0.05),
            dataclasses.replace(base, push_n_s=5.0), dataclasses.replace(base, push_n_s=15.0)]
    return out


STUDY_WALKS: tuple[tuple[str, str, tuple[tuple[float, float, int], ...]], ...] = (
    ("two_phase", "one segment", ((0.55, 0.42, 4),)),
)
PUSH_STEP = 2  # the push at mid single support of this step ...
REPLAN_STEPS = (3, 4)  # ... and the re-plans at the toe-offs that start these


def run_study(out: Path, walks=STUDY_WALKS, variants: list[Variant] | None = None, rate_hz: float | None = None,
              progress=print) -> dict[str, Any]:
    """Plan each walk (periodic steps from the gait library, as the node does), run the matrix; writes
    OUT/closed_loop/study.json as it goes."""
    from ..core.planner import Planner
    from ..core.walk import plan_walk

    out = Path(out)
    (out / "closed_loop").mkdir(parents=True, exist_ok=True)
    planner = Planner()
    periodic = _library_periodic(planner)
    rate_hz = planner.params.walk.sample_rate_hz if rate_hz is None else rate_hz
    variants = default_variants() if variants is None else variants
    rows: list[dict[str, Any]] = []
    for gait, label, segments in walks:
        progress(f"[closed-loop-study] planning {gait} {label}")
        t0 = time.perf_counter()
        walk = plan_walk(planner, WalkRequest(gait, tuple(WalkSegment(*s) for s in segments)), periodic=periodic)
        plan_s = time.perf_counter() - t0
        replanner = Replanner(planner, periodic)
        for v in variants:
            cfg = SimConfig(kp_n_m_rad=v.kp_n_m_rad, kd_inertia_kg_m2=KD_INERTIA_KG_M2, rate_hz=rate_hz,
                            torso_mass_scale=v.torso_mass_scale, sphere_radius_m=v.sphere_radius_m,
                            contact_time_constant_s=v.contact_time_constant_s)
            runs = {}
            for mode, latency, steps in (("open loop", "zero", ()), ("re-planned, zero latency", "zero", REPLAN_STEPS),
                                         ("re-planned, measured latency", "measured", REPLAN_STEPS)):
                rc = ReplanConfig(replan_steps=steps, latency=latency, push_n_s=v.push_n_s, push_step=PUSH_STEP,
                                  noise_position_rad=v.noise_position_rad,
                                  noise_velocity_rad_s=v.noise_velocity_rad_s, cone=v.cone)
                t1 = time.perf_counter()
                r = simulate_replanned(walk, cfg, rc, replanner if steps else None, rate_hz)
                runs[mode] = {"walked": r.walked, "stood": r.stood, "stop": r.stop_reason, "t_stop_s": r.t_stop_s,
                              "travel_m": r.final_travel_m, "wall_s": time.perf_counter() - t1,
                              "events": [dataclasses.asdict(e) for e in r.events]}
                progress(f"  {v.label()} | {mode}: {'stood' if r.stood else r.stop_reason} at {r.t_stop_s:.2f} s; "
                         + "; ".join(f"step {e.step}: {e.outcome[:60]} ({e.latency_s:.1f} s)" for e in r.events))
            rows.append({"gait": gait, "walk": label, "segments": segments, "plan_time_s": plan_s,
                         "variant": dataclasses.asdict(v), "label": v.label(), "runs": runs})
            (out / "closed_loop" / "study.json").write_text(json.dumps(rows, indent=1, default=float))
    return {"rows": rows, "rate_hz": rate_hz}


def _library_periodic(planner):
    """Periodic steps from the shipped gait library (None: plan_walk's cold default), whichever module layout."""
    try:
        from ..core.answer import plan_with_library
        from ..core.library.lookup import load_library
    except ImportError:
        try:
            from ..core.library import load_library, plan_with_library
        except ImportError:
            return None
    library = load_library("default", planner.robot, planner.params).library

    def periodic(r):
        found = plan_with_library(planner, library, r)
        return found.plan, getattr(found, "answer_path", "library")

    return periodic


def summary_lines(rows: list[dict[str, Any]]) -> list[str]:
    """'re-planned: N of M runs stood' and 'open loop: N of M' (and the zero-latency bound)."""
    def count(mode: str) -> tuple[int, int]:
        runs = [r["runs"][mode] for r in rows if mode in r["runs"]]
        return sum(1 for x in runs if x["stood"]), len(runs)

    lines = []
    for mode, name in (("re-planned, measured latency", "re-planned"), ("re-planned, zero latency",
                                                                         "re-planned with zero latency (the bound)"),
                       ("open loop", "open loop")):
        n, m = count(mode)
        lines.append(f"{name}: {n} of {m} runs stood")
    return lines


def markdown(report: dict[str, Any], command: str) -> str:
    rows = report["rows"]
    lines = ["# Closing the loop: re-planning from the measured state", "",
             f"Generated by `{command}` (MuJoCo, the planner in the same process). How re-planning works, what is "
             "measured and when: see the sections after the tables.", "", "## Summary", ""]
    lines += [f"- {x}" for x in summary_lines(rows)]
    lines += ["", "## Runs", "",
              "Walks planned from standing to standing (periodic steps from the gait library), tracked with joint PD "
              "+ "
              f"feed-forward (Kd = 2 sqrt({KD_INERTIA_KG_M2:g} Kp)), the walk sampled at {report['rate_hz']:g} Hz. "
              f"Push: a horizontal impulse on the torso over 0.1 s at mid single support of step {PUSH_STEP}. "
              f"Re-plans at the toe-offs that start steps {', '.join(map(str, REPLAN_STEPS))} (each only while no "
              "other plan is in flight); noise: Gaussian on the measured joint positions and rates.", "",
              "| gait | walk | variant | open loop | re-planned, zero latency | re-planned, measured latency | "
              "re-plans (measured latency): step, plan time, outcome |", "|---|---|---|---|---|---|---|"]

    def cell(run: dict[str, Any]) -> str:
        return "stood" if run["stood"] else ("walked, not still" if run["walked"] else
                                             f"{run['stop']} at {run['t_stop_s']:.2f} s")

    for r in rows:
        runs = r["runs"]
        ev = runs["re-planned, measured latency"]["events"]
        events = "; ".join(f"{e['step']}: {e['latency_s']:.1f} s, " + (
            f"taken at {e['t_applied_s']:.2f} s" if e["t_applied_s"] is not None else e["outcome"][:80])
            for e in ev) or "-"
        lines.append(f"| {r['gait']} | {r['walk']} | {r['label']} | {cell(runs['open loop'])} | "
                     f"{cell(runs['re-planned, zero latency'])} | {cell(runs['re-planned, measured latency'])} | "
                     f"{events} |")
    return "\n".join(lines) + "\n"
