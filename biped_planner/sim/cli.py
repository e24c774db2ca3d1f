"""`biped-planner simulate` and `simulate-study` (registered by biped_planner.cli when mujoco is installed)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from ..core.errors import PlannerError
from .planning import NodeLikePlanner, make_request
from .runner import ENGINES, SimConfig

DEFAULTS = SimConfig()


def add_sim_options(p: argparse.ArgumentParser) -> None:
    """Gains and simulator settings shared by simulate and simulate-study."""
    p.add_argument("--rate", type=float, default=DEFAULTS.rate_hz, help="trajectory sample rate (Hz)")
    p.add_argument("--kd", type=float, default=None,
                   help="derivative gain (N m s/rad); default 2 sqrt(I kp), I from --kd-inertia")
    p.add_argument("--timestep", type=float, default=DEFAULTS.timestep_s, help="MuJoCo time step (s)")
    p.add_argument("--contact-time-constant", type=float, default=DEFAULTS.contact_time_constant_s,
                   help="MuJoCo contact solref time constant (s), critically damped")
    p.add_argument("--library", default="default",
                   help="plan as the node does, from this gait library: 'default' (the shipped one), 'none' (cold "
                        "from the default guess), or a folder")


def config_from(args: argparse.Namespace, **changes: object) -> SimConfig:
    """SimConfig from the shared options plus per-run changes."""
    return dataclasses.replace(DEFAULTS, rate_hz=args.rate, kd_n_m_s_rad=args.kd, timestep_s=args.timestep,
                               contact_time_constant_s=args.contact_time_constant, **changes)


def cmd_simulate(args: argparse.Namespace) -> int:
    from .figures import plot_run
    from .metrics import format_metrics, run_metrics
    from .runner import simulate_reference

    config = config_from(args, kp_n_m_rad=args.kp, num_steps=args.steps, torso_mass_scale=args.torso_mass_scale,
                         kd_inertia_kg_m2=args.kd_inertia, engine=args.engine)
    if args.engine != "mujoco" and args.return_map is not None:
        print("error: --return-map perturbs MuJoCo's state; use --engine mujoco", file=sys.stderr)
        return 2
    if args.replan:
        return _simulate_replan(args, config)
    try:
        if args.from_bag:
            from .reference import from_bag, from_walk_bag, is_walk_bag

            if is_walk_bag(Path(args.from_bag)):
                return _simulate_walk_bag(args, config, from_walk_bag(Path(args.from_bag)))
            reference = from_bag(Path(args.from_bag))
        else:
            from .reference import from_plan

            request = make_request(args.gait, args.speed, args.step_length, args.profile)
            if not args.json:
                print(f"planning {args.gait} ...", file=sys.stderr, flush=True)
            plan, how = NodeLikePlanner(args.library).plan(request)
            if not args.json:
                print(f"planned from: {how}", file=sys.stderr, flush=True)
            steps = max(config.num_steps, args.return_map + 2) if args.return_map is not None else config.num_steps
            reference = from_plan(plan, steps, config.rate_hz, config.first_support_leg)
    except (PlannerError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.return_map is not None:
        from .returnmap import format_return_map, step_return_map

        try:
            result = step_return_map(reference, config, args.return_map)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(json.dumps({"step": result.step, "spectral_radius": result.spectral_radius,
                          "eigenvalues": [[v.real, v.imag] for v in result.eigenvalues],
                          "dominant_mode": result.dominant_mode.tolist()}) if args.json
              else format_return_map(result))
        return 0
    run = simulate_reference(reference, config)
    metrics = run_metrics(run)
    if args.figure:
        metrics["figure"] = str(plot_run(run, Path(args.figure), f"{reference.label}, kp {config.kp_n_m_rad:g}"))
    if args.bag:
        from .bag import write_run_bag

        metrics["bag"] = str(write_run_bag(run, Path(args.bag)))
    print(json.dumps(metrics) if args.json else format_metrics(metrics))
    return 0 if not run.fell else 1


def _simulate_walk_bag(args: argparse.Namespace, config: SimConfig, reference) -> int:
    """A walk bag from standing still through the whole walk, then its last posture held: walked, stood?"""
    from .figures import plot_run
    from .walking import simulate_walk

    result, run = simulate_walk(reference, config)
    out = dataclasses.asdict(result) | {"steps": reference.num_steps, "duration_s": float(reference.t[-1]),
                                        "hold_s": reference.hold_s}
    if args.figure:
        out["figure"] = str(plot_run(run, Path(args.figure), f"{reference.label}, kp {config.kp_n_m_rad:g}"))
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{reference.label}: {reference.num_steps} steps, {reference.t[-1] - reference.hold_s:.2f} s, then "
              f"{reference.hold_s:g} s holding the last posture (kp {config.kp_n_m_rad:g})")
        print(f"  walked the whole walk: {'yes' if result.walked else 'no'} ({result.stop_reason} at "
              f"{result.t_stop_s:.2f} s)")
        print(f"  stood at the end: {'yes' if result.stood else 'no'} (last second: base travel "
              f"{result.final_travel_m * 1e3:.2f} mm, pitch change {result.final_pitch_range_rad:.4f} rad)")
    return 0 if result.stood else 1


def _simulate_replan(args: argparse.Namespace, config: SimConfig) -> int:
    """simulate --replan: plan a walk (--segment, or --speed / --step-length x --steps), track it open loop and
    re-planned from the measured state at --replan-step toe-offs (docs/closed_loop.md); one JSON object."""
    from ..core.planner import Planner
    from ..core.segments import UsageError, parse_segment
    from ..core.walk import WalkRequest, plan_walk
    from .replan import ReplanConfig, Replanner, simulate_replanned
    from .replan_study import _library_periodic

    try:
        segments = tuple(parse_segment(x) for x in args.segment) if args.segment else (
            parse_segment(f"{args.speed},{args.step_length},{args.steps}"),)
    except UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    latency = args.latency if args.latency in ("measured", "zero") else float(args.latency)
    planner = Planner()
    periodic = _library_periodic(planner) if args.library == "default" else None
    rate = planner.params.walk.sample_rate_hz if args.rate == DEFAULTS.rate_hz else args.rate
    config = dataclasses.replace(config, rate_hz=rate)
    try:
        print("planning the walk ...", file=sys.stderr, flush=True)
        walk = plan_walk(planner, WalkRequest(args.gait, segments, profile=args.profile), periodic=periodic)
    except PlannerError as exc:
        print(f"error: {exc.code}: {exc}", file=sys.stderr)
        return 2
    out = {"steps": [s.kind for s in walk.steps], "runs": {}}
    replanner = Replanner(planner, periodic, args.replan_mode)
    for name, steps in (("open_loop", ()), ("replanned", tuple(args.replan_step))):
        rc = ReplanConfig(replan_steps=steps, latency=latency, push_n_s=args.push, push_step=args.push_step,
                          noise_position_rad=args.noise_position, noise_velocity_rad_s=args.noise_velocity,
                          seed=args.seed)
        r = simulate_replanned(walk, config, rc, replanner if steps else None, rate)
        out["runs"][name] = {"walked": r.walked, "stood": r.stood, "stop_reason": r.stop_reason,
                             "t_stop_s": r.t_stop_s, "final_travel_m": r.final_travel_m,
                             "events": [dataclasses.asdict(e) for e in r.events]}
    print(json.dumps(out, default=float))
    return 0 if out["runs"]["replanned"]["walked"] else 1


def cmd_closed_loop_study(args: argparse.Namespace) -> int:
    from .replan_study import markdown, run_study

    out = Path(args.out)
    if args.render:  # the tables again from OUT/closed_loop/study.json (a finished or interrupted run)
        from ..core.config import load_planner

        report = {"rows": json.loads((out / "closed_loop" / "study.json").read_text()),
                  "rate_hz": load_planner().walk.sample_rate_hz}
    else:
        report = run_study(out, progress=lambda m: print(m, file=sys.stderr, flush=True))
    (out / "closed_loop.md").write_text(markdown(report, "biped-planner closed-loop-study --out " + args.out))
    print(out / "closed_loop.md")
    return 0


def cmd_study(args: argparse.Namespace) -> int:
    from .study import StudySpec, run_study

    if args.kd is not None and len(args.kd_inertia) > 1:
        print("error: --kd fixes kd for every run; several --kd-inertia values would compare nothing", file=sys.stderr)
        return 2
    spec = StudySpec(gains=tuple(args.kp), num_steps=args.steps, profiles=tuple(args.profile or [None]),
                     requests=tuple(StudySpec.parse_request(r) for r in args.request) if args.request else None,
                     mass_scales=tuple(args.torso_mass_scale), kd_inertias_kg_m2=tuple(args.kd_inertia))
    run_study(spec, config_from(args), Path(args.out), args.library)
    return 0


def cmd_walk_study(args: argparse.Namespace) -> int:
    from .walking import markdown, run_study

    out = Path(args.out)
    if args.variants:
        from . import walk_variants

        report = walk_variants.run_variants(progress=lambda m: print(m, file=sys.stderr, flush=True))
        print(walk_variants.write(report, out, f"biped-planner walk-study --variants --out {args.out}"))
        return 0
    report = run_study(out, tuple(args.gait), args.rate, progress=lambda m: print(m, file=sys.stderr, flush=True))
    command = ("biped-planner walk-study --out " + args.out
               + (" --gait " + " ".join(args.gait) if tuple(args.gait) != ("two_phase", "three_phase") else "")
               + (f" --rate {args.rate:g}" if args.rate is not None else ""))
    (out / "walking.md").write_text(markdown(report, command))
    print(out / "walking.md")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Register simulate, simulate-study and walk-study."""
    w = sub.add_parser("walk-study", help="plan the study walks, check and simulate them -> OUT/walking.md + figures")
    w.add_argument("--out", default="docs", help="folder of walking.md (figures and study.json in walking/)")
    w.add_argument("--gait", nargs="+", choices=("two_phase", "three_phase"), default=["two_phase", "three_phase"])
    w.add_argument("--rate", type=float, default=None,
                   help="trajectory sample rate (Hz; default planner.yaml walk.sample_rate_hz, the walks' default)")
    w.add_argument("--variants", action="store_true",
                   help="only the sample-rate and model-variant figures (OUT/walking/variants.md)")
    w.set_defaults(func=cmd_walk_study)

    p = sub.add_parser("simulate", help="re-simulate a plan (a bag, or a request planned now) in MuJoCo")
    p.add_argument("--from-bag", metavar="PLAN_BAG", help="simulate the trajectory of this plan bag")
    p.add_argument("--gait", choices=("two_phase", "three_phase"), default="two_phase")
    p.add_argument("--speed", type=float, default=0.5119, help="m/s")
    p.add_argument("--step-length", type=float, default=0.4095, help="m")
    p.add_argument("--profile", default=None, help="planner profile (when the planner has profiles)")
    p.add_argument("--steps", type=int, default=DEFAULTS.num_steps, help="steps to walk")
    p.add_argument("--kp", type=float, default=DEFAULTS.kp_n_m_rad, help="proportional gain (N m/rad)")
    p.add_argument("--torso-mass-scale", type=float, default=1.0, help="simulated torso mass / Table 1")
    p.add_argument("--engine", choices=ENGINES, default="mujoco",
                   help="physics engine: mujoco, or pybullet (the URDF with a planar root, PyBullet's own contact; "
                        "docs/closed_loop.md)")
    p.add_argument("--kd-inertia", type=float, default=DEFAULTS.kd_inertia_kg_m2,
                   help="kg m^2: kd = 2 sqrt(I kp) unless --kd is given (0.1, the default, is the issue's choice)")
    add_sim_options(p)
    p.add_argument("--return-map", type=int, metavar="STEP", default=None,
                   help="instead of walking, print the linearised step-to-step map's multipliers, from the middle "
                        "of single support of step STEP to the next (docs/robustness.md)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--figure", metavar="PNG", help="write CoP/ZMP, hip height, torso pitch, stick diagram")
    p.add_argument("--bag", metavar="DIR", help="record the simulated run as a bag in DIR")
    r = p.add_argument_group("closed loop (docs/closed_loop.md)")
    r.add_argument("--replan", action="store_true", help="plan a walk, track it open loop and re-planned from the "
                   "simulated measured state at --replan-step toe-offs; one JSON object")
    r.add_argument("--segment", action="append", default=[], metavar="SPEED,STEP_LENGTH,STEPS",
                   help="--replan: a walk segment (repeat); default --speed,--step-length,--steps")
    r.add_argument("--replan-step", type=int, nargs="+", default=[3], help="re-plan at the toe-offs of these steps")
    r.add_argument("--replan-mode", choices=("step", "walk"), default="step",
                   help="step: re-plan the measured step only, keep the walk's later steps; walk: the whole remainder")
    r.add_argument("--latency", default="measured",
                   help="measured (the plan's wall time, the simulation runs on meanwhile), zero, or seconds")
    r.add_argument("--push", type=float, default=0.0, help="horizontal push on the torso (N s), 0.1 s long")
    r.add_argument("--push-step", type=int, default=2, help="the push at mid single support of this step")
    r.add_argument("--noise-position", type=float, default=0.0, help="joint position noise, std (rad)")
    r.add_argument("--noise-velocity", type=float, default=0.0, help="joint rate noise, std (rad/s)")
    r.add_argument("--seed", type=int, default=0, help="noise seed")
    p.set_defaults(func=cmd_simulate)
    c = sub.add_parser("closed-loop-study", help="open loop vs re-planned from the measured state -> "
                                                 "OUT/closed_loop.md")
    c.add_argument("--out", default="docs", help="folder of closed_loop.md (study.json in closed_loop/)")
    c.add_argument("--render", action="store_true", help="only write closed_loop.md again from closed_loop/study.json")
    c.set_defaults(func=cmd_closed_loop_study)

    s = sub.add_parser("simulate-study", help="requests x gains x model error -> OUT/simulation.md + figures")
    s.add_argument("--out", default="docs", help="folder of simulation.md (figures in figures/simulation/)")
    s.add_argument("--kp", type=float, nargs="+", default=[200.0, 400.0, 800.0, 1600.0])
    s.add_argument("--steps", type=int, default=20)
    s.add_argument("--torso-mass-scale", type=float, nargs="+", default=[1.0, 1.05])
    s.add_argument("--kd-inertia", type=float, nargs="+", default=[DEFAULTS.kd_inertia_kg_m2],
                   help="kg m^2, one or more: each plan is tracked with kd = 2 sqrt(I kp) for each (unless --kd)")
    s.add_argument("--request", nargs="*", metavar="SPEED:STEP",
                   help="requests as speed:step_length (m/s:m); default: the paper case and five others")
    s.add_argument("--profile", nargs="*", help="planner profiles to compare (when the planner has profiles)")
    add_sim_options(s)
    s.set_defaults(func=cmd_study)
