"""PyBullet plant: the second physics engine of the closed-loop study (issue 36), with its own contact model.

The robot is the project's URDF (core.urdf.make_urdf, what the node publishes as robot_description) with two
things added, as a new user would add them: a planar root (a fixed world link, prismatic x, prismatic z and a
continuous pitch joint about +y to base_link, so q = base x, z, pitch as in MuJoCo's model) and collision shapes (the
URDF has visuals only): each foot a box the size of its sole (heel and toe corners at the sole, where the plan's point
contacts are), the torso, femurs and tibias capsules as MuJoCo's, colliding with the floor only (PyBullet does not
collide links of one body without URDF_USE_SELF_COLLISION). Contact is PyBullet's own: rigid constraints solved by
its sequential-impulse solver (default ERP, split impulse, 50 iterations), Coulomb friction with two friction
directions, mu from planner.yaml on the feet (the floor 1: Bullet multiplies the two bodies' coefficients); no
soft-contact stiffness is set. Link damping is set to 0 (PyBullet's default 0.04) and the joints' default velocity
motors are switched off.

The servo is the same joint PD + feed-forward law as MuJoCo's actuators, tau = clip(ctrl - kp q - kd qd) with
ctrl = effort_ff + kp q_ref + kd qd_ref and the same limits, applied as joint torques. MuJoCo integrates the PD's
damping implicitly (implicitfast); here it is explicit, so PyBullet steps at timestep_s / SUBSTEPS (0.1 ms for the
0.5 ms control step: an explicit Kd of 2 sqrt(0.1 x 1600) on the 0.0034 kg m^2 foot needs a step below 0.27 ms),
the PD recomputed at every sub-step, the command held over the control step.
"""

from __future__ import annotations

import math
import os
import re
import tempfile

import numpy as np

from ..core.config import RobotParams, load_planner, load_robot
from ..core.urdf import DEFAULT_JOINT_NAMES, make_urdf
from .mjcf import BASE_JOINTS, LEGS

SUBSTEPS = 5  # PyBullet steps per control step (timestep_s)
FLOOR_FRICTION = 1.0  # Bullet's combined friction is the product of the two bodies': the feet carry mu
TINY_MASS_KG = 1e-5  # the planar root's two slider links (and the empty base_link): massless in MuJoCo's model


def _inertial(mass: float, inertia: float) -> str:
    return (f'<inertial><origin xyz="0 0 0"/><mass value="{mass:.6g}"/><inertia ixx="{inertia:.6g}" ixy="0" '
            f'ixz="0" iyy="{inertia:.6g}" iyz="0" izz="{inertia:.6g}"/></inertial>')


def _capsule(z0: float, z1: float, radius: float) -> str:
    """A capsule along z from z0 to z1 (hemispheres beyond, as MuJoCo's fromto capsule)."""
    return (f'<collision><origin xyz="0 0 {(z0 + z1) / 2:.6g}"/><geometry><capsule radius="{radius:.6g}" '
            f'length="{abs(z1 - z0):.6g}"/></geometry></collision>')


