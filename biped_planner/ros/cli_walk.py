"""`biped-planner walk` (a walk planned in-process, core only; a bag when rclpy is present) and
`biped-planner call-walk` (the same request sent to a running node's ~/plan_walk action, with progress).

Importable without rclpy: the ROS parts are imported by the commands that need them.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from ..core.config import PROFILES
from ..core.errors import InvalidRequestError, PlannerError
from ..core.segments import UsageError, parse_segment
from ..core.urdf import DEFAULT_JOINT_NAMES
from .action_client import wait_for_result
from .cli_args import number, one_line_errors, seconds
from .params import MAX_SAMPLE_RATE_HZ

# core.walk (CasADi) is imported by the commands: `biped-planner --help` and the other commands stay fast.

DEFAULT_ACTION = "/biped_planner/plan_walk"
DISCOVERY_SETTLE_S = 1.0  # after the action server is visible, before sending the goal (feedback writer match)
FEEDBACK_DRAIN_S = 0.2  # after the result, for feedback still on its way


def parse_state(text: str | None) -> tuple[float, ...] | None:
    """--start-state: comma-separated numbers (a previous walk's end_state; the core checks the count), or None."""
    if text is None:
        return None
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UsageError("--start-state: comma-separated numbers expected (a previous walk's end_state)") from None


def measured_start(args: argparse.Namespace):
    """--from-state STATE.json: the measured state (core.state.MeasuredState) and its conversion to the planner's
    toe-off coordinates (core.state.ModelState), or (None, None). Raises UsageError, InvalidRequestError (a state
    the planner refuses: core.state's typed errors)."""
    if getattr(args, "from_state", None) is None:
        return None, None
    from ..core.config import load_robot
    from ..core.state import MeasuredState, to_model_state

    if args.start_state is not None:
        raise UsageError("--from-state and --start-state exclude each other")
    measured = MeasuredState.load(args.from_state)
    return measured, to_model_state(measured, load_robot())


def walk_request(args: argparse.Namespace, model_state=None):
    """The core WalkRequest of the walk / call-walk options (not yet validated). Raises UsageError. model_state
    (--from-state, converted): start "walking" from it."""
    from ..core.walk import WalkRequest

    if not args.segment:
        raise UsageError("at least one --segment SPEED,STEP_LENGTH,STEPS is needed")
    start, start_state = args.start, parse_state(args.start_state)
    if model_state is not None:
        start, start_state = "walking", model_state.start_state
    return WalkRequest(gait_type=args.gait, segments=tuple(parse_segment(s) for s in args.segment),
                       start=start, end=args.end, start_state=start_state,
                       weight=args.weight, clearance_height_m=args.clearance, profile=args.profile,
                       grid_tolerance=args.grid_tolerance)


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def _json_default(o: object) -> object:
    return float(o) if hasattr(o, "__float__") else str(o)


def _dumps(obj: Any) -> str:
    """JSON with NaN / inf as null (strict JSON)."""
    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v
    return json.dumps(clean(json.loads(json.dumps(obj, default=_json_default))))


class _Progress:
    """One line per step on stderr; the latest IPOPT iteration overwritten in place, at most 5 Hz."""

    def __init__(self, stream=sys.stderr) -> None:
        self.stream, self.t0, self.shown, self.lines = stream, time.monotonic(), 0.0, 0

    def __call__(self, w) -> None:  # core.walk.WalkProgress
        now = time.monotonic()
        head = f"{w.kind} {w.step + 1}/{w.total}"
        if w.solver is None:
            print(f"{chr(10) if self.lines else ''}{head}: planning ({now - self.t0:.1f} s)", end="", file=self.stream,
                  flush=True)
            self.lines += 1
        elif now - self.shown >= 0.2:
            self.shown = now
            p = w.solver
            print(f"\r{head}: round {p.refinement_round} iter {p.iteration:4d} inf_pr {p.primal_infeasibility:8.1e} "
                  f"inf_du {p.dual_infeasibility:8.1e} ({now - self.t0:.1f} s)", end="", file=self.stream, flush=True)


def cmd_walk(args: argparse.Namespace) -> int:
    """Plan a walk in-process (periodic steps from the shipped gait library); --bag-dir records it."""
    from ..core.answer import plan_with_library
    from ..core.config import load_planner
    from ..core.library.lookup import load_library
    from ..core.library.pieces import library_steps
    from ..core.planner import Planner
    from ..core.walk import plan_walk, validate_walk

    try:
        _, model_state = measured_start(args)
        request = walk_request(args, model_state)
    except UsageError as exc:
        return _fail(str(exc))
    except InvalidRequestError as exc:
        return _fail(f"{exc.code}: {exc}")
    leg = "left" if model_state is None else model_state.support_leg  # the first step's support leg
    rate = load_planner().walk.sample_rate_hz if args.rate is None else args.rate
    record = None
    if args.bag_dir:
        try:
            from ..bags.rosbag import BagError
            from . import conversions, recording
            record = (conversions, recording, BagError)
        except ImportError as exc:
            return _fail(f"--bag-dir needs rclpy and biped_planner_interfaces ({exc.name} not importable)")
    planner = Planner()
    try:
        validate_walk(request, planner.params)
        from ..core.multistep import validate_sample_rate

        for i, seg in enumerate(request.segments):
            try:
                validate_sample_rate(rate, seg.step_length_m / seg.speed_m_s)
            except InvalidRequestError as exc:
                raise InvalidRequestError("rate", f"segments[{i}]: {exc.reason}") from None
    except InvalidRequestError as exc:
        return _fail(f"{exc.code}: {exc}")
    library = load_library("default", planner.robot, planner.params).library

    def periodic(r):
        found = plan_with_library(planner, library, r)
        return found.plan, found.answer_path

    out: dict[str, Any] = {"success": False, "error_name": "", "message": "", "answer_path": "", "steps": [],
                           "bag_path": ""}
    try:
        walk = plan_walk(planner, request, periodic=periodic, progress=None if args.json else _Progress(),
                         stored=library_steps(planner, library, request))
    except PlannerError as exc:
        if not args.json:
            print(file=sys.stderr)
            return _fail(f"{exc.code}: {exc}")
        out.update(error_name=exc.code.upper(), message=str(exc))
        print(_dumps(out))
        return 2
    if not args.json:
        print(file=sys.stderr)
    summary = walk.summary()
    out.update(success=True, error_name="SUCCESS", message="", answer_path="walk", steps=summary["steps"],
               duration_s=summary["duration_s"], timings_s=summary["timings_s"], end_state=summary["end_state"])
    if model_state is not None:  # --from-state: what the conversion measured and changed, the first sample
        s0 = walk.samples(rate, list(DEFAULT_JOINT_NAMES), leg)
        out.update(first_support_leg=leg, state_adjusted=model_state.adjusted, state_residuals=model_state.residuals,
                   first_sample={"position": s0.positions[:, 0].tolist(), "velocity": s0.velocities[:, 0].tolist()})
    if record is not None:
        conversions, recording, bag_error = record
        samples, trajectory, zmp, metrics, resolved = conversions.walk_messages(
            walk, rate, list(DEFAULT_JOINT_NAMES), leg, "world", planner.params.friction_coefficient)
        try:
            out["bag_path"] = str(recording.record_walk(Path(args.bag_dir), resolved, trajectory, zmp, metrics,
                                                        samples, "world"))
        except bag_error as exc:
            out.update(success=False, error_name="RECORDING_FAILED", message=str(exc))
    if args.json:
        print(_dumps(out))
    else:
        _print_steps(out["steps"])
        print(f"duration {walk.duration_s:.3f} s, planned in {walk.timings_s.get('total_s', math.nan):.1f} s"
              + (f"; bag {out['bag_path']}" if out["bag_path"] else ""))
        if not out["success"]:
            return _fail(f"{out['error_name'].lower()}: {out['message']}")
    return 0 if out["success"] else 2


def _print_steps(steps: list[dict]) -> None:
    print(f"{'#':>3} {'kind':<12}{'seg':>4} {'period s':>9} {'speed':>7} {'iter':>5} {'plan s':>7}  gate")
    for s in steps:
        v = s.get("verification", {})
        gate = ", ".join(f"{k} {v[k]:.2e}" for k in ("max_dynamics_residual", "max_constraint_violation")
                         if isinstance(v.get(k), (int, float)))
        print(f"{s['index']:>3} {s['kind']:<12}{s['segment']:>4} {s['period_s']:>9.4f} {s['speed_m_s']:>7.4f} "
              f"{s['iterations']:>5} {s['plan_time_s']:>7.1f}  {gate}")


def step_summary(index: int, kind: str, segment: int, metrics, answer_path: str = "") -> dict:
    """One step of a PlanWalk result as the `walk --json` step entries (what GaitMetrics carries)."""
    return {"index": index, "kind": kind, "segment": segment, "answer_path": answer_path,
            "gait_type": metrics.gait_type,
            "period_s": metrics.period, "speed_m_s": metrics.speed, "step_length_m": metrics.step_length,
            "iterations": int(metrics.iterations), "solve_time_s": metrics.solve_time,
            "intervals_per_phase": [int(n) for n in metrics.intervals_per_phase], "profile": metrics.profile,
            "verification": dict(zip(metrics.verification_names, (float(x) for x in metrics.verification_values))),
            "metrics": {"energy_j": metrics.energy, "min_margin_m": metrics.min_margin,
                        "transition_margin_m": metrics.transition_margin, "peak_torque_n_m": metrics.peak_torque}}


def cmd_call_walk(args: argparse.Namespace) -> int:
    """Send one PlanWalk goal to a running node, show its progress, print the result; Ctrl-C cancels it."""
    measured = None
    try:
        request = walk_request(args)
        if args.from_state is not None:  # sent as measured; the node validates and converts it
            from ..core.state import MeasuredState

            if args.start_state is not None:
                raise UsageError("--from-state and --start-state exclude each other")
            measured = MeasuredState.load(args.from_state)
    except UsageError as exc:
        return _fail(str(exc))
    except InvalidRequestError as exc:
        return _fail(f"{exc.code}: {exc}")
    try:
        import rclpy
        from biped_planner_interfaces.action import PlanWalk as PlanWalkAction
        from biped_planner_interfaces.msg import WalkSegment as WalkSegmentMsg
        from rclpy.action import ActionClient
        from rclpy.node import Node

        from . import conversions
    except ImportError as exc:
        return _fail(f"call-walk needs rclpy and biped_planner_interfaces ({exc.name} not importable)")
    goal = PlanWalkAction.Goal(
        gait_type=request.gait_type, start=request.start, end=request.end,
        start_state=list(request.start_state or ()), use_weight=request.weight is not None,
        weight=request.weight or 0.0, clearance=request.clearance_height_m or 0.0, sample_rate=args.rate or 0.0,
        profile=request.profile or "", grid_tolerance=request.grid_tolerance)
    if measured is not None:
        from ..core.state import BASE_FIELDS

        goal.measured_joint_names = list(measured.joint_names)
        goal.measured_position, goal.measured_velocity = list(measured.position), list(measured.velocity)
        goal.measured_base = [float(getattr(measured.base, k)) for k in BASE_FIELDS]
        goal.measured_stance = measured.stance
        if measured.stamp_s is not None:
            goal.measured_stamp.sec = int(math.floor(measured.stamp_s))
            goal.measured_stamp.nanosec = int((measured.stamp_s - math.floor(measured.stamp_s)) * 1e9)
    elif args.use_measured_state is not None:
        goal.use_measured_state, goal.measured_stance = True, args.use_measured_state
    try:
        goal.segments = [WalkSegmentMsg(speed=s.speed_m_s, step_length=s.step_length_m, steps=s.steps)
                         for s in request.segments]
    except (AssertionError, ValueError, TypeError) as exc:  # e.g. a negative step count does not fit uint32
        return _fail(f"--segment: {exc}")
    rclpy.init()
    node = Node("biped_planner_call_walk")
    try:
        client = ActionClient(node, PlanWalkAction, args.action)
        # The node streams a walk's planned leading steps on <namespace>/walk_stream: the first is its first step.
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from trajectory_msgs.msg import JointTrajectory

        stream: list[float] = []  # monotonic arrival time of each chunk
        node.create_subscription(JointTrajectory, stream_topic(args.action), lambda _m: stream.append(time.monotonic()),
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        if not client.wait_for_server(timeout_sec=args.wait):
            _fail(f"action {args.action} not available after {args.wait:.0f} s")
            return 3  # as `call`
        end = time.monotonic() + DISCOVERY_SETTLE_S
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)

        def show(m) -> None:
            fb = m.feedback
            print(f"\r{fb.kind or '-'} {fb.step + 1}/{fb.total}: {fb.stage:<9} round {fb.refinement_round} "
                  f"iter {fb.iteration:4d} inf_pr {fb.primal_infeasibility:8.1e} inf_du {fb.dual_infeasibility:8.1e}"
                  f" {fb.elapsed:6.1f} s   ", end="", file=sys.stderr, flush=True)

        t0 = time.monotonic()
        sent = client.send_goal_async(goal, feedback_callback=None if args.json else show)
        rclpy.spin_until_future_complete(node, sent, timeout_sec=args.wait)
        handle = sent.result() if sent.done() else None
        if handle is None or not handle.accepted:
            return _fail("goal rejected: the node is solving another plan (BUSY); try again")
        accepted = time.monotonic()
        result = handle.get_result_async()
        status = wait_for_result(node, handle, result, t0, args.timeout)
        if status is not None:
            return status
        round_trip_s = time.monotonic() - t0
        end = time.monotonic() + FEEDBACK_DRAIN_S
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        if not args.json:
            print(file=sys.stderr)
        r = result.result().result
        out = {"success": r.success, "error_code": r.error_code.val,
               "error_name": conversions.CODE_NAMES.get(r.error_code.val, "?"), "message": r.message,
               "answer_path": r.answer_path,
               "steps": [step_summary(k, kind, int(seg), m, path) for k, (kind, seg, m, path) in enumerate(
                   zip(r.step_kinds, r.step_segments, r.metrics, list(r.step_answer_paths) or [""] * len(r.metrics)))],
               "bag_path": r.bag_path, "points": len(r.trajectory.points), "end_state": list(r.end_state) or None,
               "round_trip_s": round_trip_s,
               # goal accepted -> the walk's first step (its first streamed chunk) received; null: none came
               "first_step_s": next((t - accepted for t in stream if t >= accepted), None),
               "stream_chunks": sum(t >= accepted for t in stream)}
        if args.json:
            print(_dumps(out))
        else:
            if out["steps"]:
                _print_steps([{**s, "plan_time_s": s["solve_time_s"]} for s in out["steps"]])
            print(f"{out['error_name']}: {r.message}" + (f"\nbag {r.bag_path}" if r.bag_path else ""))
        return 0 if r.success else 2
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def stream_topic(action: str) -> str:
    """The node's walk stream beside its ~/plan_walk action: /ns/node/plan_walk -> /ns/node/walk_stream."""
    return action.rsplit("/", 1)[0] + "/walk_stream"


def _walk_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--gait", required=True, help="two_phase | three_phase")
    p.add_argument("--segment", action="append", default=[], metavar="SPEED,STEP_LENGTH,STEPS",
                   help="one segment: speed (m/s), step length (m), periodic steps; repeat for more")
    p.add_argument("--start", default="standing", help="standing (default) or walking (needs --start-state)")
    p.add_argument("--start-state", default=None, metavar="V1,...,V14",
                   help="--start walking: a previous walk's end_state (q, qd at toe-off)")
    p.add_argument("--from-state", default=None, metavar="STATE.json",
                   help="re-plan from a measured state at toe-off (docs/closed_loop.md): {joint_names, position, "
                        "velocity, base: {x, z, pitch, vx, vz, pitch_rate}, stance}; implies --start walking")
    p.add_argument("--end", default="standing", help="standing (default) or walking (the last segment's state)")
    p.add_argument("--weight", type=number(0.0, 1.0), default=None, help="w of eq. 32, in [0, 1]")
    p.add_argument("--clearance", type=number(above=0.0), default=None, help="swing clearance h of eq. 26 (m)")
    p.add_argument("--profile", choices=PROFILES, default=None,
                   help="constraint profile (default: planner.yaml profiles.default)")
    p.add_argument("--rate", type=number(above=0.0, maximum=MAX_SAMPLE_RATE_HZ, what="a sample rate (Hz)"),
                   default=None, help=f"trajectory sample rate (Hz, at most {MAX_SAMPLE_RATE_HZ:g}, as the node's; "
                   "default: walk planner.yaml walk.sample_rate_hz, call-walk the node's walk_sample_rate_hz)")
    p.add_argument("--grid-tolerance", type=number(0.0, 1.0), default=0.0, metavar="REL",
                   help="walk each segment at the nearest stored library gait within this relative tolerance of "
                        "its speed and step length (stored walk pieces: no solve); default 0: as asked")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Register `walk` and `call-walk`."""
    w = one_line_errors(sub.add_parser("walk", help="plan a walk (standing -> segments -> standing) with the "
                                                    "planning core"))
    _walk_options(w)
    w.add_argument("--bag-dir", default=None, help="record the walk's bag here (needs rclpy)")
    w.set_defaults(func=cmd_walk)
    c = one_line_errors(sub.add_parser("call-walk", help="send a walk to a running biped_planner_node's ~/plan_walk "
                                                         "action"))
    _walk_options(c)
    c.add_argument("--action", default=DEFAULT_ACTION)
    c.add_argument("--use-measured-state", default=None, metavar="STANCE", choices=("left", "right", "both"),
                   help="re-plan from the node's latest measured joints and odometry, this leg in stance")
    c.add_argument("--wait", type=seconds(), default=30.0, help="seconds to wait for the action server")
    c.add_argument("--timeout", type=seconds(), default=1800.0, help="seconds to wait for the answer")
    c.set_defaults(func=cmd_call_walk)
