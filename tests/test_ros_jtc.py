"""trajectory_problems() against trajectories joint_trajectory_controller (Jazzy) would reject, per rule."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

pytest.importorskip("rclpy")
from builtin_interfaces.msg import Duration  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from biped_planner.ros.jtc import JtcConfig, command_interface_problem, trajectory_problems  # noqa: E402

JOINTS = ("left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle")
OURS = JtcConfig(JOINTS, ("position", "effort"), allow_nonzero_velocity_at_trajectory_end=True)


def traj(n: int = 3, end_velocity: float = 0.0, effort: bool = True, names=JOINTS, dt_ns: int = 10_000_000):
    msg = JointTrajectory(joint_names=list(names))
    for i in range(n):
        v = end_velocity if i == n - 1 else 0.3
        msg.points.append(JointTrajectoryPoint(
            positions=[0.1 * i] * len(names), velocities=[v] * len(names), accelerations=[0.0] * len(names),
            effort=[1.0] * len(names) if effort else [], time_from_start=Duration(nanosec=i * dt_ns)))
    return msg


def test_a_valid_trajectory_is_accepted():
    assert trajectory_problems(traj(end_velocity=0.5), OURS) == []
    assert trajectory_problems(traj(effort=False), JtcConfig(JOINTS)) == []  # stock JTC, position, ends at rest


@pytest.mark.parametrize(("msg", "config", "expected"), [
    (traj(end_velocity=0.5, effort=False), JtcConfig(JOINTS), "Velocity of last trajectory point"),
    (traj(end_velocity=1e-6, effort=False), JtcConfig(JOINTS), "Velocity of last trajectory point"),  # > FLT_EPSILON
    (traj(), JtcConfig(JOINTS, ("position", "velocity")), "effort fields are only supported"),
    (traj(names=JOINTS[:5]), OURS, "don't match the controller joints"),
    (traj(names=(*JOINTS[:5], "tail")), OURS, "Incoming joint tail doesn't match"),
    (traj(n=0), OURS, "Empty trajectory"),
    (traj(dt_ns=0), OURS, "not strictly increasing"),
])
def test_what_jtc_rejects_is_reported(msg, config, expected):
    problems = trajectory_problems(msg, config)
    assert any(expected in p for p in problems), problems


def test_field_sizes_stamp_and_non_finite_values():
    msg = traj()
    msg.points[1].velocities = [0.0] * 5
    assert any("velocities (5) at point #1" in p for p in trajectory_problems(msg, OURS))
    msg = traj()
    msg.points[1].velocities = []  # empty velocities are allowed ...
    assert trajectory_problems(msg, OURS) == []
    msg.points[1].positions = []  # ... positions are not (without integration)
    assert any("positions (0)" in p for p in trajectory_problems(msg, OURS))
    assert trajectory_problems(msg, JtcConfig(JOINTS, ("position", "effort"), True,
                                              allow_integration_in_goal_trajectories=True)) == []
    msg = traj()
    msg.header.stamp.sec = 5
    assert any("header.stamp" in p for p in trajectory_problems(msg, OURS))
    msg = traj()
    msg.points[0].effort = [math.nan] * 6
    assert any("effort not finite" in p for p in trajectory_problems(msg, OURS))


@pytest.mark.parametrize(("interfaces", "valid"), [
    (("position",), True), (("position", "velocity"), True), (("position", "velocity", "acceleration"), True),
    (("effort",), True), (("position", "effort"), True), (("velocity",), True),
    (("velocity", "effort"), False), (("acceleration",), False), (("position", "velocity", "effort"), False),
    (("position", "position"), False), ((), False), (("torque",), False),
])
def test_command_interface_combinations(interfaces, valid):
    assert (command_interface_problem(interfaces) == "") == valid


@pytest.mark.parametrize("name", ["jtc_position.yaml", "jtc_position_velocity.yaml", "jtc_effort.yaml"])
def test_documented_controller_yamls_accept_the_node_trajectory(name):
    from pathlib import Path

    import yaml

    d = yaml.safe_load((Path(__file__).parents[1] / "docs" / "controllers" / name).read_text())
    p = d["biped_trajectory_controller"]["ros__parameters"]
    interfaces = tuple(p["command_interfaces"])
    assert command_interface_problem(interfaces) == "" and tuple(p["joints"]) == JOINTS
    config = JtcConfig(tuple(p["joints"]), interfaces, p["allow_nonzero_velocity_at_trajectory_end"])
    # JTC's default end rule: a walk (ends at rest) is accepted as the node sends it with the parameters the
    # YAML's header names (efforts only with an effort interface) ...
    assert config.allow_nonzero_velocity_at_trajectory_end is False
    assert trajectory_problems(traj(end_velocity=0.0, effort="effort" in interfaces), config) == []
    with_efforts = trajectory_problems(traj(end_velocity=0.0, effort=True), config)
    assert (with_efforts == []) == ("effort" in interfaces)
    # ... a periodic ~/plan_gait trajectory (ends moving) only with the override the YAML's comment names.
    moving = traj(end_velocity=0.4, effort="effort" in interfaces)
    assert any("Velocity of last trajectory point" in m for m in trajectory_problems(moving, config))
    assert trajectory_problems(moving, replace(config, allow_nonzero_velocity_at_trajectory_end=True)) == []
