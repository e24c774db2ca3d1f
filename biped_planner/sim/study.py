"""`simulate-study`: requests x gaits x profiles x gains x torso-mass error -> simulation.md with figures."""

from __future__ import annotations

import dataclasses
import json
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..core.errors import PlannerError
from ..core.gaits import GAIT_TYPES
from .figures import plot_run
from .metrics import run_metrics
from .reference import Reference, from_plan
from .returnmap import step_return_map
from .runner import SimConfig, simulate_reference

# The paper case and five others over the reachable range (speed m/s, step m), each inside both profiles'
# regions (the robust two-phase region starts at 1.001 m/s at 0.55 m and 0.615 m/s at 0.5 m: hence 1.02, 0.65).
DEFAULT_REQUESTS = ((0.5119, 0.4095), (0.8, 0.25), (0.5, 0.38), (0.65, 0.5), (0.7, 0.45), (1.02, 0.55))
FIGURE_DIR = Path("figures") / "simulation"
REASON_MARKS = {"completed": "", "hip_low": " h", "torso_pitch": " p", "body_contact": " c", "off_track": " x"}


@dataclass(frozen=True)
class StudySpec:
    """What to simulate: every request x gait x profile, at every gain and torso-mass scale."""

    gains: tuple[float, ...] = (200.0, 400.0, 800.0, 1600.0)
    num_steps: int = 20
    profiles: tuple[str | None, ...] = (None,)  # None: the planner's default
    requests: tuple[tuple[float, float], ...] | None = None  # None: DEFAULT_REQUESTS
    mass_scales: tuple[float, ...] = (1.0, 1.05)
    gaits: tuple[str, ...] = GAIT_TYPES
    kd_inertias_kg_m2: tuple[float, ...] = (0.1,)  # kd = 2 sqrt(I kp) per I: each plan is tracked with each

    @staticmethod
    def parse_request(text: str) -> tuple[float, float]:
        """'speed:step_length' (m/s:m) -> (speed, step_length)."""
        speed, step = text.split(":")
        return float(speed), float(step)


@dataclass
class StudyRow:
    """One plan and its simulations."""

    profile: str | None
    gait: str
    speed_m_s: float
    step_length_m: float
    kd_inertia_kg_m2: float = 0.1
    error: str | None = None
    planned_from: str = ""  # NodeLikePlanner.plan's how: grid point, library (grid steps away), cold
    plan_summary: dict = field(default_factory=dict)
    runs: dict[tuple[float, float], dict] = field(default_factory=dict)  # (mass scale, kp) -> metrics
    multipliers: dict[float, complex] = field(default_factory=dict)  # kp -> largest step-to-step multiplier
    figure: str | None = None

    def walks_everywhere(self, num_steps: int) -> bool:
        return self.error is None and all(m["steps_walked"] >= num_steps for m in self.runs.values())


def setting(r: StudyRow, spec: StudySpec) -> str:
    """The profile cell: the profile, and the damping when the study compares several."""
    name = r.profile or "default"
    return f"{name}, kd I {r.kd_inertia_kg_m2:g}" if len(spec.kd_inertias_kg_m2) > 1 else name


