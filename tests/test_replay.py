"""`biped-planner replay` over real DDS, every party in its own process: clock pacing, recorded QoS, namespace, /clock.

The bag is synthetic (no planning solve): 8 s of 100 Hz JointState and PoseStamped, 801 of each, plus a latched
trajectory, written by the product's bag writer with the node's recording QoS (reliable, keep_last 100). One
subscriber process (`python -m tests.test_replay subscribe ...`) per reader QoS the issue names, reliable depth 10,
reliable depth 1000 and best effort depth 10, subscribes every stream topic on one SingleThreadedExecutor spinning
in a thread (one process for all three could not keep up at 4x on a noisy 2-core machine: about a core of rclpy
executor work for 2400 messages/s, so its depth-10 readers lost samples while the depth-1000 ones got all); it
stamps each arrival with CLOCK_MONOTONIC (one clock for every process on Linux) and reads the message's own header
stamp from its raw CDR, so "every message, in order" is an exact comparison; the DDS reader's reception time (the
rmw's received_timestamp) is recorded too.
Figures are printed (run with -s to see them).
"""

from __future__ import annotations

import argparse
import faulthandler
import gc
import json
import math
import os
import re
import statistics
import struct
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import pytest

from tests.ros_helpers import CLI_EXE, isolated_ros_env

pytestmark = [pytest.mark.ros]
rclpy = pytest.importorskip("rclpy")

REPO = Path(__file__).resolve().parents[1]
STREAMS = {"/joint_states": "sensor_msgs/msg/JointState", "/biped_planner/base_pose": "geometry_msgs/msg/PoseStamped"}
LATCHED_TOPIC = "/biped_planner/joint_trajectory"
VARIANTS = {"reliable_10": ("reliable", 10), "reliable_1000": ("reliable", 1000), "best_effort_10": ("best_effort", 10)}
HZ, SECONDS = 100, 8.0
START_NS = 1_766_000_000 * 10**9  # log time of the first message (any epoch time)
WALL_TOLERANCE = 0.05  # of duration / rate (the figure), for the stream
# After the last message: the final wait for acknowledgements (the writers heartbeat every 20 ms) and the rclpy
# process's exit (Fast DDS's static teardown, ~0.4 s for any rclpy process here): a fixed cost, as start-up is.
WIND_DOWN_MAX_S = 1.0
ARRIVAL_TOLERANCE_S = 0.020  # the figure
TEARDOWN_S = 10.0  # a subscriber's stop of its executor, node and context, once its rows are written


