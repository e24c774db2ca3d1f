"""`biped-planner call` (a running node's service) and `biped-planner replay` (a recorded bag)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import rclpy
from biped_planner_interfaces.msg import PlanningErrorCode
from biped_planner_interfaces.srv import PlanGait
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .bag import BagError, read_bag
from .msgdefs import message_class

CODE_NAMES = {v: k for k, v in vars(PlanningErrorCode).items() if k.isupper() and isinstance(v, int)}


def qos_from_recording(qos: dict) -> QoSProfile:
    return QoSProfile(
        depth=int(qos.get("depth", 10) or 10), history=HistoryPolicy.KEEP_LAST,
        reliability=(ReliabilityPolicy.BEST_EFFORT if qos.get("reliability") == "best_effort"
                     else ReliabilityPolicy.RELIABLE),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if qos.get("durability") == "transient_local"
                    else DurabilityPolicy.VOLATILE))


def metrics_summary(metrics) -> dict:
    fields = metrics.get_fields_and_field_types()
    return {k: getattr(metrics, k) for k in fields if k != "header"}


def cmd_call(args: argparse.Namespace) -> int:
    rclpy.init()
    node = Node("biped_planner_call")
    try:
        client = node.create_client(PlanGait, args.service)
        t0 = time.monotonic()
        while not client.wait_for_service(timeout_sec=0.5):
            if time.monotonic() - t0 > args.wait:
                print(f"error: service {args.service} not available after {args.wait:.0f} s", file=sys.stderr)
                return 3
        request = PlanGait.Request(
            speed=args.speed, step_length=args.step_length, gait_type=args.gait,
            use_weight=args.weight is not None, weight=args.weight or 0.0, clearance=args.clearance or 0.0,
            num_steps=args.num_steps, sample_rate=args.sample_rate or 0.0, initial_guess=args.guess,
            seed=args.seed)
        future = client.call_async(request)
        t0 = time.monotonic()
        while not future.done():
            rclpy.spin_once(node, timeout_sec=0.25)
            elapsed = time.monotonic() - t0
            if not args.json:
                print(f"\rplanning {args.gait} ... {elapsed:5.1f} s", end="", file=sys.stderr, flush=True)
            if elapsed > args.timeout:
                print(f"\nerror: no answer within {args.timeout:.0f} s", file=sys.stderr)
                return 4
        if not args.json:
            print(file=sys.stderr)
        response = future.result()
        summary = {"success": response.success, "error_code": response.error_code.val,
                   "error_name": CODE_NAMES.get(response.error_code.val, "?"), "message": response.message,
                   "bag_path": response.bag_path, "points": len(response.trajectory.points),
                   "round_trip_s": time.monotonic() - t0}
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
        rclpy.shutdown()


def cmd_replay(args: argparse.Namespace) -> int:
    if not args.rate > 0:
        print("error: --rate must be positive", file=sys.stderr)
        return 2
    try:
        messages = list(read_bag(Path(args.bag)))
    except BagError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not messages:
        print(f"error: {args.bag}: no messages", file=sys.stderr)
        return 2
    rclpy.init()
    node = Node("biped_planner_replay")
    try:
        publishers = {}
        for m in messages:
            if m.topic not in publishers:
                try:
                    cls = message_class(m.type_name)
                except (ImportError, AttributeError, ValueError):
                    print(f"warning: skipping {m.topic}: type {m.type_name} not installed", file=sys.stderr)
                    publishers[m.topic] = None
                    continue
                publishers[m.topic] = node.create_publisher(cls, m.topic, qos_from_recording(m.qos))
        time.sleep(args.discovery_wait)  # let subscribers match before the first message
        t_first = messages[0].log_time_ns
        t0 = time.monotonic()
        for m in messages:
            due = (m.log_time_ns - t_first) * 1e-9 / args.rate
            delay = due - (time.monotonic() - t0)
            if delay > 0:
                time.sleep(delay)
            if publishers[m.topic] is not None:
                publishers[m.topic].publish(m.data)  # serialized CDR, as recorded
        print(f"replayed {len(messages)} messages on {sum(p is not None for p in publishers.values())} topics "
              f"in {time.monotonic() - t0:.2f} s", file=sys.stderr)
        time.sleep(args.linger)  # keep latched topics available to late subscribers a moment
        return 0
    finally:
        node.destroy_node()
        rclpy.shutdown()


def add_commands(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser("call", help="call a running biped_planner_node's ~/plan_gait service")
    c.add_argument("--gait", required=True)
    c.add_argument("--speed", type=float, required=True, help="m/s")
    c.add_argument("--step-length", type=float, required=True, help="m")
    c.add_argument("--weight", type=float, default=None)
    c.add_argument("--clearance", type=float, default=None, help="m")
    c.add_argument("--num-steps", type=int, default=0)
    c.add_argument("--sample-rate", type=float, default=None, help="Hz")
    c.add_argument("--guess", default="", choices=("", "default", "random"))
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--service", default="/biped_planner/plan_gait")
    c.add_argument("--wait", type=float, default=30.0, help="seconds to wait for the service")
    c.add_argument("--timeout", type=float, default=600.0, help="seconds to wait for the answer")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_call)
    r = sub.add_parser("replay", help="republish a recorded bag with its timing and QoS")
    r.add_argument("bag", help="bag folder (or its .mcap file)")
    r.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    r.add_argument("--discovery-wait", type=float, default=1.0, help="s before the first message")
    r.add_argument("--linger", type=float, default=1.0, help="s to keep publishing latched topics after the end")
    r.set_defaults(func=cmd_replay)
