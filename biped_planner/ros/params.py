"""The node's ROS parameters: one table with defaults, descriptions and ranges, checked whenever one is set.

Every value is validated at set time (command line, YAML, `ros2 param set`), not at the next plan: choices,
non-empty frame, a bag folder that can be written, JTC's command-interface combinations. An integer given
for a floating-point parameter is accepted and converted (rclpy would refuse it as a wrong type).
"""

from __future__ import annotations

import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..core.config import PlannerParams
from ..core.request import PROFILES
from ..core.urdf import DEFAULT_JOINT_NAMES
from .jtc import command_interface_problem

ALL_PROFILES = "all"  # warm_up_profiles: the default profile, then the library's others
MAX_SAMPLE_RATE_HZ = 1000.0
MAX_STEPS = 50
LEGS = ("left", "right")
FRAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_/.-]*$")


@dataclass(frozen=True)
class Spec:
    """One parameter: default, description, optional numeric range / choices, read-only flag."""

    name: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False

    def descriptor(self) -> ParameterDescriptor:
        """The ParameterDescriptor rclpy enforces (type from the default, range, read-only)."""
        text = self.description + (f" (one of: {', '.join(self.choices)})" if self.choices else "")
        d = ParameterDescriptor(description=text, read_only=self.read_only)
        if isinstance(self.default, float) and self.lo is not None:
            d.floating_point_range = [FloatingPointRange(from_value=float(self.lo), to_value=float(self.hi), step=0.0)]
        elif isinstance(self.default, int) and not isinstance(self.default, bool) and self.lo is not None:
            d.integer_range = [IntegerRange(from_value=int(self.lo), to_value=int(self.hi), step=1)]
        return d


# Declared first, on its own: the table's defaults (weight, clearance, solver limits, ...) come from that file.
PLANNER_YAML = Spec("planner_yaml", "", "planner.yaml to load instead of the packaged one (read at start-up)",
                    read_only=True)


def specs(defaults: PlannerParams) -> list[Spec]:
    """Every parameter of biped_planner_node but planner_yaml (PLANNER_YAML, declared before the table). The
    parameters file config/biped_planner.params.yaml lists them all with these defaults (tests/test_launch.py)."""
    return [
        Spec("joint_names", list(DEFAULT_JOINT_NAMES),
             "trajectory joint names: left hip, knee, ankle, right hip, knee, ankle", read_only=True),
        Spec("first_support_leg", "left", "SSP support leg of the first step; legs alternate", choices=LEGS),
        Spec("frame_id", "world", "frame of the ZMP, markers and base pose (origin at the first support heel)"),
        Spec("sample_rate_hz", 100.0, "trajectory / JointState sample rate (Hz); >= 10 samples per step",
             1.0, MAX_SAMPLE_RATE_HZ),
        Spec("walk_sample_rate_hz", float(defaults.walk.sample_rate_hz),
             "a walk's trajectory / JointState sample rate (Hz; planner.yaml walk.sample_rate_hz)", 1.0,
             MAX_SAMPLE_RATE_HZ),
        Spec("num_steps", 1, "steps emitted per plan (legs swap each step)", 1, MAX_STEPS),
        Spec("weight", float(defaults.weight), "default w of eq. 32", 0.0, 1.0),
        Spec("clearance_height_m", float(defaults.clearance_height_m), "default swing clearance h of eq. 26 (m)",
             *defaults.reachable_clearance_height_m),
        Spec("profile", defaults.default_profile, "default constraint profile of a request", choices=PROFILES),
        Spec("max_solve_time_s", float(defaults.solver.max_wall_time_s),
             "IPOPT wall-time limit per solve (s), read at start-up", 0.001, 3600.0, read_only=True),
        Spec("max_iterations", int(defaults.solver.max_iter), "IPOPT iteration limit per solve, read at start-up",
             1, 100000, read_only=True),
        Spec("intervals_per_phase", int(defaults.intervals_per_phase),
             "Hermite-Simpson intervals per phase of the first mesh, read at start-up", 2, 200, read_only=True),
        Spec("mesh_refinement_rounds", -1, "mesh-refinement rounds after the first mesh (-1: planner.yaml), "
             "read at start-up", -1, 20, read_only=True),
        Spec("record_bags", True, "record every plan as a bag"),
        Spec("bag_dir", "bags", "folder the bags land in (must be writable)"),
        Spec("warm_up", True, "build both gaits' NLPs at start-up, in the background", read_only=True),
        Spec("warm_up_profiles", ALL_PROFILES, "profiles the warm-up builds NLPs for and whose library entries it "
             f"restores: '{ALL_PROFILES}' (the default profile first, then the library's others) or a "
             "comma-separated list; a request in another profile builds its NLPs when it comes (about 20 s)",
             read_only=True),
        Spec("library_dir", "default", "gait library loaded at start-up: a request on its grid is answered from it "
             "(verified by the node's gate once, no solve), any other starts from the nearest entry; "
             "'default': the shipped one, 'none': none",
             read_only=True),
        Spec("library_predictor", True, "start a request near a library entry from the entry's predicted optimum "
             "(its stored sensitivities x the parameter change): the answer when it passes the gate, else IPOPT's "
             "warm start; false: the plain nearest-entry start"),
        Spec("trajectory_velocities", True, "put joint velocities into the trajectory points"),
        Spec("trajectory_accelerations", True, "put joint accelerations into the trajectory points"),
        Spec("trajectory_efforts", True, "put the feed-forward torques into the trajectory points "
             "(JTC accepts efforts only with an 'effort' command interface)"),
        Spec("controller_command_interfaces", ["position", "effort"],
             "command_interfaces of the joint_trajectory_controller the trajectory is checked against"),
        Spec("controller_topic", "", "also send every plan to this JointTrajectory topic (volatile, like JTC's "
             "~/joint_trajectory) and re-send the last plan whenever a subscriber matches; empty: off"),
        Spec("preview", False, "play the last plan's /joint_states and base pose in a loop at real time"),
        Spec("unique_name_check_s", 1.0, "at start-up, look this long for a node of the same name; refuse to "
             "start if one exists (0: no check)", 0.0, 30.0, read_only=True),
        # Re-planning from a measured state (PlanWalk use_measured_state; docs/closed_loop.md).
        Spec("measured_joint_states_topic", "/joint_states", "sensor_msgs/JointState topic of the measured joints "
             "(best effort, depth 1; read at start-up)", read_only=True),
        Spec("measured_odometry_topic", "odom", "nav_msgs/Odometry topic of the measured base: x, z, pitch and "
             "their rates in the world frame (best effort, depth 1; read at start-up)", read_only=True),
        Spec("measured_state_max_age_s", 0.1, "a measured state older than this when the goal arrives is refused "
             "(INVALID_REQUEST)", 0.001, 60.0),
    ]


