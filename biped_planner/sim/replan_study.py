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
ENGINE_NAMES = {"mujoco": "MuJoCo", "pybullet": "PyBullet"}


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
    engine: str = "mujoco"  # "pybullet": sim/bullet.py, PyBullet's own contact (the sphere and solref unused)

    def label(self) -> str:
        parts = ["PyBullet"] if self.engine == "pybullet" else []
        parts += [f"Kp {self.kp_n_m_rad:g}", f"torso x{self.torso_mass_scale:g}"]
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
    """The matrix run here: Kp 400 / 800 / 1600 x torso mass x push (contact nominal, no noise); then contact
    models (sphere 4 and 5 mm, time constant 2 and 8 ms, elliptic cone), noise (the issue's 1 mrad / 10 mrad/s and
    2 mrad / 50 mrad/s) and push sizes at Kp 800, torso nominal, 5 N s; then the second engine, PyBullet, on the
    Kp 800 / 1600 block, Kp 400 at the nominal torso, and noise and a 10 N s push at Kp 800."""
    block = [v for v in gain_mass_push_variants() if v.kp_n_m_rad != 400.0]
    weak = [v for v in gain_mass_push_variants() if v.kp_n_m_rad == 400.0]
    base = Variant(800.0, 1.0, push_n_s=5.0)
    contact = [dataclasses.replace(base, sphere_radius_m=r) for r in (0.004, 0.005)]
    contact += [dataclasses.replace(base, contact_time_constant_s=t) for t in (0.002, 0.008)]
    contact += [dataclasses.replace(base, cone="elliptic")]
    noise = [dataclasses.replace(base, noise_position_rad=p, noise_velocity_rad_s=v)
             for p, v in ((0.001, 0.01), (0.002, 0.05))]
    pushes = [dataclasses.replace(base, push_n_s=f) for f in (3.0, 10.0, 15.0)]
    bullet = [dataclasses.replace(v, engine="pybullet") for v in block]
    bullet += [Variant(400.0, 1.0, push_n_s=push, engine="pybullet") for push in (0.0, 5.0)]
    bullet += [dataclasses.replace(base, engine="pybullet", noise_position_rad=0.001, noise_velocity_rad_s=0.01),
               dataclasses.replace(base, engine="pybullet", push_n_s=10.0)]
    return block + weak + contact + noise + pushes + bullet


def gain_mass_push_variants() -> list[Variant]:
    """Kp 400 / 800 / 1600 x torso mass 0.9 / 1 / 1.1 x push 0 / 5 N s, MuJoCo, contact nominal, no noise."""
    return [Variant(kp, m, push_n_s=push) for kp in (400.0, 800.0, 1600.0) for m in (0.9, 1.0, 1.1)
            for push in (0.0, 5.0)]


