"""Bag replay as `ros2 bag play` does it: writers with the recorded QoS (or a per-topic override), messages paced
by the clock only (recorded log times scaled by the rate, /clock on request), never waiting on readers.

Matching is waited for once, before the first message: every stream topic (volatile: a late reader misses what
went before) until the DDS-level matched events count the readers asked for, then the readers' side of those
matches (wait_for_readers_side). While streaming nothing waits on acknowledgements: on Fast DDS a reliable
writer's acks follow its heartbeats (every 3 s by default), so pacing by acks played an 8 s, 100 Hz bag in about
a minute and reliable readers of depth 10 lost most of it. At the end a bounded wait for acknowledgements keeps
a reliable reader from being cut off by the process exiting; with Fast DDS the replay's writers heartbeat every
20 ms (fast_dds_writer_profile), so that wait, and the repair of a sample lost on the way, take tens of ms.
--fast is the explicit alternative: no clock, acknowledgements every few messages per reliable topic. A reliable
reader acknowledges a sample once it is in its history, not once its callback took it, so a window as deep as a
KEEP_LAST reader's history lets the next window replace samples still waiting for the callback: with 10, a depth-10
reader lost 4-41 of 801 samples in 4 of 4 runs here; with 5 (one window received, one in flight) none in 6 runs, 3
of them with both cores busy. A reader that falls further behind than that still loses samples: --fast paces by
acknowledgements, and nothing in DDS reports a KEEP_LAST reader's callbacks.
"""

from __future__ import annotations

import gc
import os
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import rclpy
import yaml
from rcl_interfaces.srv import ListParameters
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from ..bags.msgdefs import message_class
from ..bags.rosbag import RecordedMessage
from ..bags.streams import stamp


class ReplayError(Exception):
    """Replay input that cannot be used (an overrides file, a remap), with a message for the user."""


# rosbag2 records the policies by name (Jazzy) or as rmw enum values (Humble and older bags).
HISTORY = {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL,
           1: HistoryPolicy.KEEP_LAST, 2: HistoryPolicy.KEEP_ALL}
RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT,
               1: ReliabilityPolicy.RELIABLE, 2: ReliabilityPolicy.BEST_EFFORT}
DURABILITY = {"volatile": DurabilityPolicy.VOLATILE, "transient_local": DurabilityPolicy.TRANSIENT_LOCAL,
              1: DurabilityPolicy.TRANSIENT_LOCAL, 2: DurabilityPolicy.VOLATILE}
OVERRIDE_VALUES = {"history": ("keep_last", "keep_all"), "reliability": ("reliable", "best_effort"),
                   "durability": ("volatile", "transient_local")}
MAX_DEPTH = 2**31 - 1
CLOCK_TOPIC = "/clock"
HEARTBEAT_PERIOD_NS = 20_000_000  # Fast DDS's default is 3 s
FAST_HEARTBEAT_PERIOD_NS = 5_000_000  # --fast waits on acks all along: a window costs about one heartbeat
FAST_DDS_PROFILE_ENV = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
FAST_DDS_PROFILE_FILES = ("DEFAULT_FASTRTPS_PROFILES.xml", "DEFAULT_FASTDDS_PROFILES.xml")
MATCH_SETTLE_S = 0.5  # once one stream topic has its readers, how long the others get after the last new match
# The matched event is the writer's side. A reader matches the writer when its participant has taken in the writer's
# announcement (SEDP), and a volatile reader drops what arrives before: seen up to > 250 ms after the writer's side
# on a loaded machine, losing the first messages. Barrier: a service call to each subscribing node (its parameter
# service, which rclpy and rclcpp nodes have) answers only once that node has matched our request writer, announced
# after the stream writers on the same ordered SEDP stream, so its readers have matched those too.
PROBE_S = 3.0  # at most, for the barrier (a node without parameter services is not asked)
PROBE_RETRY_S = 0.2  # a request sent before the node matched our request writer is lost: send again
MATCH_GRACE_S = 0.25  # for subscribing nodes the barrier cannot ask
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"  # rmw_dds_common's name for a reader whose node the graph does not know yet


