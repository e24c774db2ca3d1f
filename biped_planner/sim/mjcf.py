"""MuJoCo model (MJCF) of the planar biped, generated from robot.yaml (Table 1) with the URDF's kinematics.

Frames: MuJoCo x forward, z up, y to the left; the sagittal plane is x-z. The root body is the torso at
the hips with a planar root: slide x, slide z, hinge about +y (`base_pitch`, positive leans the torso
forward, as the base pose of the bags). A right-handed rotation about +y turns +x towards -z, so a
hinge angle is the NEGATIVE of the model's counter-clockwise angle: pitch = pi/2 - torso angle.
Joints as the URDF: zero = standing straight with flat feet, every joint about +y, positive = hip
extension, knee flexion, ankle plantarflexion. Contact: one small sphere centred on each heel and toe sole
corner, the floor plane lowered by the sphere radius: a corner touches the ground at z = 0 and its contact
point is the corner whatever the foot's angle, as the plan's point contacts (a sphere resting on the corner
would touch r (1 - cos angle) early and roll off the corner: 0.47 mm and 1.3 mm at a 40 degree heel strike).
Link capsules collide with the floor only, so a body touching the ground is detected as a fall; the legs
never collide with each other.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..core.config import RobotParams
from ..core.urdf import DEFAULT_JOINT_NAMES, LEG_OFFSET_Y_M

BASE_JOINTS = ("base_x", "base_z", "base_pitch")
LEGS = ("left", "right")
FOOT_POINTS = ("heel", "toe")
FLOOR_BIT, BODY_BIT = 1, 2  # contype / conaffinity bits: feet <-> floor (1), links -> floor (2)


@dataclass(frozen=True)
class ContactParams:
    """Foot-ground contact: sphere radius (m), MuJoCo solref (time constant s, damping ratio), friction."""

    friction_coefficient: float
    sphere_radius_m: float = 0.002
    solref: tuple[float, float] = (0.004, 1.0)


@dataclass(frozen=True)
class ServoGains:
    """Joint PD gains: tau = ctrl - kp q - kd qd, with ctrl = effort_ff + kp q_ref + kd qd_ref."""

    kp_n_m_rad: float
    kd_n_m_s_rad: float


def _inertial(mass: float, inertia: float, x: float, z: float) -> str:
    diagonal = f"{inertia:.6g} {inertia:.6g} {inertia:.6g}"  # planar: only Iyy acts
    return f'<inertial pos="{x:.6g} 0 {z:.6g}" mass="{mass:.6g}" diaginertia="{diagonal}"/>'


def _capsule(name: str, z0: float, z1: float, radius: float) -> str:
    return (f'<geom name="{name}" type="capsule" fromto="0 0 {z0:.6g} 0 0 {z1:.6g}" size="{radius}" '
            f'contype="{BODY_BIT}" conaffinity="0" rgba="0.6 0.6 0.7 1"/>')


def make_mjcf(robot: RobotParams, contact: ContactParams, gains: ServoGains, timestep_s: float = 0.0005,
              torso_mass_scale: float = 1.0, joint_names: tuple[str, ...] = DEFAULT_JOINT_NAMES) -> str:
    """MJCF text of the biped on a flat floor; torso_mass_scale scales the torso's mass and inertia."""
    f, tib, fem, tor = robot.foot, robot.tibia, robot.femur, robot.torso
    lim = robot.joint_limits
    r = contact.sphere_radius_m
    heel_x, toe_x, sole_z = -f.heel_to_ankle_m, f.length_m - f.heel_to_ankle_m, -f.ankle_height_m
    tc, damp = contact.solref
    mu = contact.friction_coefficient
    legs = []
    for index, leg in enumerate(LEGS):
        hip, knee, ankle = joint_names[3 * index: 3 * index + 3]
        y = LEG_OFFSET_Y_M / 2 * (1 if leg == "left" else -1)

        def joint(name: str, kind: str) -> str:
            lo, hi = lim.for_joint(kind)
            return f'<joint name="{name}" type="hinge" axis="0 1 0" range="{lo:.6g} {hi:.6g}"/>'

        spheres = "".join(
            f'<site name="{leg}_{p}" pos="{x:.6g} 0 {sole_z:.6g}" size="0.004"/>'
            f'<geom name="{leg}_{p}_contact" type="sphere" size="{r:.6g}" pos="{x:.6g} 0 {sole_z:.6g}" '
            f'contype="{FLOOR_BIT}" conaffinity="{FLOOR_BIT}" friction="{mu:.6g} 0.005 0.0001" '
            f'solref="{tc:.6g} {damp:.6g}" rgba="0.9 0.5 0.1 1"/>'
            for p, x in (("heel", heel_x), ("toe", toe_x)))
        legs.append(
            f'<body name="{leg}_femur" pos="0 {y:.6g} 0">{joint(hip, "hip")}'
            f'{_inertial(fem.mass_kg, fem.inertia_kg_m2, 0.0, -fem.length_m / 2)}'
            f'{_capsule(f"{leg}_femur_geom", 0.0, -fem.length_m, 0.02)}'
            f'<body name="{leg}_tibia" pos="0 0 {-fem.length_m:.6g}">{joint(knee, "knee")}'
            f'{_inertial(tib.mass_kg, tib.inertia_kg_m2, 0.0, -tib.length_m / 2)}'
            f'{_capsule(f"{leg}_tibia_geom", 0.0, -tib.length_m, 0.018)}'
            f'<body name="{leg}_foot" pos="0 0 {-tib.length_m:.6g}">{joint(ankle, "ankle")}'
            f'{_inertial(f.mass_kg, f.inertia_kg_m2, heel_x + f.length_m / 2, sole_z)}'
            f'<geom type="box" size="{f.length_m / 2:.6g} 0.03 {f.ankle_height_m / 2:.6g}" '
            f'pos="{heel_x + f.length_m / 2:.6g} 0 {sole_z / 2:.6g}" contype="0" conaffinity="0" '
            f'rgba="0.3 0.3 0.35 1"/>{spheres}</body></body></body>')
    actuators = "".join(
        f'<general name="{name}" joint="{name}" gaintype="fixed" gainprm="1" biastype="affine" '
        f'biasprm="0 {-gains.kp_n_m_rad:.9g} {-gains.kd_n_m_s_rad:.9g}" forcelimited="true" '
        f'forcerange="{-lim.effort_n_m:.6g} {lim.effort_n_m:.6g}"/>' for name in joint_names)
    return (
        '<mujoco model="biped_planner_7link">'
        '<compiler angle="radian" autolimits="true"/>'
        f'<option timestep="{timestep_s:.9g}" gravity="0 0 {-robot.gravity_m_s2:.6g}" integrator="implicitfast"/>'
        '<worldbody>'
        f'<geom name="floor" type="plane" size="0 0 1" pos="0 0 {-r:.6g}" contype="{FLOOR_BIT}" '
        f'conaffinity="{FLOOR_BIT | BODY_BIT}" friction="{mu:.6g} 0.005 0.0001" solref="{tc:.6g} {damp:.6g}"/>'
        '<body name="torso" pos="0 0 0">'
        '<joint name="base_x" type="slide" axis="1 0 0"/><joint name="base_z" type="slide" axis="0 0 1"/>'
        '<joint name="base_pitch" type="hinge" axis="0 1 0"/>'
        f'{_inertial(tor.mass_kg * torso_mass_scale, tor.inertia_kg_m2 * torso_mass_scale, 0.0, tor.length_m / 2)}'
        f'{_capsule("torso_geom", 0.03, tor.length_m, 0.03)}'
        f'<site name="torso_top" pos="0 0 {tor.length_m:.6g}" size="0.01"/>'
        f'{"".join(legs)}</body></worldbody>'
        f'<actuator>{actuators}</actuator></mujoco>')