def make_bag(root: Path) -> tuple[Path, list[int]]:
    """The synthetic bag and its stream log times (ns), one per sample, shared by both stream topics."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    from biped_planner.bags.rosbag import BagMessage, TopicSpec, write_bag
    from biped_planner.bags.streams import LATCHED_SPEC, STREAM_SPEC, stamp

    joints = [f"{side}_{j}" for side in ("left", "right") for j in ("hip", "knee", "ankle")]
    times = [START_NS + round(i * 1e9 / HZ) for i in range(int(SECONDS * HZ) + 1)]

    def messages():
        yield BagMessage(LATCHED_TOPIC, START_NS, serialize_message(JointTrajectory(joint_names=joints)))
        for i, t in enumerate(times):
            js = JointState(name=joints, position=[math.sin(0.05 * i + k) for k in range(6)],
                            velocity=[math.cos(0.05 * i + k) for k in range(6)], effort=[0.1 * k for k in range(6)])
            js.header.stamp = stamp(t)
            yield BagMessage("/joint_states", t, serialize_message(js))
            pose = PoseStamped()
            pose.header.stamp, pose.header.frame_id = stamp(t), "odom"
            pose.pose.position.x, pose.pose.position.z, pose.pose.orientation.w = 0.005 * i, 0.8, 1.0
            yield BagMessage("/biped_planner/base_pose", t, serialize_message(pose))

    specs = [TopicSpec(LATCHED_TOPIC, "trajectory_msgs/msg/JointTrajectory", LATCHED_SPEC),
             *(TopicSpec(name, type_name, STREAM_SPEC) for name, type_name in STREAMS.items())]
    return write_bag(root, "synthetic", specs, messages()), times


# --- the subscriber process ------------------------------------------------------------------------------------
def _stamp_ns(cdr: bytes) -> int:
    """builtin_interfaces/Time at the start of a message (std_msgs/Header.stamp, Clock.clock) from its raw CDR."""
    if cdr[1] != 1:
        raise ValueError("expected little-endian CDR")
    sec, nanosec = struct.unpack_from("<iI", cdr, 4)
    return sec * 1_000_000_000 + nanosec


def subscriber_main(argv: list[str]) -> int:
    """Subscribe, print "ready", record (stamp, arrival) per subscription until every one has --expect, dump JSON."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.task import Future
    from rosgraph_msgs.msg import Clock
    from trajectory_msgs.msg import JointTrajectory

    from biped_planner.ros.msgdefs import message_class

    ap = argparse.ArgumentParser(prog="tests.test_replay subscribe")
    ap.add_argument("out")
    ap.add_argument("--expect", type=int, required=True, help="messages per stream subscription")
    ap.add_argument("--prefix", default="", help="namespace of the replayed topics")
    ap.add_argument("--clock", action="store_true", help="subscribe /clock too (as many as --expect)")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--idle", type=float, default=0.0,
                    help="stop this long after the last message (0: only when every subscription has --expect)")
    args = ap.parse_args(argv)
    # A subscriber still running 20 s after its own deadline prints every thread's stack and exits (code 1).
    faulthandler.dump_traceback_later(args.timeout + 20.0, exit=True)
    rclpy.init()
    node = rclpy.create_node("replay_test_subscriber_" + args.variants.replace(",", "_"))
    rows: dict[str, list[tuple[int, int, int]]] = {}

    def recorder(key: str):
        out = rows.setdefault(key, [])
        # (header stamp, when the callback ran (CLOCK_MONOTONIC), when the DDS reader received it (CLOCK_REALTIME))
        return lambda cdr, info: out.append((_stamp_ns(cdr), time.monotonic_ns(), info["received_timestamp"]))

    topics = {args.prefix.rstrip("/") + name: message_class(t) for name, t in STREAMS.items()}
    if args.clock:
        topics["/clock"] = Clock
    for topic, cls in topics.items():
        for variant in args.variants.split(","):
            reliability, depth = VARIANTS[variant]
            qos = QoSProfile(depth=depth, reliability=(ReliabilityPolicy.BEST_EFFORT if reliability == "best_effort"
                                                       else ReliabilityPolicy.RELIABLE))
            node.create_subscription(cls, topic, recorder(f"{topic} {variant}"), qos, raw=True)
    latched: list = []
    node.create_subscription(JointTrajectory, args.prefix.rstrip("/") + LATCHED_TOPIC, latched.append,
                             QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    gc.collect()
    gc.freeze()  # no long collection pause in the measurement
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    done = Future()
    # Spin until a future completes rather than stop spin() by executor.shutdown() from this thread, which can race
    # spin's wait set and leave it waiting forever (ros2/rclpy#1666). Completing the future wakes the wait (no
    # per-wait timer, as spin_once(timeout_sec) would add at 800 messages/s). A subscriber here outlived its 60 s
    # wait twice, once with this change: where it hung is not known (the stack dumps tell next time).
    spinner = threading.Thread(target=executor.spin_until_future_complete, args=(done,), daemon=True)
    spinner.start()
    print("ready", flush=True)
    deadline = time.monotonic() + args.timeout
    received, last_growth = 0, time.monotonic()
    while time.monotonic() < deadline and not (latched and all(len(r) >= args.expect for r in rows.values())):
        time.sleep(0.02)
        if args.idle > 0:
            now_received = sum(len(r) for r in rows.values()) + len(latched)
            if now_received != received:
                received, last_growth = now_received, time.monotonic()
            elif received and time.monotonic() - last_growth > args.idle:
                break
    time.sleep(0.3)  # anything extra (a duplicate) would arrive now
    # The rows first (a snapshot: the spinner may still append), then the teardown, which gets TEARDOWN_S before a
    # stack dump and exit 1: a hang there is rclpy's, after everything was received (Subscribers.finish).
    snapshot = {"rows": {key: list(got) for key, got in rows.items()}, "latched": len(latched)}
    partial = Path(args.out).with_suffix(".partial")
    partial.write_text(json.dumps(snapshot))
    partial.rename(args.out)
    faulthandler.dump_traceback_later(TEARDOWN_S, exit=True)
    done.set_result(True)
    spinner.join()
    executor.shutdown(timeout_sec=1.0)
    node.destroy_node()
    rclpy.shutdown()
    return 0


# --- the tests -------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    return make_bag(tmp_path_factory.mktemp("replay"))


def start_subscriber(out: Path, expect: int, prefix: str = "", clock: bool = False,
                     variants: str = ",".join(VARIANTS), timeout: float = 60.0, idle: float = 0.0) -> subprocess.Popen:
    args = [sys.executable, "-m", "tests.test_replay", "subscribe", str(out), "--expect", str(expect),
            "--prefix", prefix, "--variants", variants, "--timeout", str(timeout), "--idle", str(idle),
            *(["--clock"] if clock else [])]
    proc = subprocess.Popen(args, cwd=REPO, env=isolated_ros_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    line = proc.stdout.readline().strip()
    assert line == "ready", (line, proc.stderr.read() if proc.poll() is not None else "")
    return proc


class Subscribers:
    """One subscriber process per reader QoS variant, started ready; `finish` waits for them and merges their rows."""

    def __init__(self, tmp_path: Path, expect: int, variants: tuple[str, ...] = tuple(VARIANTS), **kwargs) -> None:
        self.outs = [tmp_path / f"arrivals_{v}.json" for v in variants]
        self.procs: list[subprocess.Popen] = []
        try:
            for out, variant in zip(self.outs, variants):
                self.procs.append(start_subscriber(out, expect, variants=variant, **kwargs))
        except BaseException:
            self.kill()  # the ones already started
            raise

    def finish(self) -> dict:
        for proc, out in zip(self.procs, self.outs):
            code = proc.wait(timeout=60)
            if code != 0:
                err = proc.stderr.read()
                # Its rows written, then its rclpy teardown outlived TEARDOWN_S: not the replay's; the dump says where.
                assert out.exists() and "Timeout (" in err, (code, err)
                print(f"\n{out.stem}: rows written, then the subscriber's teardown hung; its stack:\n{err}")
        parts = [json.loads(out.read_text()) for out in self.outs]
        return {"rows": {k: v for part in parts for k, v in part["rows"].items()},
                "latched": [part["latched"] for part in parts]}

    def kill(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, math.ceil(q * len(ordered)) - 1)]


def subscriber_stall_s(got: list) -> float:
    """How far the subscriber's callback fell behind its own DDS reader (s): the largest (callback time - reception
    time) less the smallest (the two clocks' offset plus the least executor latency)."""
    lags = [(row[1] - row[2]) * 1e-9 for row in got]
    return max(lags) - min(lags)


# A trial whose every fault is not the replay's (one subscriber process's own, or the machine waking the replay late;
# below) is run again, at most this many times in all; the last must be clean. Every rerun is reported (a
# ReplayRerunWarning in pytest's warnings summary, and the test's record_property "rerun_<trial>"), and the reruns
# of one pytest run are capped (RERUNS_PER_SESSION over all the replay tests): more is no longer chance.
TRIALS = 4
RERUNS_PER_SESSION = 3
_reruns: list[str] = []  # this pytest run's reruns, in order


class ReplayRerunWarning(UserWarning):
    """A timed replay trial was run again: its faults were all a subscriber process's own or the machine's."""


def _replay_trial(path: Path, tmp_path: Path, n: int, rate: float, namespace: str, clock: bool):
    tmp_path.mkdir()
    subs = Subscribers(tmp_path, n, prefix=namespace, clock=clock, timeout=SECONDS / rate + 25.0)
    try:
        t_launch = time.monotonic_ns()
        replay = subprocess.run([CLI_EXE, "replay", str(path), "--rate", f"{rate:g}", "--subscribers", "3",
                                 "--wait-for-subscribers", "20", "--linger", "0",
                                 *(["--namespace", namespace] if namespace else []), *(["--clock"] if clock else [])],
                                env=isolated_ros_env(), capture_output=True, text=True, timeout=120)
        t_exit = time.monotonic_ns()
        assert replay.returncode == 0, replay.stderr
        return replay, subs.finish(), t_launch, t_exit
    finally:
        subs.kill()


# The replay's own figure "latest X ms behind time" above this: its process was woken that late, by the machine.
REPLAY_LAG_RERUN_S = ARRIVAL_TOLERANCE_S / 2


def replay_lag_s(stderr: str) -> float:
    """How late the replay says its latest message went out after its due time (s)."""
    return float(re.search(r"latest ([0-9.]+) ms behind time", stderr).group(1)) * 1e-3


def machine_load() -> str:
    """The load average and the busiest processes (% CPU over each one's life, ps itself left out), for a trial the
    machine disturbed."""
    top = subprocess.run(["ps", "-eo", "pcpu,comm", "--sort=-pcpu"], capture_output=True, text=True).stdout
    rows = [" ".join(line.split()) for line in top.splitlines()[1:] if line.split()[1:] != ["ps"]]
    return f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}; busiest (% CPU): " + ", ".join(rows[:5])