def bullet_urdf(robot: RobotParams, joint_names: tuple[str, ...] = DEFAULT_JOINT_NAMES) -> str:
    """The project's URDF with a planar root and collision shapes (module docstring)."""
    text = make_urdf(robot, joint_names)
    f, tib, fem, tor = robot.foot, robot.tibia, robot.femur, robot.torso
    heel_x = -f.heel_to_ankle_m
    root = (f'<link name="planar_world">{_inertial(TINY_MASS_KG, TINY_MASS_KG)}</link>'
            f'<joint name="{BASE_JOINTS[0]}" type="prismatic"><parent link="planar_world"/><child link="planar_x"/>'
            '<axis xyz="1 0 0"/><limit lower="-1000" upper="1000" effort="0" velocity="1000"/></joint>'
            f'<link name="planar_x">{_inertial(TINY_MASS_KG, TINY_MASS_KG)}</link>'
            f'<joint name="{BASE_JOINTS[1]}" type="prismatic"><parent link="planar_x"/><child link="planar_z"/>'
            '<axis xyz="0 0 1"/><limit lower="-1000" upper="1000" effort="0" velocity="1000"/></joint>'
            f'<link name="planar_z">{_inertial(TINY_MASS_KG, TINY_MASS_KG)}</link>'
            f'<joint name="{BASE_JOINTS[2]}" type="continuous"><parent link="planar_z"/><child link="base_link"/>'
            '<axis xyz="0 1 0"/></joint>'
            f'<link name="base_link">{_inertial(TINY_MASS_KG, TINY_MASS_KG)}</link>')
    text, n = re.subn(r'<link name="base_link"/>', root, text)
    if n != 1:
        raise ValueError("the URDF has no empty base_link to put the planar root under")
    shapes = {"torso": _capsule(0.03, tor.length_m, 0.03)}
    for leg in LEGS:
        shapes[f"{leg}_femur"] = _capsule(0.0, -fem.length_m, 0.02)
        shapes[f"{leg}_tibia"] = _capsule(0.0, -tib.length_m, 0.018)
        sole = f'{heel_x + f.length_m / 2:.6g} 0 {-f.ankle_height_m / 2:.6g}'
        box = f'{f.length_m:.6g} 0.06 {f.ankle_height_m:.6g}'
        shapes[f"{leg}_foot"] = f'<collision><origin xyz="{sole}"/><geometry><box size="{box}"/></geometry></collision>'
    for link, shape in shapes.items():
        text, n = re.subn(rf'(<link name="{link}">.*?)(</link>)', lambda m, s=shape: m.group(1) + s + m.group(2),
                          text, count=1, flags=re.S)
        if n != 1:
            raise ValueError(f"the URDF has no link {link}")
    return text


