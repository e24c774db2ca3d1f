"""URDF of the biped generated from robot.yaml (display in RViz / Foxglove via robot_state_publisher).

Tree: base_link (pelvis, at the hips) -> torso (fixed); per leg: <leg>_hip -> femur, <leg>_knee -> tibia,
<leg>_ankle -> foot. All joints revolute about +y (x forward, z up): positive = hip extension, knee
flexion, ankle plantarflexion; all zero = standing straight with flat feet (the planner's convention).
The model is planar; the legs are drawn 0.1 m apart in y.
"""

from __future__ import annotations

from .config import RobotParams

DEFAULT_JOINT_NAMES = ("left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle")
LEG_OFFSET_Y_M = 0.1


def _inertial(mass: float, inertia: float, com_z: float, com_x: float = 0.0) -> str:
    return (f'<inertial><origin xyz="{com_x:.6g} 0 {com_z:.6g}"/><mass value="{mass:.6g}"/>'
            f'<inertia ixx="{inertia:.6g}" ixy="0" ixz="0" iyy="{inertia:.6g}" iyz="0" izz="{inertia:.6g}"/>'
            f'</inertial>')


def _cylinder(length: float, radius: float = 0.02) -> str:
    return (f'<visual><origin xyz="0 0 {-length / 2:.6g}"/><geometry><cylinder length="{length:.6g}" '
            f'radius="{radius}"/></geometry></visual>')


def make_urdf(robot: RobotParams, joint_names: tuple[str, ...] = DEFAULT_JOINT_NAMES,
              name: str = "biped_planner_7link") -> str:
    """URDF text; joint_names = left hip, knee, ankle, right hip, knee, ankle."""
    if len(joint_names) != 6:
        raise ValueError("joint_names must name six joints")
    lim = robot.joint_limits
    f, tib, fem, tor = robot.foot, robot.tibia, robot.femur, robot.torso
    parts = [f'<?xml version="1.0"?>\n<robot name="{name}">',
             '<link name="base_link"/>',
             f'<link name="torso">{_inertial(tor.mass_kg, tor.inertia_kg_m2, tor.length_m / 2)}'
             f'<visual><origin xyz="0 0 {tor.length_m / 2:.6g}"/><geometry><box size="0.06 0.16 '
             f'{tor.length_m:.6g}"/></geometry></visual></link>',
             '<joint name="torso_fixed" type="fixed"><parent link="base_link"/><child link="torso"/></joint>']
    for leg_index, leg in enumerate(("left", "right")):
        hip, knee, ankle = joint_names[3 * leg_index: 3 * leg_index + 3]
        y = LEG_OFFSET_Y_M / 2 * (1 if leg == "left" else -1)
        heel_x = -f.heel_to_ankle_m
        parts += [
            f'<link name="{leg}_femur">{_inertial(fem.mass_kg, fem.inertia_kg_m2, -fem.length_m / 2)}'
            f'{_cylinder(fem.length_m)}</link>',
            f'<link name="{leg}_tibia">{_inertial(tib.mass_kg, tib.inertia_kg_m2, -tib.length_m / 2)}'
            f'{_cylinder(tib.length_m, 0.018)}</link>',
            f'<link name="{leg}_foot">'
            f'{_inertial(f.mass_kg, f.inertia_kg_m2, -f.ankle_height_m, heel_x + f.length_m / 2)}'
            f'<visual><origin xyz="{heel_x + f.length_m / 2:.6g} 0 {-f.ankle_height_m / 2:.6g}"/><geometry>'
            f'<box size="{f.length_m:.6g} 0.06 {f.ankle_height_m:.6g}"/></geometry></visual></link>',
        ]
        for joint, parent, child, z, kind in (
            (hip, "base_link", f"{leg}_femur", 0.0, "hip"),
            (knee, f"{leg}_femur", f"{leg}_tibia", -fem.length_m, "knee"),
            (ankle, f"{leg}_tibia", f"{leg}_foot", -tib.length_m, "ankle"),
        ):
            lo, hi = lim.for_joint(kind)
            y_off = y if kind == "hip" else 0.0
            parts.append(
                f'<joint name="{joint}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
                f'<origin xyz="0 {y_off:.6g} {z:.6g}"/><axis xyz="0 1 0"/>'
                f'<limit lower="{lo:.6g}" upper="{hi:.6g}" effort="{lim.effort_n_m:.6g}" '
                f'velocity="{lim.velocity_rad_s:.6g}"/></joint>')
    parts.append("</robot>\n")
    return "\n".join(parts)