def arrival_errors(rows: dict, scaled: dict[int, float], column: int) -> dict[str, dict[int, float]]:
    """|arrival - recorded time / rate| (s) per subscription and message (by its stamp: scaled[stamp] is its recorded
    time / rate from the first), up to one offset per run and clock. Messages lost are absent; stamps the bag does
    not hold are left out (they are losses' business: every message, in order)."""
    offset = statistics.median(row[column] * 1e-9 - scaled[row[0]] for got in rows.values() for row in got
                               if row[0] in scaled)
    return {key: {row[0]: abs(row[column] * 1e-9 - scaled[row[0]] - offset) for row in got if row[0] in scaled}
            for key, got in rows.items()}


def other_processes(key: str) -> list[str]:
    """The same topic's subscriptions in the other subscriber processes (one process per reader QoS variant)."""
    topic, variant = key.rsplit(" ", 1)
    return [f"{topic} {v}" for v in VARIANTS if v != variant]


def late_only_in_its_own_process(errors: dict) -> list[str]:
    """The subscriptions with a message received late, if every such message reached another subscriber process
    (another reader QoS of the same topic, fed by the same writer) on time; [] otherwise. errors: per subscription,
    the arrival error (s) of each message, by stamp (a dict; a message lost there is absent) or by index (a list)."""
    errors = {key: err if isinstance(err, dict) else dict(enumerate(err)) for key, err in errors.items()}
    late = []
    for key, err in errors.items():
        late_here = [i for i, e in err.items() if e > ARRIVAL_TOLERANCE_S]
        if not all(any(errors[o].get(i, math.inf) <= ARRIVAL_TOLERANCE_S for o in other_processes(key) if o in errors)
                   for i in late_here):
            return []
        if late_here:
            late.append(key)
    return late


