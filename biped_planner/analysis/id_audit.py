"""An inverse-dynamics audit of published samples that shares no equations with the planner: Pinocchio on the
project's URDF (core/urdf.py, what urdf/biped_planner.urdf holds), with a planar root (x, z, pitch) added, fed
only what a bag holds per sample (joint positions, rates, accelerations, efforts, the base pose, the ground
reaction at each heel and toe).

The base's rates and accelerations are not published: they follow from the points in contact (those with a
non-zero published force) staying where they are, J_c v = 0 and J_c a + Jdot_c v = 0, solved for the base's
three coordinates by least squares. Then RNEA(q, v, a) - sum J_p^T f_p gives the joint torques the motion and
forces need (compared with the published efforts) and, on the root, Newton's law for the whole robot (the base
rows must be zero). The ZMP of the motion (where the ground reaction that the motion needs has no moment) and
the centre of pressure of the published forces are compared with the published ZMP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.config import RobotParams, load_robot
from ..core.multistep import CONTACT_POINT_FORCE_NAMES, SteppedSamples
from ..core.urdf import make_urdf


@dataclass
class Audit:
    effort_error_n_m: np.ndarray  # (6, n) inverse dynamics - published effort
    peak_effort_n_m: np.ndarray  # (6,) each joint's largest |published effort|
    newton_residual: np.ndarray  # (3, n) base rows: N, N, N m (must be zero)
    zmp_motion_error_m: np.ndarray  # (n,) ZMP of the motion - published ZMP
    cop_error_m: np.ndarray  # (n,) centre of pressure of the published forces - published ZMP
    lowest_sole_m: np.ndarray  # (n,) the lowest heel or toe height (m)
    friction_ratio: np.ndarray  # (2, n) |fx| / fz per foot (left, right); NaN where the foot carries < 1.4 N

    def worst_effort_share(self, columns: np.ndarray | slice = slice(None)) -> float:
        """The largest |effort error| as a share of that joint's peak effort (over the given samples)."""
        return float(np.max(np.abs(self.effort_error_n_m[:, columns]) / self.peak_effort_n_m[:, None]))


def _model(robot: RobotParams):
    import pinocchio as pin

    root = pin.JointModelComposite()
    for joint in (pin.JointModelPX(), pin.JointModelPZ(), pin.JointModelRY()):
        root.addJoint(joint)
    model = pin.buildModelFromXML(make_urdf(robot), root)
    # Sole points in the foot link's frame (its origin is the ankle, robot.yaml's foot geometry).
    f = robot.foot
    sole = {"heel": (-f.heel_to_ankle_m, -f.ankle_height_m), "toe": (f.length_m - f.heel_to_ankle_m, -f.ankle_height_m)}
    frames = {}
    for side in ("left", "right"):
        foot = model.getFrameId(f"{side}_foot")
        parent = model.frames[foot].parentJoint
        for point, (x, z) in sole.items():
            placement = model.frames[foot].placement * pin.SE3(np.eye(3), np.array([x, 0.0, z]))
            frames[f"{side}_{point}"] = model.addFrame(
                pin.Frame(f"{side}_{point}", parent, foot, placement, pin.FrameType.OP_FRAME))
    return model, frames


