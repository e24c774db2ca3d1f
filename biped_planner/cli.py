"""`biped-planner` command line: plan (core only), and the ROS tools (call, replay) when rclpy is present."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from .core.errors import PlannerError, VerificationError
from .core.request import PROFILES
from .core.summary import format_table


def _json_default(o: object) -> object:
    return float(o) if hasattr(o, "__float__") else str(o)


def cmd_plan(args: argparse.Namespace) -> int:
    from .core.answer import plan_with_library
    from .core.planner import Planner
    from .core.request import PlanRequest

    request = PlanRequest(gait_type=args.gait, speed_m_s=args.speed, step_length_m=args.step_length,
                          weight=args.weight, clearance_height_m=args.clearance, guess=args.guess,
                          seed=args.seed, profile=args.profile)
    planner = Planner()
    try:
        # Validate before building anything, so a bad request answers at once.
        from .core.request import validate_request

        validate_request(request, planner.params)
        if not args.json:
            print(f"building the {args.gait} NLP and solving ...", file=sys.stderr, flush=True)
        found = plan_with_library(planner, None, request)  # no library: the cold path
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
    summary = {**found.plan.summary(), "answer_path": found.answer_path}
    if args.json:
        print(json.dumps(summary, default=_json_default))
    else:
        print(format_table([summary]))
    return 0


def cmd_urdf(args: argparse.Namespace) -> int:
    from .core.config import load_robot
    from .core.urdf import make_urdf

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
    from .ros import cli_walk  # walk, call-walk: importable without rclpy (call-walk imports it when run)

    cli_walk.add_commands(sub)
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