def lost_only_in_its_own_process(rows: dict, times: list[int]) -> set[str]:
    """The subscriptions missing samples that another subscriber process (another reader QoS of the same topic)
    received."""
    out = set()
    for key, got in rows.items():
        missing = set(times) - {row[0] for row in got}
        others = set().union(*({row[0] for row in rows[o]} for o in other_processes(key)))
        if missing and missing <= others:
            out.add(key)
    return out


def trial_faults(rows: dict, times: list[int], scaled: dict[int, float], period_s: float, replay_lag: float
                 ) -> tuple[list[str], list[str]]:
    """A trial's faults: (those that are not the replay's, which a rerun may excuse; those that fail at once).

    Checked in every trial, a trial with losses too: losses (every message, in order, exactly once, on every
    subscription; /clock one tick per recorded time), and lateness of every message received (the DDS reader's
    reception against the recorded time / rate, within ARRIVAL_TOLERANCE_S).
    Not the replay's: a depth-d reader whose callback fell d - 1 periods behind its own DDS reader dropped samples by
    its own history (its subscriber did not keep up; seen right after the parallel suite: 24 consecutive samples,
    240 ms, at rate 1), or samples lost in one subscriber process that another process, fed by the same writer, got
    (DDS delivery to one process stops for about 333 ms while the others get every sample on time: in 8 of 60 trials
    here; under Fast DDS's shared memory and UDPv4 alike; with a plain paced rclpy publisher too, 1 of 25, so it is
    the middleware's); lateness in one subscriber process alone; lateness every process sees while the replay itself
    reports going out over REPLAY_LAG_RERUN_S late (the machine woke its process late: at CI 25.9 ms, every reader
    21-36 ms late). Anything else is the replay's."""
    excused, fatal = [], []
    lost = {key for key, got in rows.items() if [row[0] for row in got] != times}
    elsewhere = lost_only_in_its_own_process(rows, times)
    for key in sorted(lost):
        got = rows[key]
        stall = subscriber_stall_s(got) if got else 0.0
        own = stall >= (VARIANTS[key.split()[-1]][1] - 1) * period_s or key in elsewhere
        (excused if own else fatal).append(f"{key}: {len(got)} of {len(times)} or out of order (its subscriber "
                                           f"{stall * 1e3:.0f} ms behind its reader)")
    received = arrival_errors(rows, scaled, column=2)
    late = {key: max(err.values()) for key, err in received.items() if err and max(err.values()) > ARRIVAL_TOLERANCE_S}
    if late:
        what = ", ".join(f"{key} max {e * 1e3:.1f} ms" for key, e in sorted(late.items()))
        if late_only_in_its_own_process(received):
            excused.append(f"late only in its own subscriber process: {what}")
        elif replay_lag > REPLAY_LAG_RERUN_S:
            excused.append(f"late beyond one subscriber process ({what}), the replay itself {replay_lag * 1e3:.1f} ms "
                           f"behind its due times")
        else:
            fatal.append(f"late beyond one subscriber process, the replay on time: {what}")
    return excused, fatal


@pytest.mark.timed
@pytest.mark.parametrize(("rate", "namespace", "clock"), [(1.0, "", False), (4.0, "", False), (4.0, "/r", True)],
                         ids=["rate1", "rate4", "rate4-namespace-clock"])