def audit(samples: SteppedSamples, robot: RobotParams | None = None, friction_floor_n: float = 1.4) -> Audit:
    """The audit of every sample (see the module's docstring); robot: robot.yaml's by default."""
    import pinocchio as pin

    model, frames = _model(robot or load_robot())
    data = model.createData()
    names = list(samples.joint_names)
    # Pinocchio's joint order after the root.
    order = [names.index(model.names[j]) for j in range(2, model.njoints)]
    n = samples.t.size
    point_names = [f"{s}_{p}" for s in ("left", "right") for p in ("heel", "toe")]
    forces = {pt: samples.contact_point_forces[[CONTACT_POINT_FORCE_NAMES.index(f"{pt}_fx"),
                                                  CONTACT_POINT_FORCE_NAMES.index(f"{pt}_fz")]] for pt in point_names}
    effort_err = np.zeros((6, n))
    newton = np.zeros((3, n))
    zmp_err, cop_err, lowest = np.zeros(n), np.zeros(n), np.zeros(n)
    ratio = np.full((2, n), np.nan)
    frame = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    for i in range(n):
        q = np.concatenate([[samples.hip_position[0, i], samples.hip_position[1, i], samples.torso_pitch[i]],
                            samples.positions[order, i]])
        qd_j, qdd_j = samples.velocities[order, i], samples.accelerations[order, i]
        touching = [pt for pt in point_names if forces[pt][1, i] != 0.0]
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        jac = np.vstack([pin.getFrameJacobian(model, data, frames[pt], frame)[[0, 2], :] for pt in touching])
        v = np.concatenate([np.zeros(3), qd_j])
        v[:3] = -np.linalg.lstsq(jac[:, :3], jac[:, 3:] @ qd_j, rcond=None)[0]
        # Jdot v: each point's classical acceleration with the joint accelerations and no base acceleration.
        a = np.concatenate([np.zeros(3), qdd_j])
        pin.forwardKinematics(model, data, q, v, a)
        pin.updateFramePlacements(model, data)
        acc0 = np.concatenate([pin.getFrameClassicalAcceleration(model, data, frames[pt], frame).linear[[0, 2]]
                               for pt in touching])
        a[:3] = -np.linalg.lstsq(jac[:, :3], acc0, rcond=None)[0]
        tau = pin.rnea(model, data, q, v, a).copy()
        for pt in touching:
            jp = pin.getFrameJacobian(model, data, frames[pt], frame)[[0, 2], :]
            tau -= jp.T @ forces[pt][:, i]
        newton[:, i] = tau[:3]
        effort_err[order, i] = tau[3:] - samples.efforts[order, i]
        # The ground reaction the motion needs (rnea's root rows: force x, z and the moment about +y at the hip);
        # its zero-moment point on the ground.
        wrench = pin.rnea(model, data, q, v, a)[:3]
        hx, hz = q[0], q[1]
        fx, fz, my = wrench
        zmp_motion = hx - (my + hz * fx) / fz if abs(fz) > 1e-9 else np.nan
        fz_total = sum(forces[pt][1, i] for pt in touching)
        cop = sum(data.oMf[frames[pt]].translation[0] * forces[pt][1, i] for pt in touching) / fz_total
        zmp_err[i] = zmp_motion - samples.zmp_x[i]
        cop_err[i] = cop - samples.zmp_x[i]
        lowest[i] = min(data.oMf[frames[pt]].translation[2] for pt in point_names)
        for s, side in enumerate(("left", "right")):
            fxs = forces[f"{side}_heel"][0, i] + forces[f"{side}_toe"][0, i]
            fzs = forces[f"{side}_heel"][1, i] + forces[f"{side}_toe"][1, i]
            if fzs > friction_floor_n:
                ratio[s, i] = abs(fxs) / fzs
    return Audit(effort_err, np.max(np.abs(samples.efforts), axis=1), newton, zmp_err, cop_err, lowest, ratio)


def walk_bag_samples(path) -> SteppedSamples:
    """What the audit needs, read back from a walk bag (its trajectory, ZMP with per-point forces, base poses)."""
    import types

    from ..bags.contents import load_walk_bag

    b = load_walk_bag(path)
    points, z = b.trajectory.points, b.zmp
    forces = np.array([getattr(z, f"{n.rsplit('_', 1)[0]}_force_{n[-1]}") for n in CONTACT_POINT_FORCE_NAMES])
    return types.SimpleNamespace(  # the SteppedSamples fields audit() reads
        t=b.t, joint_names=list(b.trajectory.joint_names),
        positions=np.array([p.positions for p in points]).T, velocities=np.array([p.velocities for p in points]).T,
        accelerations=np.array([p.accelerations for p in points]).T, efforts=np.array([p.effort for p in points]).T,
        hip_position=np.array([[p.pose.position.x, p.pose.position.z] for p in b.poses]).T,
        torso_pitch=np.array([2 * np.arctan2(p.pose.orientation.y, p.pose.orientation.w) for p in b.poses]),
        contact_point_forces=forces, zmp_x=np.asarray(z.zmp_x))