def warm_up_profile_list(setting: str, all_profiles: tuple[str, ...]) -> tuple[str, ...]:
    """The profiles of a warm_up_profiles setting: all_profiles for 'all', else the comma-separated names."""
    if setting.strip() == ALL_PROFILES:
        return all_profiles
    return tuple(p.strip() for p in setting.split(",") if p.strip())


def writable_dir_problem(path: str) -> str:
    """'' if `path` is (or can be created as) a writable folder, else the reason."""
    if not path.strip():
        return "must not be empty"
    p = Path(path).expanduser().absolute()
    probe = p
    while not probe.exists():
        if probe.parent == probe:
            return f"{p}: no existing parent folder"
        probe = probe.parent
    if not probe.is_dir():
        return f"{p}: {probe} is not a folder"
    try:  # really try: os.access says yes to root on read-only mounts and /proc
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as exc:
        return f"{p}: cannot write in {probe} ({exc.strerror or exc})"
    return ""


class ParameterTable:
    """Declares the table on a node and validates (and int -> float converts) every later set."""

    def __init__(self, node: Node, defaults: PlannerParams) -> None:
        self.node = node
        self.specs = {s.name: s for s in specs(defaults)}
        node.add_pre_set_parameters_callback(self._convert)
        node.add_on_set_parameters_callback(self._validate)
        overrides = getattr(node, "_parameter_overrides", {})  # rclpy keeps command-line / YAML overrides here
        for name, spec in self.specs.items():
            given = overrides.get(name)
            if isinstance(spec.default, float) and given is not None and given.type_ == Parameter.Type.INTEGER:
                overrides[name] = Parameter(name, value=float(overrides[name].value))
        for spec in self.specs.values():
            node.declare_parameter(spec.name, spec.default, spec.descriptor())

    def value(self, name: str) -> Any:
        """The current value of a declared parameter."""
        return self.node.get_parameter(name).value

    def _convert(self, parameters: list[Parameter]) -> list[Parameter]:
        return [Parameter(p.name, value=float(p.value))
                if p.type_ == Parameter.Type.INTEGER and p.name in self.specs
                and isinstance(self.specs[p.name].default, float) else p for p in parameters]

    def _validate(self, parameters: list[Parameter]) -> SetParametersResult:
        new = {p.name: p.value for p in parameters}
        for name, value in new.items():
            problem = self._problem(name, value, new)
            if problem:
                return SetParametersResult(successful=False, reason=f"{name}: {problem}")
        return SetParametersResult(successful=True)

    def _current(self, name: str, new: dict[str, Any]) -> Any:
        if name in new:
            return new[name]
        if self.node.has_parameter(name):
            return self.value(name)
        return self.specs[name].default

    def _problem(self, name: str, value: Any, new: dict[str, Any]) -> str:
        spec = self.specs.get(name)
        if spec is None:
            return ""
        if spec.choices and value not in spec.choices:
            return f"must be one of {spec.choices}, got {value!r}"
        if name == "frame_id" and not FRAME_RE.match(str(value)):
            return f"must be a non-empty frame name without spaces or a leading '/', got {value!r}"
        if name == "bag_dir":
            return writable_dir_problem(str(value))
        if name == "joint_names" and (len(value) != 6 or len(set(value)) != 6 or not all(value)):
            return "must be six distinct non-empty names"
        if name in ("controller_command_interfaces", "trajectory_efforts"):
            interfaces = list(self._current("controller_command_interfaces", new))
            problem = command_interface_problem(interfaces)
            if problem:
                return problem
            if self._current("trajectory_efforts", new) and "effort" not in interfaces:
                return ("trajectory_efforts is true but controller_command_interfaces has no 'effort': "
                        "joint_trajectory_controller rejects efforts without an effort command interface")
        if name == "warm_up_profiles":
            named = warm_up_profile_list(str(value), (ALL_PROFILES,))  # 'all' stays a name here, to be checked
            if not named or any(p not in (ALL_PROFILES, *PROFILES) for p in named) or (
                    ALL_PROFILES in named and len(named) > 1):
                return f"must be '{ALL_PROFILES}' or a comma-separated list of {PROFILES}, got {value!r}"
        if name == "controller_topic" and value and not re.match(r"^[~/A-Za-z_][A-Za-z0-9_/~]*$", str(value)):
            return f"not a valid topic name: {value!r}"
        return ""