@contextmanager
def fast_dds_writer_profile(heartbeat_ns: int = HEARTBEAT_PERIOD_NS) -> Iterator[bool]:
    """Around rclpy.init() and the node's creation: a default Fast DDS writer profile whose reliable writers
    heartbeat every heartbeat_ns (the rest as Fast DDS's defaults; ROS QoS still set by the rmw).
    Nothing is changed under another rmw or when the user has a Fast DDS profile of their own. Yields whether
    the profile applies."""
    rmw = os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if (rmw != "rmw_fastrtps_cpp" or any(os.environ.get(k) for k in FAST_DDS_PROFILE_ENV)
            or any(Path(f).exists() for f in FAST_DDS_PROFILE_FILES)):
        yield False
        return
    xml = ('<?xml version="1.0" encoding="UTF-8" ?>\n'
           '<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"><profiles>\n'
           '  <data_writer profile_name="biped_planner_replay" is_default_profile="true"><times><heartbeatPeriod>'
           f'<sec>0</sec><nanosec>{heartbeat_ns}</nanosec></heartbeatPeriod></times></data_writer>\n'
           '</profiles></dds>\n')
    with tempfile.TemporaryDirectory(prefix="biped_planner_replay_") as folder:
        path = Path(folder) / "fastdds_profile.xml"
        path.write_text(xml)
        os.environ[FAST_DDS_PROFILE_ENV[0]] = str(path)
        try:
            yield True
        finally:
            del os.environ[FAST_DDS_PROFILE_ENV[0]]


def qos_from_recording(recorded: dict, override: dict | None = None) -> QoSProfile:
    """The writer's QoS: the recorded offered profile, with an override's keys replacing the recorded ones.
    Unknown or missing policies fall back to reliable, volatile, keep_last 10 (rclpy's default)."""
    q = {**recorded, **(override or {})}
    depth = q.get("depth")
    return QoSProfile(
        history=HISTORY.get(q.get("history", "keep_last"), HistoryPolicy.KEEP_LAST),
        depth=depth if isinstance(depth, int) and not isinstance(depth, bool) and depth > 0 else 10,
        reliability=RELIABILITY.get(q.get("reliability"), ReliabilityPolicy.RELIABLE),
        durability=DURABILITY.get(q.get("durability"), DurabilityPolicy.VOLATILE))


def load_qos_overrides(path: Path) -> dict[str, dict]:
    """A `--qos-profile-overrides-path` file as `ros2 bag play` reads it: recorded topic -> any of history
    (keep_last | keep_all), depth (>= 1), reliability (reliable | best_effort), durability (volatile |
    transient_local). Raises ReplayError naming the file and the entry at fault."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read the QoS overrides ({exc.strerror or exc})") from None
    except yaml.YAMLError as exc:
        raise ReplayError(f"{path}: not YAML ({str(exc).splitlines()[0]})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ReplayError(f"{path}: expected a mapping of topic -> QoS profile, got {type(data).__name__}")
    out: dict[str, dict] = {}
    for topic, profile in data.items():
        where = f"{path}: {topic}"
        if not isinstance(topic, str) or not topic.startswith("/"):
            raise ReplayError(f"{path}: {topic!r}: topic names are absolute (/name), as recorded")
        if not isinstance(profile, dict) or not profile:
            raise ReplayError(f"{where}: expected a mapping of QoS policies")
        for key, value in profile.items():
            if key == "depth":
                if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= MAX_DEPTH:
                    raise ReplayError(f"{where}: depth must be an integer in [1, {MAX_DEPTH}], got {value!r}")
            elif key in OVERRIDE_VALUES:
                if value not in OVERRIDE_VALUES[key]:
                    raise ReplayError(f"{where}: {key} must be one of {', '.join(OVERRIDE_VALUES[key])}, "
                                      f"got {value!r}")
            else:
                raise ReplayError(f"{where}: unsupported QoS key {key!r} (supported: history, depth, "
                                  "reliability, durability)")
        out[topic] = dict(profile)
    return out


def replay_topic(name: str, namespace: str, remaps: dict[str, str]) -> str:
    """A recorded topic's name on replay: remapped if asked, else under `namespace` (if any)."""
    if name in remaps:
        return remaps[name]
    ns = namespace.strip("/")
    return f"/{ns}{name}" if ns else name


def parse_remaps(items: Sequence[str]) -> dict[str, str]:
    out = {}
    for item in items:
        src, sep, dst = item.partition(":=")
        if not sep or not src.startswith("/") or not dst.startswith("/"):
            raise ReplayError(f"--remap wants /from:=/to, got {item!r}")
        out[src] = dst
    return out


@dataclass(frozen=True)
class ReplayOptions:
    rate: float = 1.0  # playback speed factor (> 0)
    fast: bool = False  # as fast as the readers allow: no clock; acks every fast_window messages per reliable topic
    fast_window: int = 5  # half rclpy's default reader depth (module docstring: acknowledged is not taken)
    namespace: str = ""
    remaps: dict[str, str] = field(default_factory=dict)
    clock: bool = False  # publish /clock with the recorded times
    wait_for_subscribers_s: float = 10.0  # 0: start at once
    min_subscribers: int = 1  # matched readers every stream topic waits for
    ack_timeout_s: float = 5.0  # at the end (and per --fast window), for reliable readers' acks (0: none)
    linger_s: float = 0.5  # latched topics stay up this long after the end
    qos_overrides: dict[str, dict] = field(default_factory=dict)