VARIANT_SETS = {"full": default_variants, "gain x mass x push": gain_mass_push_variants}
# (gait, label, segments, variant set): the two-phase walk on the whole matrix, the three-phase one on its first
# block (its re-plans take 2-16 s: docs/benchmark.md, re-planning).
STUDY_WALKS: tuple[tuple[str, str, tuple[tuple[float, float, int], ...], str], ...] = (
    ("two_phase", "paper case", ((0.5119, 0.4095, 3),), "full"),
    ("three_phase", "paper case", ((0.5119, 0.4095, 3),), "gain x mass x push"),
)
PUSH_STEP = 2  # the push at mid single support of this step ...
REPLAN_STEPS = (3,)  # ... and the re-plan at the toe-off that starts this one (the walk's last periodic step)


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
    rows: list[dict[str, Any]] = []
    for gait, label, segments, variant_set in walks:
        progress(f"[closed-loop-study] planning {gait} {label}")
        t0 = time.perf_counter()
        walk = plan_walk(planner, WalkRequest(gait, tuple(WalkSegment(*s) for s in segments)), periodic=periodic)
        plan_s = time.perf_counter() - t0
        replanner = Replanner(planner, periodic)
        for v in VARIANT_SETS[variant_set]() if variants is None else variants:
            cfg = SimConfig(kp_n_m_rad=v.kp_n_m_rad, kd_inertia_kg_m2=KD_INERTIA_KG_M2, rate_hz=rate_hz,
                            torso_mass_scale=v.torso_mass_scale, sphere_radius_m=v.sphere_radius_m,
                            contact_time_constant_s=v.contact_time_constant_s, engine=v.engine)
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
    def count(mode: str, keep=lambda r: True) -> tuple[int, int]:
        runs = [r["runs"][mode] for r in rows if mode in r["runs"] and keep(r)]
        return sum(1 for x in runs if x["stood"]), len(runs)

    def engine(r: dict[str, Any]) -> str:
        return r["variant"].get("engine", "mujoco")

    groups = [(ENGINE_NAMES[e], lambda r, e=e: engine(r) == e) for e in ENGINE_NAMES
              if any(engine(r) == e for r in rows)]
    gaits = list(dict.fromkeys(r["gait"] for r in rows))
    groups = (groups if len(groups) > 1 else []) + (
        [(g.replace("_", "-"), lambda r, g=g: r["gait"] == g) for g in gaits] if len(gaits) > 1 else [])
    lines = []
    for mode, name in (("re-planned, measured latency", "re-planned"), ("re-planned, zero latency",
                                                                         "re-planned with zero latency (the bound)"),
                       ("open loop", "open loop")):
        n, m = count(mode)
        per = ", ".join(f"{label} {a} of {b}" for label, keep in groups for a, b in [count(mode, keep)])
        lines.append(f"{name}: {n} of {m} runs stood" + (f" ({per})" if per else ""))
    return lines


