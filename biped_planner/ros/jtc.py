"""joint_trajectory_controller (ROS 2 Jazzy) acceptance rules, for the configuration a trajectory is meant for.

Mirrors `JointTrajectoryController::validate_trajectory_msg` / `validate_trajectory_point_field`
(ros2_controllers, jazzy branch, joint_trajectory_controller.cpp) and the command-interface combinations of
`validate_jtc_parameters.hpp`. Beyond JTC, non-finite values are reported too (JTC would pass NaN on).
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass

import numpy as np
from trajectory_msgs.msg import JointTrajectory

FLT_EPSILON = 1.1920928955078125e-07  # std::numeric_limits<float>::epsilon(), JTC's "zero" end velocity
INTERFACES = ("position", "velocity", "acceleration", "effort")


@dataclass(frozen=True)
class JtcConfig:
    """The JTC parameters that decide whether a trajectory is accepted (JTC's defaults where it has one)."""

    joints: tuple[str, ...]
    command_interfaces: tuple[str, ...] = ("position",)
    allow_nonzero_velocity_at_trajectory_end: bool = False
    allow_partial_joints_goal: bool = False
    allow_integration_in_goal_trajectories: bool = False

    @property
    def has_effort_command_interface(self) -> bool:
        """JTC accepts `effort` fields only with an effort command interface."""
        return "effort" in self.command_interfaces


def command_interface_problem(interfaces: tuple[str, ...] | list[str]) -> str:
    """JTC's check of the command_interfaces parameter: '' if valid, else the reason."""
    interfaces = list(interfaces)
    if not interfaces:
        return "command_interfaces must not be empty"
    if len(set(interfaces)) != len(interfaces) or any(i not in INTERFACES for i in interfaces):
        return f"command_interfaces must be distinct values of {INTERFACES}, got {interfaces}"
    if "velocity" in interfaces and len(interfaces) > 1 and "position" not in interfaces:
        return "'velocity' command interface can be used either alone or 'position' command interface has to be present"
    if "acceleration" in interfaces and "velocity" not in interfaces and "position" not in interfaces:
        return "'acceleration' command interface can only be used if 'velocity' and 'position' are present"
    if "effort" in interfaces and not (len(interfaces) == 1 or (len(interfaces) == 2 and "position" in interfaces)):
        return "'effort' command interface has to be used alone or with a 'position' interface"
    return ""


def _seconds(d) -> float:
    return d.sec + d.nanosec * 1e-9


def _points_acceptable(points, n: int, config: JtcConfig) -> bool:
    """True when no point breaks a per-point rule of trajectory_problems (times strictly increasing, field sizes,
    effort fields, finite values), checked over all points at once; False: maybe one does (the per-point loop
    then says which)."""
    times = np.fromiter((p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in points), float,
                        len(points))
    if len(points) > 1 and not np.all(np.diff(times) > 0.0):
        return False
    sizes = np.array([(len(p.positions), len(p.velocities), len(p.accelerations), len(p.effort)) for p in points],
                     dtype=np.int64).reshape(-1, 4)
    fields = sizes[:, :3]
    if config.allow_integration_in_goal_trajectories:
        if not np.all(fields.max(axis=1) > 0) or not np.all((fields == 0) | (fields == n)):
            return False
    elif not np.all(fields[:, 0] == n) or not np.all((fields[:, 1:] == 0) | (fields[:, 1:] == n)):
        return False
    effort = sizes[:, 3]
    allowed = (effort == 0) | (effort == n) if config.has_effort_command_interface else effort == 0
    if not np.all(allowed):
        return False
    values = b"".join(b for p in points for b in (_raw(p.positions), _raw(p.velocities), _raw(p.accelerations),
                                                  _raw(p.effort)))
    return bool(np.all(np.isfinite(np.frombuffer(values, dtype=np.float64))))


def _raw(values) -> bytes:
    """A float64[] field's values as bytes (the generated messages hold array('d'))."""
    return values.tobytes() if isinstance(values, array) and values.typecode == "d" else \
        np.asarray(values, dtype=np.float64).tobytes()


def trajectory_problems(msg: JointTrajectory, config: JtcConfig) -> list[str]:
    """Why a JTC configured as `config` would reject `msg` (empty list: it accepts it)."""
    problems: list[str] = []
    names = list(msg.joint_names)
    if not config.allow_partial_joints_goal and len(names) != len(config.joints):
        problems.append("Joints on incoming trajectory don't match the controller joints "
                        f"({len(names)} names for {len(config.joints)} joints)")
    if not names:
        problems.append("Empty joint names on incoming trajectory")
    if not msg.points:
        problems.append("Empty trajectory received")
        return problems
    problems += [f"Incoming joint {n} doesn't match the controller's joints" for n in names if n not in config.joints]
    if not config.allow_nonzero_velocity_at_trajectory_end:
        for name, v in zip(names, msg.points[-1].velocities):
            if abs(v) > FLT_EPSILON:
                problems.append(f"Velocity of last trajectory point of joint {name} is not zero: {v:.15f} "
                                "(allow_nonzero_velocity_at_trajectory_end is false)")
                break
    if msg.header.stamp.sec != 0 or msg.header.stamp.nanosec != 0:
        # JTC drops a stamped trajectory that ends before its clock's now; only a zero stamp is always safe.
        problems.append("header.stamp is not zero: JTC rejects it if stamp + duration is already in the past")
    if _points_acceptable(msg.points, len(names), config):
        return problems  # what the per-point rules below would find: nothing
    n = len(names)
    previous = 0.0
    for i, p in enumerate(msg.points):
        t = _seconds(p.time_from_start)
        if i > 0 and t <= previous:
            problems.append(f"Time between points {i - 1} and {i} is not strictly increasing")
        previous = t
        fields = {"positions": p.positions, "velocities": p.velocities, "accelerations": p.accelerations}
        if config.allow_integration_in_goal_trajectories:
            if not any(len(v) for v in fields.values()):
                problems.append("The given trajectory has no position, velocity, or acceleration points")
            required = {f: False for f in fields}
        else:
            required = {"positions": True, "velocities": False, "accelerations": False}
        for field, values in fields.items():
            if (required[field] or len(values)) and len(values) != n:
                problems.append(f"Mismatch between joint_names size ({n}) and {field} ({len(values)}) at point #{i}")
        if not config.has_effort_command_interface and len(p.effort):
            problems.append("Trajectories with effort fields are only supported for controllers using the "
                            f"'effort' command interface (point #{i})")
        elif len(p.effort) and len(p.effort) != n:
            problems.append(f"effort has {len(p.effort)} values for {n} joints at point #{i}")
        for field, values in {**fields, "effort": p.effort}.items():
            if not all(math.isfinite(x) for x in values):
                problems.append(f"point #{i}: {field} not finite")
        if len(problems) > 20:
            break
    return problems