def test_replay_keeps_time_and_loses_nothing(bag, tmp_path, record_property, rate, namespace, clock):
    path, times = bag
    period_s = 1.0 / (HZ * rate)
    scaled = [(t - times[0]) * 1e-9 / rate for t in times]
    scaled_by_stamp = dict(zip(times, scaled))
    for trial in range(1, TRIALS + 1):
        replay, data, t_launch, t_exit = _replay_trial(path, tmp_path / f"trial{trial}", len(times), rate, namespace,
                                                       clock)
        rows = data["rows"]
        assert data["latched"] == [1] * len(VARIANTS)
        assert len(rows) == 3 * (len(STREAMS) + clock)
        lost = {key: f"{key}: {len(got)} of {len(times)} or out of order" for key, got in rows.items()
                if [row[0] for row in got] != times}
        excused, fatal = trial_faults(rows, times, scaled_by_stamp, period_s, replay_lag_s(replay.stderr))
        if not excused and not fatal:
            break
        print(f"\ntrial {trial}: " + "; ".join(fatal + excused) + f"; {machine_load()}")
        if fatal or trial == TRIALS or len(_reruns) >= RERUNS_PER_SESSION:
            break
        case = f"replay rate {rate:g}{' ns ' + namespace if namespace else ''}{' clock' if clock else ''}"
        why = (f"{case}: trial {trial} run again ({len(_reruns) + 1} of at most {RERUNS_PER_SESSION} in this run): "
               + "; ".join(excused))
        _reruns.append(why)
        record_property(f"rerun_{trial}", why)
        warnings.warn(ReplayRerunWarning(why), stacklevel=1)
    assert not fatal and not excused, (
        "; ".join(fatal + excused)
        + ("" if fatal or trial == TRIALS else f" (no rerun left: {RERUNS_PER_SESSION} already in this run)"))
    assert not lost, "; ".join(lost.values())
    duration_s = (times[-1] - times[0]) * 1e-9 / rate
    first = min(got[0][1] for got in rows.values()) * 1e-9
    last = max(got[-1][1] for got in rows.values()) * 1e-9
    startup, wall = first - t_launch * 1e-9, (t_exit - t_launch) * 1e-9
    wind_down = t_exit * 1e-9 - last
    played = float(re.search(r" in ([0-9.]+) s", replay.stderr).group(1))
    print(f"\nreplay rate {rate:g}{' ns ' + namespace if namespace else ''}{' clock' if clock else ''}: "
          f"{len(times)} samples x {len(rows)} subscriptions; wall {wall:.3f} s = start-up {startup:.3f} s + "
          f"stream {last - first:.3f} s (duration/rate {duration_s:.3f} s; the replay's own figure {played:.3f} s) + "
          f"wind-down {wind_down:.3f} s\n  {replay.stderr.strip().splitlines()[-1]}")
    # Arrival against the recorded time scaled by the rate, up to the replay's start (one offset per run and clock).
    # Asserted: when the subscriber's DDS reader received each message (the rmw's received_timestamp). Printed too:
    # when its Python callback ran, which adds this test's own executor latency (a loaded machine descheduling the
    # subscriber shows there, in every subscription at once, not in the replay's timing).
    worst = (0.0, "")
    for column, label in ((2, "received"), (1, "callback")):
        for key, by_stamp in arrival_errors(rows, scaled_by_stamp, column).items():
            err = list(by_stamp.values())
            print(f"  {label} {key:42s} |arrival - recorded/rate| median {statistics.median(err) * 1e3:5.2f} ms, "
                  f"p95 {_percentile(err, 0.95) * 1e3:5.2f} ms, max {max(err) * 1e3:5.2f} ms")
            if label == "received":
                worst = max(worst, (max(err), f"{key} message {err.index(max(err))}"))
    assert worst[0] <= ARRIVAL_TOLERANCE_S, f"{worst[1]}: {worst[0] * 1e3:.1f} ms off"
    assert abs((last - first) - duration_s) <= WALL_TOLERANCE * duration_s
    assert abs(played - duration_s) <= WALL_TOLERANCE * duration_s
    assert 0 <= wind_down <= WIND_DOWN_MAX_S
    assert "all acknowledged" in replay.stderr and "readers' side confirmed" in replay.stderr


@pytest.mark.timed
def test_fast_gives_reliable_readers_everything_faster_than_recorded(bag, tmp_path):
    path, times = bag
    subs = Subscribers(tmp_path, len(times), variants=("reliable_10", "reliable_1000"))
    try:
        replay = subprocess.run([CLI_EXE, "replay", str(path), "--fast", "--subscribers", "2", "--linger", "0"],
                                env=isolated_ros_env(), capture_output=True, text=True, timeout=120)
        assert replay.returncode == 0, replay.stderr
        rows = subs.finish()["rows"]
    finally:
        subs.kill()
    assert len(rows) == 2 * len(STREAMS)
    for key, got in rows.items():
        assert [row[0] for row in got] == times, f"{key}: {len(got)} of {len(times)} or out of order"
    played = float(re.search(r" in ([0-9.]+) s", replay.stderr).group(1))
    print(f"\n--fast: {len(times)} samples x {len(rows)} subscriptions in {played:.3f} s ({SECONDS:g} s recorded)")
    assert played < SECONDS and "all acknowledged" in replay.stderr