# Written by hand beside the study (measured with throw-away scripts over core.state, plan_walk, replan_step and
# simulate_replanned, on this 2-core machine shared with four other jobs: load average 7-10); shown always.
NOTES = """## What a re-plan is

A controller measures the robot (`core.state.MeasuredState`: the six joint encoders by name, the base pose and twist
in the sagittal plane as the bags' base pose topic, x, z, pitch and their rates, and the stance: `left`, `right`,
`both`) and asks for the rest of the walk from there. `core.state.to_model_state` checks it and converts it to the
planner's coordinates (docs/model.md, Coordinates: absolute link angles in the support-heel frame; `ankle = tibia -
pi/2 - foot`, `knee = femur - tibia`, `hip = torso - femur`, base pitch `= pi/2 - torso`; tests/test_state.py checks
it against MuJoCo's model). The answer is a walk with start `walking` from that state (core.walk: its first step, a
transition, is fixed at the start in all 7 link angles and rates): `biped-planner walk --from-state STATE.json`, the
node's PlanWalk goal with a measured state, or in the simulation either the whole remainder (`--replan-mode walk`:
plan_walk, its periodic steps and termination solved again) or only the measured step (`--replan-mode step`, the
default: `core.state.replan_step`, one transition from the measured state to where that step would have ended, the
walk's later steps, already through the gate, kept).

**Why at toe-off.** Every step of the planner starts at toe-off, the start of single support (docs/model.md, One
step): the stance foot flat, its heel the frame's origin, the rear toe just leaving. A state there is exactly a
step's start; nothing has to be invented. At touchdown (heel strike) the step would have to start in double
support right after the impact map, which no gait kind does today (it needs a transient kind starting at DSP1 in
core/gaits.py and its boundary rows in core/transcription.py, owned elsewhere). Toe-off is also where the stance foot
can be checked: flat and at rest on the ground, both its heel and toe. The simulation waits for the actual toe-off,
not the planned one: from the planned time up to 0.2 s later, the first physics step at which the rear foot carries
no load (a foot contact switch) and the state passes the checks below.

**Checks** (typed errors, all `InvalidRequestError`; the node answers INVALID_REQUEST, UNREACHABLE for the last):
non-finite values and malformed fields (`InvalidStateError`, kind `non_finite` / `malformed`); joints beyond their
limits by more than 0.02 rad or 0.01 rad/s (`joint_limit`; within 0.02 rad the joint is clamped onto its limit and
the change reported: a pushed stance knee read 3.9 mrad past straight in MuJoCo, the NLP's knee bound is 0); a
stamped state older than 0.1 s (`StaleStateError`, the node's `measured_state_max_age_s`; 0.05 s in the future
too); a foot said to be down whose heel or toe is more than 5 mm off the ground, whose heel moves faster than
0.1 m/s or turns faster than 0.5 rad/s, measured through the base pose and twist, or a swing foot more than 3 mm
below the ground (`InconsistentStateError`); double support, and a swing foot that would have to be moved more than
0.05 rad / 1 rad/s to start from (`UnreachableStateError`). The stance foot is then set flat and at rest and the base
follows from its leg's joints: the encoders are trusted over the base estimate, which only checks the contact (by
default; the simulation keeps the links' absolute rates instead, below).

**The swing foot at toe-off** is on the ground: the planner's clearance row (swing toe above eq. 26's curve, 0 at
t = 0) holds from the first point, so a rear toe below the ground, or on it and moving into it, cannot start a step.
Within the tolerances it is lifted onto the ground, and its downward speed removed, by the least change of the
swing leg's joints (least squares over hip, knee, ankle), reported as `adjusted`. Measured on the paper case's
periodic toe-off (two-phase, robust): every joint rate and the base speed off by -0.1 rad/s and -0.05 m/s leave the
rear toe upward (+0.055 m/s): nothing adjusted, the walk's first sample equals the measured state (positions 0,
rates 8.9e-16 apart) and its last is at rest (1.1e-16 rad/s); off by +0.1 / +0.05 they drive it into the ground at
-0.055 m/s: the swing hip, knee and ankle rates change by +0.224, +0.095, -0.050 rad/s, and that plan's first sample
equals the measured state but for these. Both plan (tests/test_replan.py).

**The stance foot still turning.** In the two-phase gait the step starts as the front foot's toe lands (its double
support turns that foot down about its heel). In MuJoCo, at the first physics step after the planned toe-off at
which the rear foot carries no load, that foot is flat within 0.3 mm but still turns at 0.34-0.41 rad/s (Kp 800 /
1600, the paper case): its toe's impact is under way. Set at rest with the joint rates kept (`StateTolerances
.stance_rate_to = "joints"`, the core's default, under which the first sample equals the measured joints), that
rotation goes into the base: every link of the re-plan's start was 0.33-0.48 rad/s off the plan's toe-off state
(positions within 9 mrad), the transition NLP took 446 iterations to a step whose feed-forward differed from the
periodic one by up to 154 N m, and the robot fell 0.26 s after taking it (Kp 1600, torso nominal, no push). With
`"base"` (the links keep the absolute rates the base pitch rate gives them; the stance ankle's rate absorbs the
foot's, as the impact stops the 0.75 kg foot and barely changes the rest) the same re-plans took 28-31 iterations
(3.7-4.1 s) and stood. The simulation uses `"base"`; the first run of this study, with `"joints"`
(closed_loop/study_joints_policy.json), had 11 of 19 zero-latency re-planned runs stand (three unpushed runs that
stood open loop fell or swayed after the re-plan) against 6 of 19 open loop.

## Latency, and why the cells fail

Figures of this run (the command above, an idle 2-core machine, the planner in the same process).

**Latency.** A two-phase re-plan from an unpushed toe-off state took 0.34-0.67 s (the uniform first mesh first:
docs/benchmark.md, lever 17) and was taken that long after the toe-off, within the 0.83 s step; those runs ended as
their zero-latency runs did but at Kp 400 (below). After a 5 N s push the re-plan took 1.0-5.9 s: the transition from
the pushed state swings the torso back 0.5 rad, fails the gate on the uniform mesh (dynamics residual 0.17-0.93 %,
unilateral force, clearance) and is refined (70-253 iterations). Answers within 2.6 s (the re-planned walk's length
from its toe-off) were taken 1.0-2.0 s after the toe-off, in the termination, and those runs went as open loop did
(the same stop times within 0.07 s); later ones were dropped, as joint_trajectory_controller drops a trajectory whose
points all lie in the past. Three-phase re-plans all failed (below). So the measured-latency column is the open-loop
column in 60 of 62 cells (the same outcome, stop times within 0.08 s); in the other two, Kp 400 torso x1.1, the
re-plan taken 0.38-0.39 s late made it worse (unpushed: stood open loop, off_track at 4.82 s re-planned). The target
(95 % with the real latency) is out of reach here: the re-plans that matter take 1.2-7x the step they are for.

**The zero-latency bound misses 95 % too.** The cells where even an instant re-plan does not stand, by cause:
- *Three-phase: no re-plan is feasible* (18 of 18 solver_failed, Infeasible_Problem_Detected or stalled after 7-31 s,
  so the three-phase columns are the open-loop one). Traced (Kp 1600, torso nominal, no push): the periodic plan's
  swing foot leaves toe-off turning at -9.53 rad/s and brakes at the 400 rad/s^2 angular-acceleration bound (its
  first six accelerations are 400.0) onto the -1.0 rad foot-angle bound, reached at the 5th collocation point of
  the swing. The simulated toe-off state has that foot 9 mrad farther on (-0.896 rad) and turning 0.11 rad/s faster
  (-9.64 rad/s): stopping it takes 0.116 rad, 0.104 rad is left. IPOPT's last iterate gives up the start's boundary
  row on that foot (0.005-0.31) and the first collocation row; the planned angles with the measured rates are
  infeasible, so are the measured angles with the planned rates; the planned state itself plans (47 iterations).
  (In `bench --replan`, where only rates are off, 9 of 10 plan, slowly.) A plan-side margin on that braking is the
  lever this points to (below).
- *Pushes of 10 and 15 N s* (3 cells): no toe-off state in the window: the pushed stance foot rolls on its toe (heel
  6-45 mm up), refused as inconsistent; a re-plan from there needs a step kind that starts on the toe.
- *The heavier torso, pushed* (4 cells, both engines, Kp 800 and 1600): the re-planned termination with 10 % more
  torso mass than the planner knows (The PyBullet falls, below).
- *Kp 400* (2 of 6 two-phase cells): torso x0.9 unpushed falls open loop (3.85 s) and re-planned (5.02 s; that
  re-plan took 2.5 s); torso x1.1 unpushed walks but does not come to rest (it stood open loop). 400 N m/rad is near
  the 310 N m/rad below which the PD cannot hold single support (docs/robustness.md).
- *A 3 N s push* (1 cell): off_track at 5.00 s as open loop (5.01 s); not traced.

**A plan-side margin, measured once** (a throw-away script: the three-phase paper-case walk planned cold with the
foot-angle bound at -0.95 rad instead of -1.0, re-planned by the default planner, MuJoCo, torso nominal): the re-plans
from the simulated toe-offs planned in 4 of 4 (1.1-9.9 s; 0 of 18 above). With zero latency: Kp 800 and 1600
unpushed stood, as open loop did; pushed 5 N s, Kp 1600 walked to the end without coming to rest (open loop:
off_track at 3.53 s) and Kp 800 went off_track at 4.95 s (open loop walked to the end). With the measured latency
every re-plan but the unpushed ones came after the walk's end. The margin makes three-phase re-planning possible;
whether it pays on the matrix needs the library re-planned with it (not done here: a rebuild of the three-phase
entries and their walk pieces).

## The node

`~/plan_walk` (action and service) takes a measured state in its goal (`measured_joint_names`, `measured_position`,
`measured_velocity`, `measured_base` = x, z, pitch, vx, vz, pitch_rate, `measured_stance`, `measured_stamp`), or
with `use_measured_state: true` the latest `sensor_msgs/JointState` on `measured_joint_states_topic` (default
`/joint_states`) and `nav_msgs/Odometry` on `measured_odometry_topic` (default `odom`; the pose's x, z and pitch, the
twist rotated into the world frame when `child_frame_id` is set, as REP 105 has it), both subscribed best effort,
volatile, depth 1 (any publisher matches; only the latest message counts), with `measured_stance`. The state's stamp
(the older of the two messages') is checked against the node's clock (`measured_state_max_age_s`, 0.1 s). A bad
state is refused before any solve (INVALID_REQUEST; UNREACHABLE for double support), nothing published or recorded
(tests/test_replan_node.py); a good one is planned as a walk with start `walking`, its first step on the measured
stance leg. `biped-planner call-walk ... --from-state STATE.json` sends a state file, `--use-measured-state LEG` the
topics'. Measured once through a node (library loaded, no warm-up): `call-walk --gait two_phase --segment
0.5119,0.4095,1 --from-state docs/closed_loop/state_example.json` (the paper case's toe-off, every joint rate off by
-0.1 rad/s, the base speed by -0.05 m/s) answered SUCCESS after 43 s (transition 71 iterations, periodic step,
termination); the recorded trajectory's first point equals the state's joints to 1.1e-16 rad and rad/s, its last is
at rest (7.8e-17 rad/s). `walk --from-state` (in-process) the same in 128 s under heavier load.

STATE.json: `{"joint_names": [6 names], "position": [6], "velocity": [6], "base": {"x", "z", "pitch", "vx", "vz",
"pitch_rate"}, "stance": "left" | "right" | "both"}` (joint order by name; optional `stamp_s`).

## The second engine: PyBullet

`biped-planner simulate --engine pybullet` (any of its inputs: a plan, a plan or walk bag, `--replan`) and the PyBullet
rows above run the same walk, servo and criteria in PyBullet 3.2.7 (PyPI; `biped_planner/sim/bullet.py`), a physics
engine with a contact model of its own:
- **The robot** is the project's URDF (`core.urdf.make_urdf`, the node's robot_description) with what a new user
  adds: a planar root (a fixed world link, prismatic x, prismatic z and a continuous pitch joint about +y to
  `base_link`: the same base x, z, pitch as MuJoCo's root) and collision shapes, as the URDF has visuals only: each
  foot a box the size of its sole (its heel and toe edges where the plan's point contacts are), the torso, femurs and
  tibias capsules as in MuJoCo, colliding with the floor only. Inertia from the file (`URDF_USE_INERTIA_FROM_FILE`),
  PyBullet's link damping (0.04 by default) set to 0, the joints' default velocity motors off.
- **Contact** is PyBullet's own: rigid constraints through its sequential-impulse solver with its defaults (contact
  ERP, split impulse, 50 iterations), no contact stiffness or damping set; Coulomb friction along two directions,
  mu 0.7 from planner.yaml on the feet (the floor 1: Bullet multiplies the two coefficients). No sphere radius,
  time constant or cone: the contact variants of the matrix are MuJoCo's (an elliptic cone is refused).
- **The servo** is the same law and gains as MuJoCo's actuators: tau = clip(effort + kp (q_ref - q) + kd (qd_ref -
  qd)), kd = 2 sqrt(0.1 kp), the 200 N m limit, the command held over each 0.5 ms control step. MuJoCo integrates
  the damping implicitly (`implicitfast`); PyBullet applies it as an explicit torque, and kd = 25 N m s/rad (Kp 1600)
  on the free foot (0.0034 kg m^2 about its ankle) needs a step below 0.27 ms to be stable: PyBullet steps at 0.1 ms,
  the PD recomputed at each of the 5 sub-steps; contact forces are their mean over the control step.
- **The same criteria**: the runs' fall checks (hip height, torso pitch, a link on the ground, 0.2 m off the path),
  "stood" over the last second of the 2 s hold, the push as a force at the torso's centre of mass, the re-plan at
  the actual toe-off (rear foot unloaded, state through core.state's checks).
- **Checked** by tests/test_sim_engine.py (10-18 s): standing straight under the PD the ground carries the weight
  (291.8 N) within 2 % in both engines; a 10 N push is held by friction, the mean ground force -10 N within 3 %
  (Newton over the run); dropped 5 cm the robot falls as g says (0.5 mm at 50 ms, no contact force in flight) and
  lands standing; limp it falls. A broken adapter (mass, joint axis, friction sign, contact) fails one of these.
- **Measured on this walk, open loop, no push** (Kp 800 / 1600, torso nominal; throw-away loop over
  `simulate_walk`): both engines stand; largest hip path error 6.7 / 4.1 mm in PyBullet against 18.6 / 15.1 mm in
  MuJoCo, joint errors 14 / 7.5 mrad against 14 / 8.7 mrad; the landing heel slides 0.04-0.33 mm in a double
  support against 1.8-3.3 mm in MuJoCo (`sim.metrics`, the walk's four double supports before the termination). A
  seven-step two-phase walk bag of the node's (`simulate --from-bag walk_... --engine pybullet`) stands at both gains
  too. At the re-planned toe-off the stance foot turns at 0.016 rad/s (Kp 1600) where MuJoCo's still turns at
  0.34-0.41 rad/s (the landing toe's impact, above): the rigid contact stops it at once.
- **Cost**: about 1.2 s of wall time per simulated second (MuJoCo 0.25 s), 10 000 PyBullet steps per second.

**The PyBullet falls, and why** (traced with throw-away loops over `simulate_replanned` in the run that added PyBullet;
the cells and times below are this run's, the Kp 800 / 1600 block of 12):
- *Open loop, 5 of 12 do not stand*, every one pushed: Kp 800 torso x0.9 (off_track at 5.13 s) and x1 (walked, not
  still), Kp 1600 torso x0.9, x1 and x1.1 (3.79, 3.92, 3.70 s); "off_track" is the hip 0.2 m behind its planned path.
  The push at mid single support of step 2 (2.2 s) puts the body 22-23 mm ahead and its torso 0.05-0.06 rad forward
  at the next heel strike (2.5 s); the time-indexed reference then holds it back, and from the next toe-off on the
  hip falls behind the plan and the torso tips backwards (-0.10 rad at 3.0 s, -0.28 rad at the stop, Kp 1600 torso
  x1). MuJoCo's pushed runs go the same way, later at Kp 1600 (walked, not still); only Kp 800 torso x1.1 stands in
  PyBullet (MuJoCo: falls at 5.07 s).
- *Re-planned with zero latency, 2 of 12 fall*: Kp 800 and 1600 with the torso x1.1 and pushed (4.82, 4.52 s,
  "off_track"; the same two cells fall in MuJoCo, 4.83 and 4.13 s). The re-plan from the pushed toe-off (2.70 s) is
  a hard step: its transition swings the torso back to -0.48 / -0.50 rad within 0.2-0.4 s (the original walk: -0.03
  rad), which the PD follows within 0.02-0.06 rad; in the termination (from 3.5 s) the 10 % heavier torso the
  planner does not know takes the robot off the plan, behind it at Kp 800 (hip 0.15 m behind at 4.7 s, torso -0.51
  rad against -0.29 planned) and ahead of it at Kp 1600 (0.17 m ahead at 4.3 s, torso +0.05 against -0.34). Kp 800
  torso x1.1 pushed stood open loop: there the re-plan made it worse.
- *From the command line*: `biped-planner simulate --replan --engine pybullet --kp 800 --segment 0.5119,0.4095,3
  --push 5 --latency zero` plans the walk again and gives the study's cell.
- *Re-planned with the measured latency = open loop*: the pushed re-plans took 1.2-5.9 s; those under 2.6 s (the
  re-planned walk's length from its toe-off) were taken 1.2-2.0 s after the toe-off, in the termination, and changed
  nothing; the others were dropped (Latency, and why the cells fail, above).

## Not run (future work)

The full product of the issue's matrix (gains x masses x every contact model x noise x pushes x engines, and several
walks of both gaits with speed changes): here the two-phase paper-case walk takes the gain x mass x push block in both
engines and each contact model, noise level and push size once at Kp 800, torso nominal, 5 N s; the three-phase walk
the gain x mass x push block in MuJoCo. Pushes at other phases and backwards, several re-plans per walk, Drake. A
re-plan at touchdown (a DSP-starting transient kind) and re-plans while a pushed stance foot is rolling on its toe (the
10 and 15 N s pushes: no toe-off state within 0.2 s of the planned one) need new step kinds in the planner.
"""


