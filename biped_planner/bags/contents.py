"""A plan bag or a walk bag decoded (what sim/reference.py and analysis/report.py read): the latched messages and
the base-pose stream, checked for completeness. Raises BagError with a clear message."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .msgdefs import decode
from .rosbag import BagError, read_bag


@dataclass
class BagData:
    """What one plan's bag holds, decoded."""

    path: Path
    request: object
    trajectory: object
    zmp: object
    metrics: object
    t: np.ndarray  # trajectory sample times (s)
    positions: np.ndarray  # (n, 6) rad
    velocities: np.ndarray
    efforts: np.ndarray
    hip: np.ndarray  # (n, 2) m, x forward / z up
    torso_pitch: np.ndarray  # rad

    @property
    def label(self) -> str:
        return f"{self.metrics.gait_type} (w = {self.metrics.weight:g})"


def _decoded(path: Path, kind: str, needed: set[str]) -> tuple[dict, list, object, np.ndarray]:
    """A bag's latched messages by type name, its base-pose stream, its trajectory and the trajectory's sample times
    (s). Raises BagError on a damaged message, a missing type (`kind`: what the bag should be) or a base-pose stream
    that does not match the trajectory."""
    latched, poses = {}, []
    for m in read_bag(path):
        if m.type_name.endswith("JointState"):
            continue
        try:
            msg = decode(m.type_name, m.data)
        except Exception as exc:  # noqa: BLE001  (garbage CDR raises assorted errors)
            raise BagError(f"{path}: cannot decode {m.topic} ({type(exc).__name__})") from None
        if m.type_name.endswith("PoseStamped"):
            poses.append(msg)
        else:
            latched.setdefault(m.type_name.rsplit("/", 1)[1], msg)
    missing = needed - set(latched)
    if missing:
        raise BagError(f"{path}: not a biped_planner {kind} bag (missing {sorted(missing)})")
    traj = latched["JointTrajectory"]
    t = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in traj.points])
    if len(poses) != len(t):
        raise BagError(f"{path}: base_pose stream has {len(poses)} samples for {len(t)} trajectory points")
    return latched, poses, traj, t


def base_poses(poses: list) -> tuple[np.ndarray, np.ndarray]:
    """The base-pose stream's hip positions ((n, 2) m, x forward / z up) and torso pitches (rad, about +y)."""
    hip = np.array([[p.pose.position.x, p.pose.position.z] for p in poses]).reshape(-1, 2)
    pitch = np.array([2 * np.arctan2(p.pose.orientation.y, p.pose.orientation.w) for p in poses])
    return hip, pitch


def load_bag(path: Path) -> BagData:
    """Decode a plan bag. Raises BagError with a clear message on anything missing or damaged."""
    path = Path(path)
    latched, poses, traj, t = _decoded(path, "plan", {"ResolvedPlanRequest", "JointTrajectory", "ZmpTrajectory",
                                                       "GaitMetrics"})
    hip, pitch = base_poses(poses)
    return BagData(path, latched["ResolvedPlanRequest"], traj, latched["ZmpTrajectory"], latched["GaitMetrics"], t,
                   np.array([p.positions for p in traj.points]), np.array([p.velocities for p in traj.points]),
                   np.array([p.effort for p in traj.points]), hip, pitch)


def is_walk_bag(path: Path) -> bool:
    """Whether a bag is a walk's (it carries a ResolvedWalkRequest). Raises BagError on an unreadable bag."""
    return any(m.type_name.endswith("ResolvedWalkRequest") for m in read_bag(Path(path)))


@dataclass
class WalkBagData:
    """What one walk's bag holds, decoded: its request, trajectory, ZMP and the base-pose stream."""

    path: Path
    request: object  # ResolvedWalkRequest
    trajectory: object
    zmp: object
    t: np.ndarray  # trajectory sample times (s)
    hip: np.ndarray  # (n, 2) m, x forward / z up: the base-pose stream, one per trajectory sample
    torso_pitch: np.ndarray  # rad


def load_walk_bag(path: Path) -> WalkBagData:
    """Decode a walk bag. Raises BagError on anything missing or damaged."""
    latched, poses, traj, t = _decoded(Path(path), "walk", {"ResolvedWalkRequest", "JointTrajectory", "ZmpTrajectory"})
    return WalkBagData(Path(path), latched["ResolvedWalkRequest"], traj, latched["ZmpTrajectory"], t,
                       *base_poses(poses))