@dataclass(frozen=True)
class ReplayReport:
    messages: int
    topics: int
    matching_s: float  # from the publishers' creation to the first message
    matched: dict[str, int]  # stream topic (as replayed) -> readers matched when playing started
    played_s: float  # first message to last
    max_lag_s: float  # latest a message went out after its due time
    acked: bool | None  # every reliable reader acknowledged everything within ack_timeout_s (None: not waited)
    stalled: int = 0  # --fast: windows whose acknowledgements did not come within ack_timeout_s
    confirmed: bool | None = None  # every subscribing node answered the barrier (None: no wait for matching)


def wait_for_matching(node: Node, matched: dict[str, int], minimum: int, deadline_s: float,
                      settle_s: float = MATCH_SETTLE_S) -> bool:
    """Spin until every stream topic has `minimum` readers matched at the DDS level (the publishers' matched
    events; the graph's subscription count can say so a few hundred ms earlier, and what is published meanwhile
    is lost). Once one topic has them, the others get settle_s after the last new match: a topic nobody reads
    does not hold the replay up. True when every topic had its readers."""
    t_end = time.monotonic() + deadline_s
    seen, t_change = dict(matched), time.monotonic()
    while (now := time.monotonic()) < t_end:
        if all(n >= minimum for n in matched.values()):
            return True
        if matched != seen:
            seen, t_change = dict(matched), now
        if any(n >= minimum for n in matched.values()) and now - t_change >= settle_s:
            return False
        rclpy.spin_once(node, timeout_sec=0.01)
    return all(n >= minimum for n in matched.values())


def wait_for_readers_side(node: Node, topics: Sequence[str], deadline_s: float = PROBE_S) -> bool:
    """Until every node subscribing to `topics` has answered a `list_parameters` call (see PROBE_S): then its
    readers have matched this node's writers made before the call's. False if some node could not be asked or
    did not answer within deadline_s (the caller then waits MATCH_GRACE_S)."""
    me = ("/" + node.get_namespace().strip("/"), node.get_name())
    clients: dict[str, object] = {}  # service -> client, until it answers
    sent: dict[str, tuple] = {}  # service -> (future, when sent)
    answered: set[str] = set()
    unaskable: set[tuple[str, str]] = set()  # nodes without a list_parameters service
    first_seen: dict[tuple[str, str], float] = {}  # nodes seen without a list_parameters service yet
    request = ListParameters.Request(prefixes=["biped_planner_replay_probe"], depth=1)
    t_end = time.monotonic() + deadline_s
    try:
        while (now := time.monotonic()) < t_end:
            # the graph names a reader's node (ros_discovery_info) a moment after DDS has matched the reader
            subscribers = {("/" + i.node_namespace.strip("/"), i.node_name)
                           for t in topics for i in node.get_subscriptions_info_by_topic(t)}
            unnamed = any(name == UNKNOWN_NODE for _, name in subscribers)
            for ns, name in subscribers - {me} - unaskable:
                if name == UNKNOWN_NODE:
                    continue
                service = f"{ns.rstrip('/')}/{name}/list_parameters"
                if service in clients or service in answered:
                    continue
                try:
                    services = dict(node.get_service_names_and_types_by_node(name, ns))
                except RuntimeError:  # rclpy's RCLError: the node left the graph meanwhile
                    services = {}
                if service in services:
                    clients[service] = node.create_client(ListParameters, service)
                    first_seen.pop((ns, name), None)
                elif now - first_seen.setdefault((ns, name), now) >= PROBE_RETRY_S:  # its services come later
                    unaskable.add((ns, name))
            for service, client in list(clients.items()):
                future, when = sent.get(service, (None, 0.0))
                if future is not None and future.done() and future.result() is not None:
                    node.destroy_client(clients.pop(service))
                    answered.add(service)
                elif now - when >= PROBE_RETRY_S and client.service_is_ready():
                    sent[service] = (client.call_async(request), now)
            if not unnamed and not clients and set(first_seen) <= unaskable:
                return not unaskable
            rclpy.spin_once(node, timeout_sec=0.005)
        return False
    finally:
        for client in clients.values():
            node.destroy_client(client)


def _sleep_until(t: float) -> None:
    while (left := t - time.monotonic()) > 0:
        time.sleep(min(left, 0.5))