def markdown(report: dict[str, Any], command: str) -> str:
    rows = report["rows"]
    lines = ["# Closing the loop: re-planning from the measured state", "",
             f"Generated by `{command}` (MuJoCo, and PyBullet in the rows that say so; the planner in the same "
             "process). How re-planning works, what is "
             "measured and when: see the sections after the tables.", "", "## Summary", ""]
    lines += [f"- {x}" for x in summary_lines(rows)]
    lat = sorted(e["latency_s"] for r in rows for e in r["runs"]["re-planned, zero latency"]["events"]
                 if e["outcome"] == "planned" or e["outcome"].startswith("planned"))
    failed = sorted(e["latency_s"] for r in rows for e in r["runs"]["re-planned, zero latency"]["events"]
                    if e["outcome"].startswith("solver_failed"))
    if lat:
        lines.append(f"- re-plan wall time in this run (one transition NLP each, in-process): {lat[0]:.1f}-"
                     f"{lat[-1]:.1f} s, median {lat[len(lat) // 2]:.1f} s, over {len(lat)} re-plans; a step lasts "
                     f"{rows[0]['segments'][0][1] / rows[0]['segments'][0][0]:.2f} s"
                     + (f"; {len(failed)} re-plans failed after {failed[0]:.1f}-{failed[-1]:.1f} s" if failed else ""))
    lines += ["", "## Runs", "",
              "Walks planned from standing to standing (periodic steps from the gait library), tracked with joint PD "
              "+ "
              f"feed-forward (Kd = 2 sqrt({KD_INERTIA_KG_M2:g} Kp)), the walk sampled at {report['rate_hz']:g} Hz. "
              f"Push: a horizontal impulse on the torso over 0.1 s at mid single support of step {PUSH_STEP}. "
              f"Re-plans at the toe-offs that start steps {', '.join(map(str, REPLAN_STEPS))} (each only while no "
              "other plan is in flight); noise: Gaussian on the measured joint positions and rates.", "",
              "| gait | walk | variant | open loop | re-planned, zero latency | re-planned, measured latency | "
              "re-plan (zero-latency run): when, outcome, plan time, what the conversion adjusted / measured "
              "latency |", "|---|---|---|---|---|---|---|"]

    def cell(run: dict[str, Any]) -> str:
        return "stood" if run["stood"] else ("walked, not still" if run["walked"] else
                                             f"{run['stop']} at {run['t_stop_s']:.2f} s")

    for r in rows:
        runs = r["runs"]
        zero = runs["re-planned, zero latency"]["events"]
        late = runs["re-planned, measured latency"]["events"]
        events = "; ".join(f"step {e['step']} at {e['t_measured_s']:.3f} s: {e['outcome'][:90]}, {e['latency_s']:.1f} s"
                           + (f", adjusted {', '.join(f'{k} {v:+.4f}' for k, v in e['adjusted'].items())}"
                              if e["adjusted"] else "") for e in zero) or "-"
        events += " / measured latency: " + ("; ".join(
            f"taken at {e['t_applied_s']:.2f} s" if e["t_applied_s"] is not None else
            f"dropped, {e['latency_s']:.1f} s late" if e["outcome"].startswith("planned, but") else
            e["outcome"][:40] for e in late) or "-")
        lines.append(f"| {r['gait']} | {r['walk']} | {r['label']} | {cell(runs['open loop'])} | "
                     f"{cell(runs['re-planned, zero latency'])} | {cell(runs['re-planned, measured latency'])} | "
                     f"{events} |")
    lines += ["", NOTES]
    return "\n".join(lines) + "\n"
