"""`biped-planner call` (a running node's action, with progress) and `biped-planner replay` (a recorded bag):
the argparse wiring and the action client; the replay itself is in replay.py, the argument checks in cli_args.py."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import rclpy
from biped_planner_interfaces.action import PlanGait as PlanGaitAction
from rclpy.action import ActionClient
from rclpy.node import Node

from ..bags.rosbag import BagError, read_bag
from ..core.request import PROFILES
from . import conversions
from .action_client import wait_for_result
from .cli_args import for_field, integer, number, one_line_errors, seconds
from .replay import (
    FAST_HEARTBEAT_PERIOD_NS,
    HEARTBEAT_PERIOD_NS,
    MATCH_GRACE_S,
    ReplayError,
    ReplayOptions,
    fast_dds_writer_profile,
    load_qos_overrides,
    parse_remaps,
    replay,
)


def metrics_summary(metrics) -> dict:
    """GaitMetrics as plain JSON-able values (sequence fields arrive as array.array or numpy arrays)."""
    out = {}
    for k in metrics.get_fields_and_field_types():
        if k != "header":
            v = getattr(metrics, k)
            out[k] = v.tolist() if hasattr(v, "tolist") else list(v) if isinstance(v, (list, tuple)) else v
    return out


def _print_progress(gait: str, fb, stream=sys.stderr) -> None:
    text = (f"{gait}: {fb.stage:<9} round {fb.refinement_round} mesh {list(fb.intervals_per_phase)} "
            f"iter {fb.iteration:4d} f {fb.objective:11.5g} inf_pr {fb.primal_infeasibility:8.1e} "
            f"inf_du {fb.dual_infeasibility:8.1e} {fb.elapsed:6.1f} s")
    print("\r" + text, end="", file=stream, flush=True)


DISCOVERY_SETTLE_S = 1.0  # after the action server is visible, before sending the goal
FEEDBACK_DRAIN_S = 0.2  # after the result, for feedback still on its way


def _spin_for(node: Node, seconds: float) -> None:
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        rclpy.spin_once(node, timeout_sec=min(left, 0.05))


def cmd_call(args: argparse.Namespace) -> int:
    """Send one PlanGait goal, show its feedback, print the result; Ctrl-C cancels the goal."""
    rclpy.init()
    node = Node("biped_planner_call")
    try:
        client = ActionClient(node, PlanGaitAction, args.action)
        if not client.wait_for_server(timeout_sec=args.wait):
            print(f"error: action {args.action} not available after {args.wait:.0f} s", file=sys.stderr)
            return 3
        # The server's feedback writer has to discover this new process's reader too, or a short solve's feedback
        # is lost; DDS gives a client no way to ask, so allow discovery a moment.
        _spin_for(node, DISCOVERY_SETTLE_S)
        goal = PlanGaitAction.Goal(
            speed=args.speed, step_length=args.step_length, gait_type=args.gait,
            use_weight=args.weight is not None, weight=args.weight or 0.0, clearance=args.clearance or 0.0,
            num_steps=args.num_steps, sample_rate=args.sample_rate or 0.0, initial_guess=args.guess,
            seed=args.seed, profile=args.profile)
        show = (lambda m: _print_progress(args.gait, m.feedback)) if not args.json else None
        t0 = time.monotonic()
        sent = client.send_goal_async(goal, feedback_callback=show)
        rclpy.spin_until_future_complete(node, sent, timeout_sec=args.wait)
        handle = sent.result() if sent.done() else None
        if handle is None or not handle.accepted:
            print("error: goal rejected: the node is solving another plan (BUSY); try again", file=sys.stderr)
            return 2
        result = handle.get_result_async()
        status = wait_for_result(node, handle, result, t0, args.timeout)
        if status is not None:
            return status
        round_trip_s = time.monotonic() - t0
        _spin_for(node, FEEDBACK_DRAIN_S)  # feedback and result travel apart: take the feedback still queued
        if not args.json:
            print(file=sys.stderr)
        response = result.result().result
        summary = {"success": response.success, "error_code": response.error_code.val,
                   "error_name": conversions.CODE_NAMES.get(response.error_code.val, "?"), "message": response.message,
                   "answer_path": response.answer_path, "bag_path": response.bag_path,
                   "points": len(response.trajectory.points),
                   "round_trip_s": round_trip_s}
        if response.success:
            summary.update(metrics_summary(response.metrics))
        if args.json:
            print(json.dumps(summary))
        else:
            width = max(len(k) for k in summary)
            for k, v in summary.items():
                print(f"{k.ljust(width)}  {v:.6g}" if isinstance(v, float) else f"{k.ljust(width)}  {v}")
        return 0 if response.success else 2
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def cmd_replay(args: argparse.Namespace) -> int:
    """Republish a bag paced by the clock, writers with the recorded QoS, once its subscribers have matched."""
    if args.fast and not args.ack_timeout > 0:
        print("error: --fast waits on acknowledgements: give it --ack-timeout > 0", file=sys.stderr)
        return 2
    try:
        overrides = load_qos_overrides(Path(args.qos_profile_overrides_path)) if args.qos_profile_overrides_path else {}
        options = ReplayOptions(
            rate=args.rate, fast=args.fast, fast_window=args.fast_window, namespace=args.namespace,
            remaps=parse_remaps(args.remap), clock=args.clock, wait_for_subscribers_s=args.wait_for_subscribers,
            min_subscribers=args.subscribers, ack_timeout_s=args.ack_timeout, linger_s=args.linger,
            qos_overrides=overrides)
        messages = list(read_bag(Path(args.bag)))
    except (BagError, ReplayError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not messages:
        print(f"error: {args.bag}: no messages", file=sys.stderr)
        return 2
    # read when the participant and the node are made
    with fast_dds_writer_profile(FAST_HEARTBEAT_PERIOD_NS if args.fast else HEARTBEAT_PERIOD_NS):
        rclpy.init()
        node = Node("biped_planner_replay")
    try:
        report = replay(node, messages, options, warn=lambda text: print(f"warning: {text}", file=sys.stderr))
        acks = {None: "", True: "; all acknowledged",
                False: f"; WARNING: not every message acknowledged within {options.ack_timeout_s:g} s"}[report.acked]
        pace = (f"{report.stalled} windows without acks in time" if options.fast
                else f"latest {report.max_lag_s * 1e3:.1f} ms behind time")
        readers = {None: "", True: ", readers' side confirmed",
                   False: f", readers' side not confirmed (waited {MATCH_GRACE_S:g} s)"}[report.confirmed]
        print(f"replayed {report.messages} messages on {report.topics} topics in {report.played_s:.3f} s "
              f"(matching {report.matching_s:.2f} s{readers}, {pace}){acks}", file=sys.stderr)
        return 0
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def add_commands(sub: argparse._SubParsersAction) -> None:
    goal = PlanGaitAction.Goal  # numeric options are checked against its field types and documented ranges
    c = one_line_errors(sub.add_parser(
        "call", help="send a goal to a running biped_planner_node's ~/plan_gait action, with progress"))
    c.add_argument("--gait", required=True)
    c.add_argument("--speed", type=for_field(goal, "speed", above=0.0), required=True, help="m/s, > 0")
    c.add_argument("--step-length", type=for_field(goal, "step_length", above=0.0), required=True, help="m, > 0")
    c.add_argument("--weight", type=for_field(goal, "weight", minimum=0.0, maximum=1.0), default=None,
                   help="w of eq. 32, in [0, 1]")
    c.add_argument("--clearance", type=for_field(goal, "clearance", minimum=0.0), default=None, help="m")
    c.add_argument("--num-steps", type=for_field(goal, "num_steps"), default=0, help="0: the node's parameter")
    c.add_argument("--sample-rate", type=for_field(goal, "sample_rate", minimum=0.0), default=None, help="Hz")
    c.add_argument("--guess", default="", choices=("", "default", "random"))
    c.add_argument("--seed", type=for_field(goal, "seed"), default=0)
    c.add_argument("--profile", default="", choices=("", *PROFILES))
    c.add_argument("--action", default="/biped_planner/plan_gait")
    c.add_argument("--wait", type=seconds(), default=30.0, help="seconds to wait for the action server")
    c.add_argument("--timeout", type=seconds(), default=600.0, help="seconds to wait for the answer")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_call)
    r = one_line_errors(sub.add_parser(
        "replay", help="republish a recorded bag paced by its recorded times, with the recorded QoS"))
    r.add_argument("bag", help="bag folder (or its .mcap file)")
    pace = r.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=number(above=0.0, what="a playback rate"), default=1.0,
                      help="playback speed factor: recorded times divided by it (default 1)")
    pace.add_argument("--fast", action="store_true",
                      help="as fast as the readers allow: no clock; on each reliable topic, every --fast-window "
                           "messages wait for every reader's acknowledgement (best-effort topics: no wait)")
    r.add_argument("--fast-window", type=integer(1, 2**31 - 1, what="a count"), default=5, metavar="N",
                   help="--fast: messages per topic between waits for acknowledgements (default 5: half the usual "
                        "reader depth of 10; acknowledged means received, not yet taken by the callback)")
    r.add_argument("--wait-for-subscribers", type=seconds(), default=10.0, metavar="S",
                   help="wait up to S s for subscribers on the stream topics before playing (0: start at once)")
    r.add_argument("--subscribers", type=integer(1, 2**31 - 1, what="a count"), default=1, metavar="N",
                   help="matched subscribers each stream topic (and /clock) waits for (default 1)")
    r.add_argument("--namespace", default="", help="replay every topic under this namespace, e.g. /replay")
    r.add_argument("--remap", action="append", default=[], metavar="/FROM:=/TO", help="rename one topic")
    r.add_argument("--clock", action="store_true", help="publish /clock with the recorded times (use_sim_time)")
    r.add_argument("--qos-profile-overrides-path", default=None, metavar="FILE",
                   help="YAML: recorded topic -> history / depth / reliability / durability (as ros2 bag play)")
    r.add_argument("--ack-timeout", type=seconds(), default=5.0, metavar="S",
                   help="at the end, wait up to S s for reliable subscribers' acknowledgements (0: do not wait)")
    r.add_argument("--linger", type=seconds(), default=0.5, metavar="S",
                   help="keep latched topics up S s after the end")
    r.set_defaults(func=cmd_replay)