def test_qos_overrides_set_the_writers_qos(bag, tmp_path):
    """In this process: the writers' QoS as recorded unless overridden per topic (as the graph reports them)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    from biped_planner.ros.bag import read_bag
    from biped_planner.ros.replay import ReplayOptions, load_qos_overrides, replay

    path, times = bag
    overrides = tmp_path / "qos.yaml"
    overrides.write_text("/joint_states: {reliability: best_effort, depth: 5}\n"
                         "/biped_planner/base_pose: {history: keep_all}\n/not/in/the/bag: {depth: 3}\n")
    isolated_ros_env()
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("replay_qos_test", context=context)
    warnings: list[str] = []
    try:
        report = replay(node, list(read_bag(path)), ReplayOptions(
            fast=True, wait_for_subscribers_s=0, ack_timeout_s=1, linger_s=0,
            qos_overrides=load_qos_overrides(overrides)), warn=warnings.append)
        # reliability and durability as DDS discovery reports them; history and depth are not discovered
        offered = {t: node.get_publishers_info_by_topic(t)[0].qos_profile for t in (*STREAMS, LATCHED_TOPIC)}
        made = {p.topic_name: p.qos_profile for p in node.publishers}
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
    assert {t: (q.reliability, q.durability) for t, q in offered.items()} == {
        "/joint_states": (ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE),
        "/biped_planner/base_pose": (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE),  # as recorded
        LATCHED_TOPIC: (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)}  # as recorded
    assert (made["/joint_states"].history, made["/joint_states"].depth) == (HistoryPolicy.KEEP_LAST, 5)
    assert made["/biped_planner/base_pose"].history == HistoryPolicy.KEEP_ALL
    assert (made[LATCHED_TOPIC].history, made[LATCHED_TOPIC].depth) == (HistoryPolicy.KEEP_LAST, 1)
    assert warnings == ["QoS override for /not/in/the/bag: the bag has no such topic"]
    assert report.messages == 2 * len(times) + 1 and report.played_s < 0.5 * SECONDS  # --fast, nobody reading
    assert report.acked and report.stalled == 0


def test_qos_overrides_reach_real_readers_in_other_processes(bag, tmp_path):
    """End to end (issue 38): `biped-planner replay --qos-profile-overrides-path` in its own process, a reliable and a
    best-effort reader process. /joint_states overridden best effort: the reliable reader cannot match it (DDS refuses
    a reliable reader on a best-effort writer) and gets nothing, the best-effort one gets it, while the same reliable
    reader gets every base pose (not overridden: reliable, as recorded). The trajectory overridden volatile: neither
    transient_local reader can match it, so neither gets the latched message it gets as recorded (test_replay_keeps_
    time_and_loses_nothing: latched == 1 in every process). The replay's matching says the same from its side."""
    path, times = bag
    overrides = tmp_path / "qos.yaml"
    overrides.write_text(f"/joint_states: {{reliability: best_effort}}\n{LATCHED_TOPIC}: {{durability: volatile}}\n")
    # The replay waits the whole wait_s (the overridden topics never match both readers): 6 s, as 3 s missed a reader
    # process's discovery once in 8 runs on an idle machine.
    rate, wait_s = 2.0, 6.0
    # The reliable /joint_states reader never fills (nor, best effort, may the others): each subscriber stops 1 s after
    # the last message it got.
    subs = Subscribers(tmp_path, len(times), variants=("reliable_1000", "best_effort_10"), timeout=60.0, idle=1.0)
    try:
        replay = subprocess.run([CLI_EXE, "replay", str(path), "--rate", f"{rate:g}", "--subscribers", "2",
                                 "--wait-for-subscribers", f"{wait_s:g}", "--linger", "0",
                                 "--qos-profile-overrides-path", str(overrides)],
                                env=isolated_ros_env(), capture_output=True, text=True, timeout=120)
        assert replay.returncode == 0, replay.stderr
        data = subs.finish()
    finally:
        subs.kill()
    rows = data["rows"]
    assert rows["/joint_states reliable_1000"] == [], len(rows["/joint_states reliable_1000"])
    assert [row[0] for row in rows["/biped_planner/base_pose reliable_1000"]] == times  # reliable, as recorded
    for key in ("/joint_states best_effort_10", "/biped_planner/base_pose best_effort_10"):
        stamps = [row[0] for row in rows[key]]  # best effort: what arrives, in order (it may lose some)
        assert len(stamps) > 0.5 * len(times) and stamps == sorted(stamps) and set(stamps) <= set(times), key
    assert data["latched"] == [0, 0]
    # The replay's side: the stream readers it waited for, short on the two overridden topics.
    warning = next(line for line in replay.stderr.splitlines() if "matched after" in line)
    assert "/joint_states 1" in warning and f"{LATCHED_TOPIC} 0" in warning, replay.stderr
    assert "/biped_planner/base_pose" not in warning, warning