def figure_gain(spec: StudySpec) -> float:
    """The gain whose runs get a figure and the contact-transition table (400 of the default gains)."""
    return spec.gains[max(0, len(spec.gains) // 2 - 1)]


def map_step(spec: StudySpec) -> int:
    """The step the return map starts from: 2 (past the start-up transient), or the last one that has a next."""
    return min(2, spec.num_steps - 2)


def run_study(spec: StudySpec, base: SimConfig, out: Path, library: str = "default") -> list[StudyRow]:
    """Plan as the node does (from the gait library `library`, see NodeLikePlanner), simulate, write
    out/simulation.md, out/figures/simulation/*.png and simulation.json."""
    from .planning import NodeLikePlanner, make_request

    planner = NodeLikePlanner(library)
    (out / FIGURE_DIR).mkdir(parents=True, exist_ok=True)
    rows, t0 = [], time.perf_counter()
    for profile in spec.profiles:
        for speed, step in spec.requests or DEFAULT_REQUESTS:
            for gait in spec.gaits:
                print(f"{profile or 'default'} {gait} {speed:g} m/s {step:g} m ...", file=sys.stderr, flush=True)
                same_plan = [StudyRow(profile, gait, speed, step, inertia) for inertia in spec.kd_inertias_kg_m2]
                rows += same_plan
                try:
                    plan, planned_from = planner.plan(make_request(gait, speed, step, profile))
                except PlannerError as exc:
                    for row in same_plan:
                        row.error = f"{exc.code}: {exc}"
                    continue
                reference = from_plan(plan, spec.num_steps, base.rate_hz, base.first_support_leg)
                for row in same_plan:
                    row.planned_from = planned_from
                    row.plan_summary = {**{k: plan.metrics.get(k) for k in ("min_margin_m", "transition_margin_m")},
                                        "ssp_duration_s": reference.ssp_duration_s}
                    damped = dataclasses.replace(base, kd_inertia_kg_m2=row.kd_inertia_kg_m2)
                    _simulate_row(row, reference, spec, damped, out)
    (out / "simulation.md").write_text(markdown(rows, spec, base, time.perf_counter() - t0))
    (out / FIGURE_DIR / "simulation.json").write_text(json.dumps(
        [{**{k: v for k, v in dataclasses.asdict(r).items() if k not in ("runs", "multipliers")},
          "runs": [{"torso_mass_scale": m, "kp": kp, **met} for (m, kp), met in r.runs.items()],
          "multipliers": {f"{kp:g}": [v.real, v.imag] for kp, v in r.multipliers.items()}} for r in rows],
        indent=1, default=str))
    return rows


def _simulate_row(row: StudyRow, reference: Reference, spec: StudySpec, base: SimConfig, out: Path) -> None:
    """Every gain and torso mass of one plan under one damping, the figure's run, the step-to-step maps."""
    label = setting(row, spec)
    tag = (row.profile or "default") + (f"_kdI{row.kd_inertia_kg_m2:g}" if len(spec.kd_inertias_kg_m2) > 1 else "")
    for mass in spec.mass_scales:
        for kp in spec.gains:
            config = dataclasses.replace(base, kp_n_m_rad=kp, num_steps=spec.num_steps, torso_mass_scale=mass)
            run = simulate_reference(reference, config)
            row.runs[(mass, kp)] = run_metrics(run)
            if row.figure is None and mass == 1.0 and kp == figure_gain(spec):
                name = f"{tag}_{row.gait}_{row.speed_m_s:g}_{row.step_length_m:g}_kp{kp:g}.png"
                plot_run(run, out / FIGURE_DIR / name,
                         f"{label} {row.gait}, {row.speed_m_s:g} m/s, {row.step_length_m:g} m, kp {kp:g}: "
                         f"{run.steps_walked} steps ({run.stop_reason})")
                row.figure = str(FIGURE_DIR / name)
    if spec.num_steps >= 2:  # the linearised step-to-step map at each gain, nominal model
        for kp in spec.gains:
            config = dataclasses.replace(base, kp_n_m_rad=kp, num_steps=spec.num_steps)
            row.multipliers[kp] = complex(step_return_map(reference, config, map_step(spec)).eigenvalues[0])


def markdown(rows: list[StudyRow], spec: StudySpec, base: SimConfig, elapsed_s: float) -> str:
    """simulation.md: setting, one table of steps walked per profile, figures."""
    header = ["profile", "gait", "speed (m/s)", "step (m)", "planned from", "min ZMP margin (m)"] + [
        f"kp {kp:g}{' m' + format(mass, 'g') if mass != 1.0 else ''}" for mass in spec.mass_scales for kp in spec.gains]
    lines = [
        "# Closed-loop re-simulation (MuJoCo)",
        "",
        "Generated by `biped-planner simulate-study` "
        f"({' '.join(sys.argv[1:]) or 'defaults'}); {elapsed_s / 60:.1f} min on {platform.machine()} "
        f"with {sys.version.split()[0]}. Do not edit by hand.",
        "",
        "Each plan's multi-step trajectory (the node's, legs alternating, sampled at "
        f"{base.rate_hz:g} Hz) is tracked in MuJoCo by a joint PD + feed-forward servo, "
        "tau = effort + kp (q_ref - q) + kd (qd_ref - qd), "
        + (f"kd = {base.kd_n_m_s_rad:g} N m s/rad" if base.kd_n_m_s_rad is not None else
           "kd = 2 sqrt(I kp) with I = " + " or ".join(f"{v:g}" for v in spec.kd_inertias_kg_m2)
           + " kg m² (`--kd-inertia`; 0.1 is the issue's choice, and the *kd I* of a row when several are compared)")
        + ", reference interpolated "
        f"(cubic Hermite) at every {base.timestep_s * 1e3:g} ms physics step, from the plan's first sample "
        "(base pose and velocity included). Model from robot.yaml (Table 1), planar root, contact spheres "
        f"(r = {base.sphere_radius_m * 1e3:g} mm) centred on the heel and toe sole corners (floor lowered by r), "
        "contact time constant "
        f"{base.contact_time_constant_s * 1e3:g} ms, friction from planner.yaml. Definitions: *How it works* below.",
        "",
        "Plans are made as the planning node makes them (`--library`, default the shipped gait library): "
        "*planned from* says how: `library (d)` a start from the entry d grid steps away, `grid point` the "
        "entry itself, `cold` the default guess (no entry of that gait and profile).",
        "",
        f"Cells: steps walked of {spec.num_steps} (bold: all of them); a letter says why it stopped: "
        f"h hip below {base.fall_hip_fraction:.0%} of the planned minimum, p torso pitch off the plan by more "
        f"than {base.fall_torso_pitch_rad:g} rad, c a link touched the ground, x hip more than "
        f"{base.fall_path_error_m:g} m off the planned path. "
        "`m1.05`: the simulated torso's mass and inertia 5 % above Table 1 (model error).",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for r in rows:
        cells = [setting(r, spec), r.gait, f"{r.speed_m_s:g}", f"{r.step_length_m:g}", r.planned_from]
        if r.error:
            lines.append("| " + " | ".join(cells + [f"plan failed: {r.error}"] + [""] * (len(header) - 6)) + " |")
            continue
        cells.append(f"{r.plan_summary['min_margin_m']:.4f}")
        for mass in spec.mass_scales:
            for kp in spec.gains:
                m = r.runs[(mass, kp)]
                n = m["steps_walked"]
                cells.append((f"**{n}**" if n >= spec.num_steps else str(n)) + REASON_MARKS[m["stop_reason"]])
        lines.append("| " + " | ".join(cells) + " |")
    walking = sum(r.walks_everywhere(spec.num_steps) for r in rows)
    lines += ["", f"Plans that walk every run: {walking} of {len(rows)}.", ""]
    lines += _summary_table(rows, spec)
    lines += _transition_table(rows, spec)
    lines += _multiplier_table(rows, spec)
    lines += _statics_table(rows, spec)
    lines += ["## Figures", "",
              "Per plan, the run at the gain shown: simulated centre of pressure against the planned ZMP and "
              "support polygon, hip height, torso pitch (plan black), stick diagram of the simulation "
              "(dotted lines: planned heel strikes; red line: the stop).", ""]
    for r in rows:
        if r.figure:
            lines += [f"![{r.gait} {r.speed_m_s:g} m/s {r.step_length_m:g} m]({r.figure})", ""]
    lines += [HOW_IT_WORKS]
    return "\n".join(lines)


def _summary_table(rows: list[StudyRow], spec: StudySpec) -> list[str]:
    """Per profile and gain: the plans that walk every step with every torso mass simulated."""
    out = ["Per profile and gain, the plans that walk all steps with every torso mass simulated:", "",
           "| profile | plans | " + " | ".join(f"kp {kp:g}" for kp in spec.gains) + " |",
           "|---|---|" + "---|" * len(spec.gains)]
    for profile in spec.profiles:
        for inertia in spec.kd_inertias_kg_m2:
            mine = [r for r in rows if r.profile == profile and r.kd_inertia_kg_m2 == inertia]
            cells = [str(sum(r.error is None and all(r.runs[(m, kp)]["steps_walked"] >= spec.num_steps
                                                     for m in spec.mass_scales) for r in mine)) for kp in spec.gains]
            out.append(f"| {setting(mine[0], spec)} | {len(mine)} | " + " | ".join(cells) + " |")
    return out + [""]


def _transition_table(rows: list[StudyRow], spec: StudySpec) -> list[str]:
    """Contact transitions of each plan's run at the figure's gain (nominal model): why plans fall."""
    kp = figure_gain(spec)
    out = [f"## Contact transitions (kp {kp:g}, nominal model)", "",
           "Per heel strike before the stop: the landing foot's first contact (normal force > 2 N) minus the "
           "planned strike (the worst, and strikes without contact within 80 ms), the landing foot's mean load "
           "over the first 30 ms of double support against the plan's (the lowest), the peak heel-strike force "
           "against the plan's, the support foot's tipping in single support, and how far the landing heel slides "
           "over the double support that follows (the plan holds it still).", "",
           "| profile | gait | speed (m/s) | step (m) | steps | worst touchdown error (ms) | missed | early DSP load "
           "/ plan | peak force / planned (N) | SSP tipping (rad) | DSP heel slide (mm) |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        m = r.runs.get((1.0, kp))
        if r.error or m is None:
            continue
        out.append(f"| {setting(r, spec)} | {r.gait} | {r.speed_m_s:g} | {r.step_length_m:g} | "
                   f"{m['steps_walked']} | "
                   f"{1e3 * m['max_touchdown_timing_error_s']:.0f} | {m['missed_touchdowns']} | "
                   f"{m['min_early_dsp_load_ratio']:.2f} | {m['peak_impact_force_n']:.0f} / "
                   f"{m['planned_peak_impact_force_n']:.0f} | {m['max_support_foot_pitch_rad']:.3f} | "
                   f"{1e3 * m['max_landing_heel_slide_m']:.1f} |")
    return out + [""]


def _multiplier_table(rows: list[StudyRow], spec: StudySpec) -> list[str]:
    """The largest multiplier of each plan's linearised step-to-step map per gain (`simulate --return-map`)."""
    out = ["## Step-to-step multipliers (nominal model)", "",
           "The largest eigenvalue of the linearised map from the middle of one single support to the next "
           "(`biped-planner simulate --return-map 2`; docs/robustness.md): bold when inside the unit circle "
           "(errors die out from step to step), negative real = errors alternate in sign; f: the nominal run "
           "fell before the map's second step ended, so the map is taken around a fall, not a walk.", "",
           "| profile | gait | speed (m/s) | step (m) | " + " | ".join(f"kp {kp:g}" for kp in spec.gains) + " |",
           "|---|---|---|---|" + "---|" * len(spec.gains)]
    for r in rows:
        if r.error or not r.multipliers:
            continue
        cells = []
        for kp in spec.gains:
            v = r.multipliers[kp]
            text = f"{v.real:+.2f}" + (f" {v.imag:+.2f}j" if abs(v.imag) > 1e-9 else "")
            nominal = r.runs.get((1.0, kp))
            fell = nominal is not None and nominal["steps_walked"] < map_step(spec) + 2
            cells.append((f"**{text}**" if abs(v) < 1.0 else text) + (" f" if fell else ""))
        out.append(f"| {setting(r, spec)} | {r.gait} | {r.speed_m_s:g} | {r.step_length_m:g} | "
                   + " | ".join(cells) + " |")
    return out + [""]


def _statics_table(rows: list[StudyRow], spec: StudySpec) -> list[str]:
    """Each plan's single support under the uniform joint PD (biped_planner.sim.joint_pd): floor, sway rates and
    the static error of the model error simulated."""
    off = [m for m in spec.mass_scales if m != 1.0][:1]
    out = ["## Single support under joint PD", "",
           "With the support foot flat, a joint PD with one stiffness kp on every joint holds a posture against "
           "gravity only when kp exceeds the posture's stiffness floor, -lambda_min of the gravity Hessian in "
           "joint coordinates (`biped_planner/sim/joint_pd.py`, docs/robustness.md). Floor: the largest over the "
           "plan's single support. Rate: the largest real part of the frozen-posture closed loop at that kp and "
           "its kd (1/s); positive: an error grows over the single support by exp(rate x SSP) before the double "
           "support can correct it."
           + (f" Static error: the largest joint error (mrad) a torso mass x{off[0]:g} leaves at each kp "
              "(below the floor that equilibrium is unstable)." if off else ""), "",
           "| profile | gait | speed (m/s) | step (m) | SSP (s) | floor (N m/rad) | "
           + " | ".join(f"rate kp {kp:g}" for kp in spec.gains)
           + (" | static error (mrad) kp " + " / ".join(f"{kp:g}" for kp in spec.gains) if off else "") + " |",
           "|---|---|---|---|---|---|" + "---|" * (len(spec.gains) + bool(off))]
    for r in rows:
        runs = [r.runs.get((1.0, kp)) for kp in spec.gains]
        if r.error or None in runs:
            continue
        cells = [setting(r, spec), r.gait, f"{r.speed_m_s:g}", f"{r.step_length_m:g}",
                 f"{r.plan_summary['ssp_duration_s']:.3f}",
                 f"{runs[0]['ssp_stiffness_floor_n_m_rad']:.0f}"] + [f"{m['ssp_sway_rate_1_s']:+.2f}" for m in runs]
        if off:
            cells.append(" / ".join(f"{1e3 * r.runs[(off[0], kp)]['ssp_torso_mass_static_error_rad']:.1f}"
                                    for kp in spec.gains))
        out.append("| " + " | ".join(cells) + " |")
    return out + [""]


HOW_IT_WORKS = """## How it works

- Model (`biped_planner/sim/mjcf.py`): generated from `robot.yaml` with the URDF's kinematics; root body the
  torso at the hips with slide x, slide z and a hinge about +y (MuJoCo's sagittal plane is x-z; a positive
  rotation about +y turns +x towards -z, so the hinge is minus the model's counter-clockwise angle:
  pitch = pi/2 - torso angle, and the joints are the URDF's: hip extension, knee flexion, ankle
  plantarflexion positive). Legs 0.1 m apart in y and never colliding with each other; link capsules
  collide with the floor only (a fall). Joint limits from robot.yaml, efforts limited to the effort limit.
- Servo: one MuJoCo `general` actuator per joint with gain 1 and bias (0, -kp, -kd), so the feedback is
  integrated implicitly (`implicitfast`); ctrl = effort + kp q_ref + kd qd_ref.
- Metrics (`biped_planner/sim/metrics.py`): steps walked = whole planned steps before the stop; RMS joint
  error; PD / FF = RMS of the feedback torque over RMS of the feed-forward; peak heel-strike force = the
  landing foot's largest normal force within 50 ms of each planned heel strike (the plan's value in the
  same windows beside it); support-foot tipping = largest |foot pitch| and slip = heel x range of the
  SSP support foot during its SSP; landing-heel slide = heel x range of the landing foot over each double
  support (the plan holds that heel still); speed achieved = hip x travelled / time.
- Tests (`tests/test_simulate.py`): MuJoCo puts every joint and foot point where `BipedModel.points` has it
  for planned poses of both gaits, hinge signs, the base velocity that holds the support foot equals the
  plan's, `mj_inverse` of the planned motion minus the planned contact forces equals the planned efforts
  (1e-4 N m at the collocation points), and a 2-step walk through the `simulate` command.
"""
