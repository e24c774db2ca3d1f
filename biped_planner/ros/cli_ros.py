"""`biped-planner call` (a running node's action, with progress) and `biped-planner replay` (a recorded bag)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import rclpy
from biped_planner_interfaces.action import PlanGait as PlanGaitAction
from rclpy.action import ActionClient
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from ..core.request import PROFILES
from . import conversions
from .bag import BagError, read_bag
from .msgdefs import message_class


def qos_from_recording(qos: dict) -> QoSProfile:
    return QoSProfile(
        depth=int(qos.get("depth", 10) or 10), history=HistoryPolicy.KEEP_LAST,
        reliability=(ReliabilityPolicy.BEST_EFFORT if qos.get("reliability") == "best_effort"
                     else ReliabilityPolicy.RELIABLE),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if qos.get("durability") == "transient_local"
                    else DurabilityPolicy.VOLATILE))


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
        try:
            while not result.done():
                rclpy.spin_once(node, timeout_sec=0.1)
                if time.monotonic() - t0 > args.timeout:
                    print(f"\nerror: no answer within {args.timeout:.0f} s; cancelling", file=sys.stderr)
                    handle.cancel_goal_async()
                    rclpy.spin_until_future_complete(node, result, timeout_sec=2.0)
                    return 4
        except KeyboardInterrupt:
            print("\ncancelling ...", file=sys.stderr)
            handle.cancel_goal_async()
            rclpy.spin_until_future_complete(node, result, timeout_sec=2.0)
            if not result.done():
                return 130
        round_trip_s = time.monotonic() - t0
        _spin_for(node, FEEDBACK_DRAIN_S)  # feedback and result travel apart: take the feedback still queued
        if not args.json:
            print(file=sys.stderr)
        response = result.result().result
        summary = {"success": response.success, "error_code": response.error_code.val,
                   "error_name": conversions.CODE_NAMES.get(response.error_code.val, "?"), "message": response.message,
                   "bag_path": response.bag_path, "points": len(response.trajectory.points),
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


def replay_topic(name: str, namespace: str, remaps: dict[str, str]) -> str:
    """A recorded topic's name on replay: remapped if asked, else under `namespace` (if any)."""
    if name in remaps:
        return remaps[name]
    ns = namespace.strip("/")
    return f"/{ns}{name}" if ns else name


