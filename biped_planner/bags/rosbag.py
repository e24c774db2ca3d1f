"""rosbag2-compatible MCAP bags: one small writer owns the format, and a reader for replay and reports.

Layout as `ros2 bag record -s mcap` writes it: a folder <name>/ holding metadata.yaml and <name>_0.mcap.
MCAP: profile "ros2", schemas "ros2msg" with the full dependency text, "cdr" messages, channel metadata
with offered_qos_profiles (and topic_type_hash), a "rosbag2" metadata record, chunk indexes, statistics.
The bag is written under a hidden temporary folder and renamed when complete; no bag is overwritten.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from .msgdefs import schema_text, type_hash

ROSBAG2_VERSION = 9  # Jazzy
# Fault injection for the reliability tests: seconds to sleep after each message written (0 = off).
WRITE_DELAY_ENV = "BIPED_PLANNER_TEST_BAG_WRITE_DELAY_S"
INFINITE = {"sec": 9223372036, "nsec": 854775807}
PARTIAL_PREFIX = ".partial-"


class BagError(Exception):
    """A bag cannot be written or read (with a message for the user)."""


@dataclass(frozen=True)
class QosSpec:
    """The QoS a topic was offered with (the subset rosbag2 records)."""

    durability: str = "volatile"  # or "transient_local"
    reliability: str = "reliable"
    depth: int = 10

    def as_dict(self) -> dict:
        return {"history": "keep_last", "depth": self.depth, "reliability": self.reliability,
                "durability": self.durability, "deadline": dict(INFINITE), "lifespan": dict(INFINITE),
                "liveliness": "automatic", "liveliness_lease_duration": dict(INFINITE),
                "avoid_ros_namespace_conventions": False}


@dataclass(frozen=True)
class TopicSpec:
    name: str
    type_name: str  # e.g. trajectory_msgs/msg/JointTrajectory
    qos: QosSpec


@dataclass(frozen=True)
class BagMessage:
    topic: str
    log_time_ns: int
    data: bytes  # CDR


def write_bag(root: Path, name: str, topics: list[TopicSpec], messages: Iterable[BagMessage],
              abort: Callable[[], bool] | None = None) -> Path:
    """Write a complete bag folder root/name atomically; returns its path. Raises BagError.

    `abort` is polled before each message: when it turns true the partial folder is removed and BagError raised.
    """
    root = Path(root)
    final = root / name
    partial = root / f"{PARTIAL_PREFIX}{name}"
    try:
        root.mkdir(parents=True, exist_ok=True)
        if final.exists():
            raise BagError(f"bag {final} exists; bags are never overwritten")
        partial.mkdir()
        mcap_name = f"{name}_0.mcap"
        counts = {t.name: 0 for t in topics}
        t_min, t_max = None, None
        with open(partial / mcap_name, "wb") as stream:
            writer = Writer(stream, compression=CompressionType.NONE, enable_crcs=True)
            writer.start(profile="ros2", library="biped_planner")
            channel_ids = {}
            for t in topics:
                schema_id = writer.register_schema(name=t.type_name, encoding="ros2msg",
                                                   data=schema_text(t.type_name).encode())
                channel_ids[t.name] = writer.register_channel(
                    topic=t.name, message_encoding="cdr", schema_id=schema_id,
                    metadata={"offered_qos_profiles": _yaml_text([t.qos.as_dict()]),
                              "topic_type_hash": type_hash(t.type_name)})
            delay = float(os.environ.get(WRITE_DELAY_ENV, "0") or 0)
            for seq, msg in enumerate(messages):
                if abort is not None and abort():
                    raise BagError("recording interrupted (node shutting down); partial bag removed")
                if delay > 0:
                    stream.flush()
                    time.sleep(delay)
                writer.add_message(channel_id=channel_ids[msg.topic], log_time=msg.log_time_ns,
                                   publish_time=msg.log_time_ns, data=msg.data, sequence=seq)
                counts[msg.topic] += 1
                t_min = msg.log_time_ns if t_min is None else min(t_min, msg.log_time_ns)
                t_max = msg.log_time_ns if t_max is None else max(t_max, msg.log_time_ns)
            info = _bag_info(mcap_name, topics, counts, t_min or 0, t_max or 0)
            writer.add_metadata("rosbag2", {"serialized_metadata": _yaml_text(info)})
            writer.finish()
            stream.flush()
            os.fsync(stream.fileno())
        (partial / "metadata.yaml").write_text(_yaml_text({"rosbag2_bagfile_information": info}))
        if final.exists():
            raise BagError(f"bag {final} appeared while writing; not overwritten")
        os.rename(partial, final)
        return final
    except BagError:
        _remove(partial)
        raise
    except OSError as exc:
        _remove(partial)
        raise BagError(f"cannot write bag under {root}: {exc.strerror or exc}") from exc


# libyaml's emitter when PyYAML has it (its wheels do): the pure-Python one took ~12 ms of every bag.
_YAML_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def _yaml_text(data: object) -> str:
    return yaml.dump(data, Dumper=_YAML_DUMPER, sort_keys=False)


def _remove(folder: Path) -> None:
    try:
        for f in folder.iterdir():
            f.unlink()
        folder.rmdir()
    except OSError:
        pass


def _bag_info(mcap_name: str, topics: list[TopicSpec], counts: dict[str, int], t_min: int, t_max: int) -> dict:
    total = sum(counts.values())
    return {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": t_max - t_min},
        "starting_time": {"nanoseconds_since_epoch": t_min},
        "message_count": total,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type_name, "serialization_format": "cdr",
                                "offered_qos_profiles": [t.qos.as_dict()],
                                "type_description_hash": type_hash(t.type_name)},
             "message_count": counts[t.name]} for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [mcap_name],
        "files": [{"path": mcap_name, "starting_time": {"nanoseconds_since_epoch": t_min},
                   "duration": {"nanoseconds": t_max - t_min}, "message_count": total}],
        "custom_data": {"recorder": "biped_planner", "created_unix_s": f"{time.time():.3f}"},
        "ros_distro": "jazzy",
    }


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    type_name: str
    log_time_ns: int
    data: bytes
    qos: dict


def mcap_path(bag: Path) -> Path:
    """The .mcap file of a bag folder (or the file itself)."""
    bag = Path(bag)
    if bag.is_file():
        return bag
    files = sorted(bag.glob("*.mcap"))
    if not files:
        raise BagError(f"{bag}: not a bag (no .mcap file)")
    return files[0]


def read_bag(bag: Path) -> Iterator[RecordedMessage]:
    """Every message of a bag in log-time order, CRCs validated. Raises BagError on a damaged file."""
    path = mcap_path(bag)
    try:
        with open(path, "rb") as stream:
            reader = make_reader(stream, validate_crcs=True)
            header = reader.get_header()
            if header.profile != "ros2":
                raise BagError(f"{path}: MCAP profile {header.profile!r}, expected 'ros2'")
            qos_by_channel: dict[int, dict] = {}  # parsed once per channel: per message it was most of a replay's start
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                qos = qos_by_channel.get(channel.id)
                if qos is None:
                    qos_text = channel.metadata.get("offered_qos_profiles", "[]")
                    qos = qos_by_channel[channel.id] = (yaml.load(qos_text, Loader=_YAML_LOADER) or [{}])[0]
                yield RecordedMessage(channel.topic, schema.name if schema else "", message.log_time,
                                      bytes(message.data), qos)
    except BagError:
        raise
    except (McapError, EOFError, ValueError, KeyError, IndexError, OSError, yaml.YAMLError,
            MemoryError, OverflowError) as exc:
        raise BagError(f"{path}: damaged or truncated bag ({type(exc).__name__}: {exc})") from None
    except Exception as exc:  # the mcap reader raises assorted errors on garbage  # noqa: BLE001
        raise BagError(f"{path}: damaged or truncated bag ({type(exc).__name__}: {exc})") from None
