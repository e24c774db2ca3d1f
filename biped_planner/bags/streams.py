"""What a bag's per-sample streams hold: a JointState and a base pose per trajectory sample, logged along the
plan's own timeline; the topics of a plan's bag and the QoS they are recorded with."""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState

from .rosbag import QosSpec

if TYPE_CHECKING:
    from ..core.multistep import SteppedSamples

LATCHED_SPEC = QosSpec(durability="transient_local", reliability="reliable", depth=1)
STREAM_SPEC = QosSpec(durability="volatile", reliability="reliable", depth=100)
DEFAULT_TOPICS = {
    "request": "/biped_planner/plan_request", "trajectory": "/biped_planner/joint_trajectory",
    "zmp": "/biped_planner/zmp", "metrics": "/biped_planner/metrics", "joint_states": "/joint_states",
    "base_pose": "/biped_planner/base_pose", "walk_request": "/biped_planner/walk_request",
}


def stamp(t_ns: int) -> Time:
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def joint_state(samples: SteppedSamples, i: int, stamp_ns: int) -> JointState:
    """Sample i as a JointState stamped stamp_ns (samples: SteppedSamples, or any object with its fields)."""
    msg = JointState()
    msg.header.stamp = stamp(stamp_ns)
    msg.name = list(samples.joint_names)
    msg.position = samples.positions[:, i].tolist()
    msg.velocity = samples.velocities[:, i].tolist()
    msg.effort = samples.efforts[:, i].tolist()
    return msg


def base_pose(samples: SteppedSamples, i: int, stamp_ns: int, frame_id: str) -> PoseStamped:
    """Pose of base_link (the pelvis at the hips) at sample i, in frame_id: x forward, z up, pitch about +y."""
    msg = PoseStamped()
    msg.header.stamp = stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.pose.position.x, msg.pose.position.z = float(samples.hip_position[0, i]), float(samples.hip_position[1, i])
    half = 0.5 * float(samples.torso_pitch[i])  # rotation about +y
    msg.pose.orientation.w, msg.pose.orientation.y = math.cos(half), math.sin(half)
    return msg


def sample_times_ns(samples: SteppedSamples, start_ns: int) -> Iterator[tuple[int, int]]:
    """(sample index, log time) along the plan's own timeline, starting at start_ns."""
    for i, t in enumerate(samples.t):
        yield i, start_ns + int(round(float(t) * 1e9))


CDR_LE = b"\x00\x01\x00\x00"  # the encapsulation header rclpy's serializer writes (plain CDR, little endian)


class _CdrLayout:
    """A message of fixed shape in CDR (little endian, alignment from after the encapsulation header): its bytes
    with the fields that vary per message left as slots, and where each slot is."""

    def __init__(self) -> None:
        self.body = bytearray()
        self.slots: dict[str, int] = {}

    def _align(self, k: int) -> None:
        self.body += b"\x00" * (-len(self.body) % k)

    def uint32(self, value: int) -> None:
        self._align(4)
        self.body += struct.pack("<I", value)

    def string(self, text: str) -> None:
        data = text.encode()
        self.uint32(len(data) + 1)
        self.body += data + b"\x00"

    def slot(self, name: str, alignment: int, size: int) -> None:
        self._align(alignment)
        self.slots[name] = len(self.body)
        self.body += b"\x00" * size

    def doubles(self, name: str, count: int) -> None:
        """A float64[] of `count` values (count > 0: an empty sequence is not aligned for its values)."""
        self.uint32(count)
        self.slot(name, 8, 8 * count)

    def records(self, n: int) -> np.ndarray:
        """n copies of the message, one per row (uint8), to fill the slots of."""
        return np.tile(np.frombuffer(CDR_LE + bytes(self.body), dtype=np.uint8), (n, 1))

    def put(self, rows: np.ndarray, name: str, values: np.ndarray) -> None:
        """Write (n, k) values (their dtype's little-endian bytes) into slot `name` of each row."""
        at = 4 + self.slots[name]
        values = np.ascontiguousarray(values.astype(values.dtype.newbyteorder("<"), copy=False))
        flat = values.reshape(values.shape[0], -1).view(np.uint8)
        rows[:, at:at + flat.shape[1]] = flat


def _stamps(layout: _CdrLayout, rows: np.ndarray, stamps_ns: np.ndarray) -> None:
    layout.put(rows, "sec", (stamps_ns // 1_000_000_000).astype(np.int32)[:, None])
    layout.put(rows, "nanosec", (stamps_ns % 1_000_000_000).astype(np.uint32)[:, None])


def _header(layout: _CdrLayout, frame_id: str) -> None:
    layout.slot("sec", 4, 4)
    layout.slot("nanosec", 4, 4)
    layout.string(frame_id)


def _split(rows: np.ndarray) -> list[bytes]:
    blob, width = rows.tobytes(), rows.shape[1]
    return [blob[i:i + width] for i in range(0, len(blob), width)]


def joint_state_records(samples: SteppedSamples, indices: range, stamps_ns: np.ndarray) -> list[bytes]:
    """The serialized joint_state(samples, i, stamp) of each sample index (int64 stamps, ns), built in bulk: the
    same bytes rclpy's serializer writes, but for the alignment padding (zero here)."""
    names = list(samples.joint_names)
    layout = _CdrLayout()
    _header(layout, "")
    layout.uint32(len(names))
    for name in names:
        layout.string(name)
    for field in ("position", "velocity", "effort"):
        layout.doubles(field, len(names))
    rows = layout.records(len(indices))
    _stamps(layout, rows, np.asarray(stamps_ns, dtype=np.int64))
    cols = slice(indices.start, indices.stop, indices.step)
    for field, values in (("position", samples.positions), ("velocity", samples.velocities),
                          ("effort", samples.efforts)):
        layout.put(rows, field, np.asarray(values, dtype=np.float64)[:, cols].T)
    return _split(rows)


def base_pose_records(samples: SteppedSamples, indices: range, stamps_ns: np.ndarray, frame_id: str) -> list[bytes]:
    """The serialized base_pose(samples, i, stamp, frame_id) of each sample index, built in bulk (as above)."""
    layout = _CdrLayout()
    _header(layout, frame_id)
    layout.slot("pose", 8, 7 * 8)  # position x, y, z; orientation x, y, z, w
    rows = layout.records(len(indices))
    _stamps(layout, rows, np.asarray(stamps_ns, dtype=np.int64))
    cols = slice(indices.start, indices.stop, indices.step)
    pose = np.zeros((len(indices), 7))
    pose[:, 0] = np.asarray(samples.hip_position, dtype=np.float64)[0, cols]
    pose[:, 2] = np.asarray(samples.hip_position, dtype=np.float64)[1, cols]
    halves = [0.5 * float(p) for p in np.asarray(samples.torso_pitch)[cols]]  # math's cos / sin, as base_pose
    pose[:, 4] = [math.sin(h) for h in halves]
    pose[:, 6] = [math.cos(h) for h in halves]
    layout.put(rows, "pose", pose)
    return _split(rows)


def stream_stamps_ns(samples: SteppedSamples, start_ns: int) -> np.ndarray:
    """sample_times_ns's log times, all at once (int64 ns)."""
    return start_ns + np.round(np.asarray(samples.t, dtype=np.float64) * 1e9).astype(np.int64)