def _parse_remaps(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        src, sep, dst = item.partition(":=")
        if not sep or not src.startswith("/") or not dst.startswith("/"):
            raise ValueError(f"--remap wants /from:=/to, got {item!r}")
        out[src] = dst
    return out


def _wait_for_subscribers(node: Node, matched: dict[str, int], deadline_s: float, settle_s: float = 0.5) -> bool:
    """Until every stream topic (volatile: a late subscriber misses it) has a matched subscriber; once one
    has, the others get settle_s more (topics nobody listens to do not hold the replay up).

    `matched` is kept by the publishers' matched events: a writer-reader match at the DDS level. The graph's
    subscription count can say "matched" a few hundred ms earlier, and what is published meanwhile is lost."""
    t_end = time.monotonic() + deadline_s
    while time.monotonic() < t_end:
        rclpy.spin_once(node, timeout_sec=0.02)
        if matched and all(matched.values()):
            return True
        if any(matched.values()):
            t_end = min(t_end, time.monotonic() + settle_s)
    return any(matched.values())


def cmd_replay(args: argparse.Namespace) -> int:
    """Republish a bag with its timing and QoS once its subscribers match; nothing lost (reliable topics acked)."""
    if not args.rate > 0:
        print("error: --rate must be positive", file=sys.stderr)
        return 2
    try:
        remaps = _parse_remaps(args.remap)
        messages = list(read_bag(Path(args.bag)))
    except (BagError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not messages:
        print(f"error: {args.bag}: no messages", file=sys.stderr)
        return 2
    rclpy.init()
    node = Node("biped_planner_replay")
    try:
        publishers: dict[str, tuple] = {}
        matched: dict[str, int] = {}  # stream topic -> subscribers matched at the DDS level
        # Reliable topics: wait for the acks every half history (a KEEP_LAST writer drops its oldest unacked
        # message when full: a burst faster than the subscriber would lose messages). Timing may slip then.
        ack_window: dict[str, int] = {}
        unacked: dict[str, int] = {}
        stalled = False
        for m in messages:
            if m.topic not in publishers:
                try:
                    cls = message_class(m.type_name)
                except (ImportError, AttributeError, ValueError):
                    print(f"warning: skipping {m.topic}: type {m.type_name} not installed", file=sys.stderr)
                    publishers[m.topic] = (None, False)
                    continue
                qos = qos_from_recording(m.qos)
                latched = qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
                events = None
                if not latched:
                    matched[m.topic] = 0
                    events = PublisherEventCallbacks(
                        matched=lambda info, topic=m.topic: matched.__setitem__(topic, info.current_count))
                if qos.reliability == ReliabilityPolicy.RELIABLE:
                    ack_window[m.topic] = max(1, qos.depth // 2)
                pub = node.create_publisher(cls, replay_topic(m.topic, args.namespace, remaps), qos,
                                            event_callbacks=events)
                publishers[m.topic] = (pub, latched)
        clock = node.create_publisher(Clock, "/clock", 10) if args.clock else None
        if args.wait_for_subscribers > 0 and not _wait_for_subscribers(node, matched, args.wait_for_subscribers):
            print(f"warning: no subscriber on any stream topic after {args.wait_for_subscribers:.0f} s; "
                  "playing anyway", file=sys.stderr)
        t_first = messages[0].log_time_ns
        t0 = time.monotonic()
        for m in messages:
            due = (m.log_time_ns - t_first) * 1e-9 / args.rate
            delay = due - (time.monotonic() - t0)
            if delay > 0:
                time.sleep(delay)
            pub = publishers[m.topic][0]
            if pub is not None:
                if clock is not None:
                    clock.publish(Clock(clock=conversions.stamp(m.log_time_ns)))
                pub.publish(m.data)  # serialized CDR, as recorded
                if m.topic in ack_window:
                    unacked[m.topic] = unacked.get(m.topic, 0) + 1
                    if unacked[m.topic] >= ack_window[m.topic]:
                        stalled |= not pub.wait_for_all_acked(Duration(seconds=args.ack_timeout))
                        unacked[m.topic] = 0
        played = time.monotonic() - t0
        acked = not stalled and all(p.wait_for_all_acked(Duration(seconds=args.ack_timeout))
                    for p, _ in publishers.values() if p is not None)
        print(f"replayed {len(messages)} messages on {sum(p is not None for p, _ in publishers.values())} topics "
              f"in {played:.2f} s" + ("" if acked else "; WARNING: not every message was acknowledged"),
              file=sys.stderr)
        time.sleep(args.linger)  # keep latched topics available to late subscribers a moment
        return 0
    finally:
        node.destroy_node()
        rclpy.shutdown()


def add_commands(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser("call", help="send a goal to a running biped_planner_node's ~/plan_gait action, with progress")
    c.add_argument("--gait", required=True)
    c.add_argument("--speed", type=float, required=True, help="m/s")
    c.add_argument("--step-length", type=float, required=True, help="m")
    c.add_argument("--weight", type=float, default=None)
    c.add_argument("--clearance", type=float, default=None, help="m")
    c.add_argument("--num-steps", type=int, default=0)
    c.add_argument("--sample-rate", type=float, default=None, help="Hz")
    c.add_argument("--guess", default="", choices=("", "default", "random"))
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--profile", default="", choices=("", *PROFILES))
    c.add_argument("--action", default="/biped_planner/plan_gait")
    c.add_argument("--wait", type=float, default=30.0, help="seconds to wait for the action server")
    c.add_argument("--timeout", type=float, default=600.0, help="seconds to wait for the answer")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_call)
    r = sub.add_parser("replay", help="republish a recorded bag with its timing and QoS")
    r.add_argument("bag", help="bag folder (or its .mcap file)")
    r.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    r.add_argument("--wait-for-subscribers", type=float, default=10.0, metavar="S",
                   help="wait up to S s for subscribers on the stream topics (0: start at once)")
    r.add_argument("--namespace", default="", help="replay every topic under this namespace, e.g. /replay")
    r.add_argument("--remap", action="append", default=[], metavar="/FROM:=/TO", help="rename one topic")
    r.add_argument("--clock", action="store_true", help="publish /clock with the recorded times (use_sim_time)")
    r.add_argument("--ack-timeout", type=float, default=5.0, help="s to wait for reliable subscribers' acks")
    r.add_argument("--linger", type=float, default=0.5, help="s to keep latched topics up after the end")
    r.set_defaults(func=cmd_replay)
