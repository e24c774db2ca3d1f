"""`biped-planner` command line: plan (core only), and the ROS tools (call, replay) when rclpy is present."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence

from .errors import PlannerError, VerificationError
from .request import PROFILES

SUMMARY_ROWS = (
    ("status", "solver status", "{}"), ("iterations", "iterations", "{}"),
    ("solve_time_s", "solve time (s)", "{:.3f}"), ("build_time_s", "NLP build time (s)", "{:.2f}"),
    ("t_dsp1_s", "T_DSP1 (s)", "{:.4f}"), ("transition_margin_m", "ZMP margin at DSP->SSP (m)", "{:.4f}"),
    ("min_margin_m", "min ZMP margin over step (m)", "{:.4f}"), ("energy_j", "mechanical work (J)", "{:.3f}"),
    ("torque_squared", "torque-squared integral (N^2 m^2 s)", "{:.2f}"),
    ("cost_of_transport", "cost of transport (-)", "{:.4f}"), ("peak_torque_n_m", "peak torque (N m)", "{:.2f}"),
    ("hip_height_min_m", "hip height min (m)", "{:.4f}"), ("hip_height_max_m", "hip height max (m)", "{:.4f}"),
    ("intervals_per_phase", "mesh: intervals per phase", "{}"), ("mesh_rounds", "mesh: solves", "{}"),
    ("max_dynamics_residual", "dynamics residual, dense (rel.)", "{:.2e}"),
    ("max_constraint_violation", "constraint violation at colloc. pts", "{:.2e}"),
    ("max_path_violation_ratio", "worst dense figure / its threshold", "{:.2f}"),
    ("max_friction_violation_body_weights", "friction cone excess, dense (BW)", "{:.2e}"),
    ("max_zmp_outside_support_m", "ZMP outside support, dense (m)", "{:.2e}"),
    ("max_contact_drift_m", "contact drift, dense (m)", "{:.2e}"),
    ("periodicity_error", "periodicity error", "{:.2e}"),
)


def format_table(summaries: Sequence[dict]) -> str:
    """Side-by-side table of plan summaries (one column per plan)."""
    head = ["quantity"] + [str(s.get("gait", "?")) for s in summaries]
    rows = [head]
    for key, label, fmt in SUMMARY_ROWS:
        cells = [label]
        for s in summaries:
            v = s.get(key)
            cells.append("-" if v is None else (fmt.format(v) if not isinstance(v, float) or math.isfinite(v)
                                                 else str(v)))
        rows.append(cells)
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
             for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def _json_default(o: object) -> object:
    return float(o) if hasattr(o, "__float__") else str(o)


def cmd_plan(args: argparse.Namespace) -> int:
    from .planner import Planner
    from .request import PlanRequest

    request = PlanRequest(gait_type=args.gait, speed_m_s=args.speed, step_length_m=args.step_length,
                          weight=args.weight, clearance_height_m=args.clearance, guess=args.guess,
                          seed=args.seed, profile=args.profile)
    planner = Planner()
    try:
        # Validate before building anything, so a bad request answers at once.
        from .request import validate_request

        validate_request(request, planner.params)
        if not args.json:
            print(f"building the {args.gait} NLP and solving ...", file=sys.stderr, flush=True)
        result = planner.plan(request)
    except PlannerError as exc:
        if args.json:
            out = {"gait": args.gait, "success": False, "error": exc.code, "message": str(exc),
                   "status": getattr(exc, "status", None)}
            if isinstance(exc, VerificationError):
                out.update(exc.figures, failures=list(exc.failures),
                           intervals_per_phase=list(exc.intervals_per_phase))
            print(json.dumps(out, default=_json_default))
        else:
            print(f"error ({exc.code}): {exc}", file=sys.stderr)
        return 2
    summary = result.summary()
    if args.json:
        print(json.dumps(summary, default=_json_default))
    else:
        print(format_table([summary]))
    return 0


def cmd_urdf(args: argparse.Namespace) -> int:
    from .config import load_robot
    from .urdf import make_urdf

    text = make_urdf(load_robot())
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="biped-planner", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("plan", help="solve one periodic step with the planning core (no ROS)")
    p.add_argument("--gait", required=True, choices=("two_phase", "three_phase"))
    p.add_argument("--speed", type=float, required=True, help="average forward speed (m/s)")
    p.add_argument("--step-length", type=float, required=True, help="heel-to-heel step length (m)")
    p.add_argument("--weight", type=float, default=None, help="w of eq. 32, in [0, 1]")
    p.add_argument("--clearance", type=float, default=None, help="swing clearance h of eq. 26 (m)")
    p.add_argument("--guess", choices=("default", "random"), default="default")
    p.add_argument("--seed", type=int, default=0, help="seed of the random initial guess")
    p.add_argument("--profile", choices=PROFILES, default=None,
                   help="constraint profile (default: planner.yaml profiles.default)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_plan)
    u = sub.add_parser("urdf", help="print (or write) the robot's URDF generated from robot.yaml")
    u.add_argument("--out", default=None)
    u.set_defaults(func=cmd_urdf)
    try:
        from .analysis import cli as analysis_cli
        from .ros import cli_ros

        cli_ros.add_commands(sub)
        analysis_cli.add_commands(sub)
    except ImportError:  # rclpy or the interface package not installed: core commands only
        pass
    try:
        from .sim import cli as sim_cli
    except ImportError:  # mujoco not installed: no simulation commands
        sim_cli = None
    if sim_cli is not None:
        sim_cli.add_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