class BulletPlant:
    """The PyBullet world of one configuration (DIRECT, no GUI), with the interface of runner.Plant the runners
    use: qpos / qvel (base x, z, pitch, the six joints), set_state, set_base_velocity, base_velocity_holding, step,
    applied_torque, contact_forces, body_contact, foot_points, stick_points, foot_pitch, set_push."""

    engine = "pybullet"

    def __init__(self, config, robot: RobotParams | None = None) -> None:
        import pybullet as pb

        self.pb = pb
        self.robot = robot or load_robot()
        self.config = config
        self.mu = config.friction_coefficient or load_planner().friction_coefficient
        self.kp, self.kd = config.kp_n_m_rad, config.kd
        self.effort = self.robot.joint_limits.effort_n_m
        self.dt = config.timestep_s / SUBSTEPS
        self.cid = pb.connect(pb.DIRECT)
        c = self.cid
        pb.setGravity(0, 0, -self.robot.gravity_m_s2, physicsClientId=c)
        pb.setTimeStep(self.dt, physicsClientId=c)
        plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        self.floor = pb.createMultiBody(0, plane, physicsClientId=c)
        pb.changeDynamics(self.floor, -1, lateralFriction=FLOOR_FRICTION, physicsClientId=c)
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="biped_bullet_")
        try:
            with os.fdopen(fd, "w") as fh:
                fh.write(bullet_urdf(self.robot))
            self.body = pb.loadURDF(path, [0, 0, 0], useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE,
                                    physicsClientId=c)
        finally:
            os.unlink(path)
        names = {pb.getJointInfo(self.body, i, physicsClientId=c)[1].decode(): i
                 for i in range(pb.getNumJoints(self.body, physicsClientId=c))}
        links = {pb.getJointInfo(self.body, i, physicsClientId=c)[12].decode(): i
                 for i in range(pb.getNumJoints(self.body, physicsClientId=c))}
        self.joints = [names[n] for n in BASE_JOINTS + DEFAULT_JOINT_NAMES]
        self.feet = [links[f"{leg}_foot"] for leg in LEGS]
        self.torso = links["torso"]
        self._links = links
        for i in range(-1, pb.getNumJoints(self.body, physicsClientId=c)):
            pb.changeDynamics(self.body, i, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                              physicsClientId=c)
        for i in self.feet:
            pb.changeDynamics(self.body, i, lateralFriction=self.mu, physicsClientId=c)
        if config.torso_mass_scale != 1.0:
            tor = self.robot.torso
            s = config.torso_mass_scale
            pb.changeDynamics(self.body, self.torso, mass=tor.mass_kg * s,
                              localInertiaDiagonal=[tor.inertia_kg_m2 * s] * 3, physicsClientId=c)
        pb.setJointMotorControlArray(self.body, self.joints, pb.VELOCITY_CONTROL, forces=[0.0] * 9,
                                     physicsClientId=c)
        f = self.robot.foot
        self._foot_local = [(-f.heel_to_ankle_m, 0.0, -f.ankle_height_m),
                            (f.length_m - f.heel_to_ankle_m, 0.0, -f.ankle_height_m)]
        self._push = np.zeros(3)
        self._torque = np.zeros(6)
        self._force = np.zeros((2, 2))
        self._cop = math.nan
        self._body_contact = False
        self.qpos, self.qvel = np.zeros(9), np.zeros(9)

    def __del__(self) -> None:
        try:
            self.pb.disconnect(physicsClientId=self.cid)
        except Exception:  # interpreter shutdown, or already disconnected
            pass

    def total_mass(self) -> float:
        pb = self.pb
        return sum(pb.getDynamicsInfo(self.body, i, physicsClientId=self.cid)[0]
                   for i in range(-1, pb.getNumJoints(self.body, physicsClientId=self.cid)))

    def _read(self) -> None:
        states = self.pb.getJointStates(self.body, self.joints, physicsClientId=self.cid)
        self.qpos = np.array([s[0] for s in states])
        self.qvel = np.array([s[1] for s in states])

    def set_state(self, hip_xz: np.ndarray, torso_pitch: float, joints: np.ndarray,
                  base_velocity: np.ndarray | None, joint_velocities: np.ndarray) -> None:
        q = np.concatenate([hip_xz, [torso_pitch], joints])
        v = np.concatenate([np.zeros(3) if base_velocity is None else base_velocity, joint_velocities])
        for j, qi, vi in zip(self.joints, q, v):
            self.pb.resetJointState(self.body, j, float(qi), float(vi), physicsClientId=self.cid)
        self._read()

    def set_base_velocity(self, v: np.ndarray) -> None:
        for j, qi, vi in zip(self.joints[:3], self.qpos[:3], v):
            self.pb.resetJointState(self.body, j, float(qi), float(vi), physicsClientId=self.cid)
        self._read()

    def _heel_and_pitch(self, q: np.ndarray, leg: int) -> np.ndarray:
        """Planar kinematics of the URDF: heel (x, z) and foot pitch from base x, z, pitch and the leg's joints."""
        r = self.robot
        h, k, a = q[3 + 3 * leg: 6 + 3 * leg]

        def rot(theta: float, x: float, z: float) -> np.ndarray:  # about +y: +x turns towards -z
            return np.array([x * math.cos(theta) + z * math.sin(theta), -x * math.sin(theta) + z * math.cos(theta)])

        th = q[2] + h
        p = q[:2] + rot(th, 0.0, -r.femur.length_m)
        th += k
        p = p + rot(th, 0.0, -r.tibia.length_m)
        th += a
        p = p + rot(th, -r.foot.heel_to_ankle_m, -r.foot.ankle_height_m)
        return np.array([p[0], p[1], th])

    def base_velocity_holding(self, leg: str) -> np.ndarray:
        """Base (x, z, pitch) rates that keep `leg`'s foot at rest given the joint rates (heel and angle)."""
        i = LEGS.index(leg)
        jac = np.zeros((3, 9))
        for c in range(9):
            e = np.zeros(9)
            e[c] = 1e-6
            jac[:, c] = (self._heel_and_pitch(self.qpos + e, i) - self._heel_and_pitch(self.qpos - e, i)) / 2e-6
        return np.linalg.solve(jac[:, :3], -jac[:, 3:] @ self.qvel[3:])

    def set_push(self, force_x: float) -> None:
        """A horizontal force on the torso at its centre of mass over the next step(s) (N)."""
        self._push = np.array([force_x, 0.0, 0.0])

    def set_cone(self, cone: str) -> None:
        """PyBullet has one friction model (two friction directions, each bounded by mu times the normal force)."""
        if cone != "pyramidal":
            raise ValueError(f"the {cone} friction cone is MuJoCo's; PyBullet has its own friction model only")

    def step(self, ctrl: np.ndarray) -> None:
        """One control step: SUBSTEPS PyBullet steps, the PD recomputed at each; contacts averaged over them."""
        pb, c = self.pb, self.cid
        fx, fz, moment, normal, body, torque = [0.0, 0.0], [0.0, 0.0], 0.0, 0.0, False, np.zeros(6)
        left, right = self.feet
        for _ in range(SUBSTEPS):
            tau = np.clip(ctrl - self.kp * self.qpos[3:] - self.kd * self.qvel[3:], -self.effort, self.effort)
            pb.setJointMotorControlArray(self.body, self.joints[3:], pb.TORQUE_CONTROL, forces=tau.tolist(),
                                         physicsClientId=c)
            if self._push[0]:
                com = pb.getLinkState(self.body, self.torso, computeForwardKinematics=True, physicsClientId=c)[0]
                pb.applyExternalForce(self.body, self.torso, self._push.tolist(), com, pb.WORLD_FRAME,
                                      physicsClientId=c)
            pb.stepSimulation(physicsClientId=c)
            torque += tau
            for pt in pb.getContactPoints(self.body, self.floor, physicsClientId=c):
                i = 0 if pt[3] == left else 1 if pt[3] == right else -1
                if i < 0:
                    body = True
                    continue
                # force of the floor (B) on the foot (A): normal along contactNormalOnB, then the two frictions
                n, d1, d2 = pt[7], pt[11], pt[13]
                wx = pt[9] * n[0] + pt[10] * d1[0] + pt[12] * d2[0]
                wz = pt[9] * n[2] + pt[10] * d1[2] + pt[12] * d2[2]
                fx[i] += wx
                fz[i] += wz
                moment += wz * pt[6][0]
                normal += wz
            self._read()
        self._force = np.array([fx, fz]).T / SUBSTEPS
        self._cop = moment / normal if normal > 1e-6 else math.nan
        self._body_contact = body
        self._torque = torque / SUBSTEPS

    def applied_torque(self) -> np.ndarray:
        return self._torque.copy()

    def contact_forces(self) -> tuple[np.ndarray, float, bool]:
        """Of the last step: per foot [fx, fz] (ground on foot, mean over the sub-steps), CoP x, a link touching."""
        return self._force.copy(), self._cop, self._body_contact

    def body_contact(self) -> bool:
        return self._body_contact

    def _world(self, link: int, local) -> np.ndarray:
        pb = self.pb
        s = pb.getLinkState(self.body, link, computeForwardKinematics=True, physicsClientId=self.cid)
        return np.array(pb.multiplyTransforms(s[4], s[5], local, (0, 0, 0, 1))[0])

    def foot_points(self) -> np.ndarray:
        """(2, 2, 2): [left, right] x [heel, toe] x [x, z] (m), from PyBullet's link frames."""
        return np.array([[self._world(link, p)[[0, 2]] for p in self._foot_local] for link in self.feet])

    def stick_points(self) -> np.ndarray:
        """(11, 2) x, z of runner.STICK_POINTS."""
        links = self._links
        top = self._world(links["torso"], (0.0, 0.0, self.robot.torso.length_m))[[0, 2]]
        hip = self.qpos[:2].copy()
        pts = [top, hip]
        feet = self.foot_points()
        for i, leg in enumerate(LEGS):
            pts += [self._world(links[f"{leg}_tibia"], (0, 0, 0))[[0, 2]],
                    self._world(links[f"{leg}_foot"], (0, 0, 0))[[0, 2]], feet[i, 0], feet[i, 1]]
        pts.append(hip)
        return np.array(pts)

    def foot_pitch(self) -> np.ndarray:
        q = self.qpos
        return np.array([q[2] + q[3:6].sum(), q[2] + q[6:9].sum()])