def replay(node: Node, messages: Sequence[RecordedMessage], options: ReplayOptions,
           warn: Callable[[str], None]) -> ReplayReport:
    """Republish `messages` (in log-time order) from `node`; returns what happened. Types not installed are
    skipped with a warning; so are overrides for topics the bag does not have."""
    publishers: dict[str, Publisher | None] = {}
    reliable: list[Publisher] = []
    window: dict[str, int] = {}  # --fast: reliable topic -> messages sent before waiting for every reader's acks
    in_flight: dict[str, int] = {}
    matched: dict[str, int] = {}  # stream topic (as replayed) -> readers matched at the DDS level

    def on_match(topic: str) -> PublisherEventCallbacks:
        return PublisherEventCallbacks(matched=lambda info: matched.__setitem__(topic, info.current_count))

    for topic in sorted(set(options.qos_overrides) - {m.topic for m in messages}):
        warn(f"QoS override for {topic}: the bag has no such topic")
    for m in messages:
        if m.topic in publishers:
            continue
        try:
            cls = message_class(m.type_name)
        except (ImportError, AttributeError, ValueError):
            warn(f"skipping {m.topic}: type {m.type_name} not installed")
            publishers[m.topic] = None
            continue
        qos = qos_from_recording(m.qos, options.qos_overrides.get(m.topic))
        name = replay_topic(m.topic, options.namespace, options.remaps)
        stream = qos.durability == DurabilityPolicy.VOLATILE
        if stream:
            matched[name] = 0
        pub = node.create_publisher(cls, name, qos, event_callbacks=on_match(name) if stream else None)
        publishers[m.topic] = pub
        if qos.reliability == ReliabilityPolicy.RELIABLE:
            reliable.append(pub)
            if options.fast:  # a KEEP_LAST writer must not replace what is in flight
                keep = qos.depth if qos.history == HistoryPolicy.KEEP_LAST else options.fast_window
                window[m.topic], in_flight[m.topic] = max(1, min(options.fast_window, keep)), 0
    clock = None
    if options.clock:
        matched[CLOCK_TOPIC] = 0
        # reliable keep_last: matches reliable and best-effort readers (rclcpp's ClockQoS is best effort)
        clock = node.create_publisher(Clock, CLOCK_TOPIC, QoSProfile(depth=10), event_callbacks=on_match(CLOCK_TOPIC))
        reliable.append(clock)
    t_created = time.monotonic()
    confirmed = None
    if options.wait_for_subscribers_s > 0:
        if not wait_for_matching(node, matched, options.min_subscribers, options.wait_for_subscribers_s):
            short = ", ".join(f"{t} {n}" for t, n in matched.items() if n < options.min_subscribers)
            warn(f"fewer than {options.min_subscribers} subscriber(s) matched after "
                 f"{options.wait_for_subscribers_s:g} s ({short}); playing anyway")
        if any(matched.values()):
            confirmed = wait_for_readers_side(node, [t for t, n in matched.items() if n])
            if not confirmed:
                _sleep_until(time.monotonic() + MATCH_GRACE_S)
    at_start = dict(matched)
    if options.fast:  # a best-effort reader sends no acknowledgements: nothing tells --fast to wait for it
        names = {replay_topic(t, options.namespace, options.remaps) for t in window}
        unpaced = sorted(n for n in names for info in node.get_subscriptions_info_by_topic(n)
                         if info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT)
        if unpaced:
            warn(f"best-effort subscribers on {', '.join(dict.fromkeys(unpaced))}: --fast cannot pace for them "
                 "(they may lose messages); --rate paces for every reader")
    t_first = messages[0].log_time_ns
    last_clock = None
    max_lag = 0.0
    stalled = 0
    gc.collect()
    gc.freeze()  # what exists now is never scanned again: no long collection pause in the middle of the stream
    t0 = time.monotonic()
    for m in messages:
        pub = publishers[m.topic]
        if pub is None:
            continue
        if not options.fast:
            due = t0 + (m.log_time_ns - t_first) * 1e-9 / options.rate
            _sleep_until(due)
            max_lag = max(max_lag, time.monotonic() - due)
        if clock is not None and (last_clock is None or m.log_time_ns > last_clock):
            clock.publish(Clock(clock=stamp(m.log_time_ns)))
            last_clock = m.log_time_ns
        pub.publish(m.data)  # serialized CDR, as recorded
        if m.topic in window:
            in_flight[m.topic] += 1
            if in_flight[m.topic] >= window[m.topic]:
                in_flight[m.topic] = 0
                if not pub.wait_for_all_acked(Duration(seconds=options.ack_timeout_s)):
                    if not stalled:
                        warn(f"{pub.topic_name}: no acknowledgement within {options.ack_timeout_s:g} s; going on")
                    stalled += 1
    played = time.monotonic() - t0
    gc.unfreeze()
    acked = None
    if options.ack_timeout_s > 0:  # one deadline for all the writers
        t_end = time.monotonic() + options.ack_timeout_s
        acked = all([p.wait_for_all_acked(Duration(seconds=max(0.0, t_end - time.monotonic()))) for p in reliable])
    _sleep_until(time.monotonic() + options.linger_s)
    return ReplayReport(messages=len(messages), topics=sum(p is not None for p in publishers.values()),
                        matching_s=t0 - t_created, matched=at_start, played_s=played, max_lag_s=max_lag,
                        acked=acked, stalled=stalled, confirmed=confirmed)