@pytest.mark.parametrize(("text", "error"), [
    ("/joint_states: {depth: 0}", "depth must be an integer"),
    ("/joint_states: {depth: true}", "depth must be an integer"),
    ("/joint_states: {reliability: sometimes}", "reliability must be one of reliable, best_effort"),
    ("/joint_states: {deadline: {sec: 1}}", "unsupported QoS key 'deadline'"),
    ("joint_states: {depth: 5}", "topic names are absolute"),
    ("[/joint_states]", "expected a mapping of topic"),
    ("/joint_states: [", "not YAML"),
])
def test_a_bad_overrides_file_is_one_line_and_exit_2(bag, tmp_path, capsys, text, error):
    from biped_planner.cli import main

    overrides = tmp_path / "qos.yaml"
    overrides.write_text(text + "\n")
    assert main(["replay", str(bag[0]), "--qos-profile-overrides-path", str(overrides)]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {overrides}") and error in lines[0], lines


def test_fast_without_an_ack_timeout_is_refused_in_one_line(bag, capsys):
    from biped_planner.cli import main

    assert main(["replay", str(bag[0]), "--fast", "--ack-timeout", "0"]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert lines == ["error: --fast waits on acknowledgements: give it --ack-timeout > 0"]


def test_the_heartbeat_profile_is_scoped_and_yields_to_the_users(monkeypatch, tmp_path):
    from biped_planner.ros.replay import fast_dds_writer_profile

    monkeypatch.chdir(tmp_path)
    for key in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION"):
        monkeypatch.delenv(key, raising=False)
    with fast_dds_writer_profile(7_000_000) as applied:
        xml = Path(os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"]).read_text()
    assert applied and "<nanosec>7000000</nanosec>" in xml and 'is_default_profile="true"' in xml
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in os.environ
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", "/the/users.xml")
    with fast_dds_writer_profile() as applied:
        assert not applied and os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/the/users.xml"
    monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE")
    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_cyclonedds_cpp")
    with fast_dds_writer_profile() as applied:
        assert not applied and "FASTRTPS_DEFAULT_PROFILES_FILE" not in os.environ


def test_lateness_counts_as_a_subscribers_own_only_when_the_other_processes_got_the_same_samples_on_time():
    on_time, late = [0.001] * 5, [0.001, 0.001, 0.335, 0.2, 0.001]
    errors = {f"/t {v}": list(on_time) for v in VARIANTS}
    assert late_only_in_its_own_process(errors) == []  # nothing late
    errors["/t reliable_1000"] = late
    assert late_only_in_its_own_process(errors) == ["/t reliable_1000"]
    errors["/t reliable_10"] = late  # the same samples late in two processes, on time in the third: still theirs
    assert late_only_in_its_own_process(errors) == ["/t reliable_10", "/t reliable_1000"]
    errors["/t best_effort_10"] = late  # every process late on the same samples: the replay's fault, no rerun
    assert late_only_in_its_own_process(errors) == []
    # each process late alone on one sample first, then every process late on sample 4: the replay's fault
    errors = {"/t reliable_1000": [0.001, 0.3, 0.001, 0.001, 0.05], "/t reliable_10": [0.001, 0.001, 0.3, 0.001, 0.05],
              "/t best_effort_10": [0.001, 0.001, 0.001, 0.3, 0.05]}
    assert late_only_in_its_own_process(errors) == []


def test_a_subscriber_whose_teardown_hangs_after_writing_its_rows_is_used_and_one_that_wrote_nothing_fails(tmp_path):
    """Subscribers.finish on two stand-in processes whose teardown hangs (faulthandler's dump and exit 1)."""
    hang = ("import faulthandler, json, sys, time; {write}faulthandler.dump_traceback_later(0.5, exit=True); "
            "time.sleep(30)")
    subs = object.__new__(Subscribers)
    subs.outs = [tmp_path / "wrote.json"]
    rows = {"/t reliable_10": [[1, 2, 3]]}
    write = f"open(sys.argv[1], 'w').write(json.dumps({{'rows': {rows!r}, 'latched': 1}})); "
    subs.procs = [subprocess.Popen([sys.executable, "-c", hang.format(write=write), str(subs.outs[0])],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)]
    assert subs.finish() == {"rows": rows, "latched": [1]}
    subs.outs = [tmp_path / "nothing.json"]
    subs.procs = [subprocess.Popen([sys.executable, "-c", hang.format(write="")], stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True)]
    with pytest.raises(AssertionError, match="Timeout"):
        subs.finish()


def test_the_replays_own_lag_is_read_from_its_summary_line():
    line = ("replayed 1603 messages on 3 topics in 8.001 s (matching 2.11 s, readers' side confirmed, latest 25.9 ms "
            "behind time); all acknowledged")
    assert replay_lag_s(line) == pytest.approx(0.0259) and replay_lag_s(line) > REPLAY_LAG_RERUN_S
    assert "load average" in machine_load()


def _rows(times: list[int], late: dict[int, float] | None = None, keep=None) -> list[tuple[int, int, int]]:
    """A subscription's rows for stamps `times` (ns, also their due reception times), `late` {stamp: s late},
    `keep` the stamps received (default all)."""
    late = late or {}
    return [(t, t + 1000, t + round(late.get(t, 0.0) * 1e9)) for t in times if keep is None or t in keep]


def test_every_trial_is_checked_for_lateness_and_losses_a_lossy_one_too():
    """trial_faults on synthetic arrivals: what a rerun may excuse, and what fails at once, also in a trial with a
    loss (the lateness of what did arrive is checked, not skipped)."""
    times = [i * 10_000_000 for i in range(40)]  # 100 Hz, rate 1
    scaled = {t: t * 1e-9 for t in times}
    period = 0.01

    def faults(rows, lag=0.0):
        return trial_faults(rows, times, scaled, period, lag)

    clean = {f"/t {v}": _rows(times) for v in VARIANTS}
    assert faults(clean) == ([], [])
    # samples 3-5 lost in one process only, which the others got: the subscriber's own, excused
    own_loss = dict(clean, **{"/t best_effort_10": _rows(times, keep=set(times) - set(times[3:6]))})
    excused, fatal = faults(own_loss)
    assert fatal == [] and len(excused) == 1 and "/t best_effort_10: 37 of 40" in excused[0]
    # the same loss, and every process 50 ms late on sample 20 with the replay on time: the lateness fails at once
    late_everywhere = {key: _rows(times, late={times[20]: 0.05}, keep={row[0] for row in got})
                       for key, got in own_loss.items()}
    excused, fatal = faults(late_everywhere)
    assert len(excused) == 1 and len(fatal) == 1 and "the replay on time" in fatal[0] and "50.0 ms" in fatal[0]
    # ... unless the replay says it went out that late itself (the machine woke it late): excused
    excused, fatal = faults(late_everywhere, lag=2 * REPLAY_LAG_RERUN_S)
    assert fatal == [] and len(excused) == 2
    # late in its own process alone, while it also lost samples: excused
    own_late = dict(own_loss, **{"/t best_effort_10": _rows(times, late={times[30]: 0.3},
                                                            keep=set(times) - set(times[3:6]))})
    excused, fatal = faults(own_late)
    assert fatal == [] and any("late only in its own subscriber process" in e for e in excused)
    # the same samples lost in every process, their subscribers keeping up: the replay's, fails at once
    lost_everywhere = {key: _rows(times, keep=set(times[:30])) for key in clean}
    excused, fatal = faults(lost_everywhere)
    assert excused == [] and len(fatal) == 3


def test_arrival_errors_are_matched_by_stamp_when_messages_are_lost():
    times = [i * 10_000_000 for i in range(10)]
    scaled = {t: t * 1e-9 for t in times}
    rows = {"/t reliable_10": _rows(times, keep=set(times[5:]), late={times[7]: 0.03}),
            "/t reliable_1000": _rows(times)}
    err = arrival_errors(rows, scaled, column=2)
    assert set(err["/t reliable_10"]) == set(times[5:])
    assert err["/t reliable_10"][times[7]] == pytest.approx(0.03) and err["/t reliable_10"][times[6]] < 1e-9


def test_a_loss_counts_as_a_subscribers_own_only_when_another_process_received_those_samples():
    times = list(range(10))
    rows = {f"/t {v}": [(t, 0, 0) for t in times] for v in VARIANTS}
    assert lost_only_in_its_own_process(rows, times) == set()
    rows["/t best_effort_10"] = [(t, 0, 0) for t in times[:7]]  # the tail lost in one process only
    assert lost_only_in_its_own_process(rows, times) == {"/t best_effort_10"}
    rows["/t reliable_10"] = rows["/t reliable_1000"] = [(t, 0, 0) for t in times[:8]]  # sample 8+ lost everywhere
    assert lost_only_in_its_own_process(rows, times) == set()


if __name__ == "__main__":
    if sys.argv[1:2] != ["subscribe"]:
        sys.exit("usage: python -m tests.test_replay subscribe OUT --expect N [--prefix NS] [--clock]")
    code = subscriber_main(sys.argv[2:])
    # Its rows are written and its node and context are gone (the readers' removal announced): skip the
    # interpreter's teardown (Fast DDS's static destructors), as biped_planner_node does.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
