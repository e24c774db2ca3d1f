"""What a joint PD controller can hold in single support: the stiffness floor and the sway rate.

With the support foot flat on the ground the six joint angles theta fix the posture. The Hessian of the
potential energy V(theta) has a negative direction: the body tipping over the foot like an inverted
pendulum. A joint PD with one stiffness Kp on every joint (what `biped-planner simulate` runs) holds a
posture statically only when Kp I + Hess V(theta) is positive definite, that is when Kp exceeds the
posture's stiffness floor -lambda_min(Hess V) (N m/rad). Below it the feed-forward balances the nominal
motion only and any error grows. `sway_rates` gives the growth rate (1/s) of the frozen-posture closed
loop M dtheta'' + Kd dtheta' + (Kp I + Hess V) dtheta = 0: its largest real part. `torso_mass_errors`
gives the static joint error that a torso heavier than the feed-forward assumes leaves at a given Kp.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ..core.config import RobotParams
from ..core.model import JOINT_MATRIX, JOINT_OFFSET, BipedModel

# Joint angles from the 6 absolute angles after the support foot's, with that foot flat (angle 0).
_J6 = JOINT_MATRIX[:, 1:]
_J6_INV = np.linalg.inv(_J6)


class JointPDStatics:
    """Gravity stiffness and inertia of the single-support posture, in joint coordinates."""

    def __init__(self, model: BipedModel) -> None:
        q = model.q
        potential = model.energy(q, ca.DM.zeros(q.numel()))
        self._hessian = ca.Function("gravity_hessian", [q], [ca.hessian(potential, q)[0]])
        self._mass = model.mass_matrix
        torso = model.robot.torso
        torso_com_height = 0.5 * (model.point_expr("hip")[1] + model.point_expr("torso_top")[1])
        # Gravity torque (per unit of extra mass fraction) of the torso in the absolute angles.
        self._torso_gradient = ca.Function(
            "torso_gravity_gradient", [q],
            [ca.gradient(torso.mass_kg * model.robot.gravity_m_s2 * torso_com_height, q)])

    @staticmethod
    def absolute_angles(joints: np.ndarray) -> np.ndarray:
        """(7, n) absolute angles of the model from (6, n) joint angles in model order (support ankle, knee,
        hip, swing hip, knee, ankle; URDF signs), the support foot flat."""
        joints = np.atleast_2d(np.asarray(joints, float).T).T
        return np.vstack([np.zeros((1, joints.shape[1])), _J6_INV @ (joints - JOINT_OFFSET[:, None])])

    def matrices(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gravity Hessian (N m/rad) and mass matrix (kg m^2) in joint coordinates at one posture (absolute
        angles, support foot flat)."""
        hessian = np.asarray(self._hessian(q))[1:, 1:]
        mass = np.asarray(self._mass(q))[1:, 1:]
        return _J6_INV.T @ hessian @ _J6_INV, _J6_INV.T @ mass @ _J6_INV

    def _postures(self, joints: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per posture (columns of `joints`): absolute angles, gravity Hessian and mass matrix (joint coords)."""
        q = self.absolute_angles(joints)
        return [(q[:, k], *self.matrices(q[:, k])) for k in range(q.shape[1])]

    @staticmethod
    def _floor(hessian: np.ndarray) -> float:
        return float(-np.linalg.eigvalsh(hessian).min())

    @staticmethod
    def _sway_rate(hessian: np.ndarray, mass: np.ndarray, kp: float, kd: float) -> float:
        eye, inv_mass = np.eye(6), np.linalg.inv(mass)
        system = np.block([[np.zeros((6, 6)), eye], [-inv_mass @ (kp * eye + hessian), -kd * inv_mass]])
        return float(np.linalg.eigvals(system).real.max())

    def _torso_error(self, q: np.ndarray, hessian: np.ndarray, kp: float, torso_mass_scale: float) -> float:
        torque = (torso_mass_scale - 1.0) * _J6_INV.T @ np.asarray(self._torso_gradient(q)).ravel()[1:]
        return float(np.abs(np.linalg.solve(kp * np.eye(6) + hessian, -torque)).max())

    def stiffness_floors(self, joints: np.ndarray) -> np.ndarray:
        """Per posture (columns of `joints`): the joint stiffness (N m/rad) below which a uniform joint PD
        cannot hold it against gravity."""
        return np.array([self._floor(h) for _, h, _ in self._postures(joints)])

    def sway_rates(self, joints: np.ndarray, kp: float, kd: float) -> np.ndarray:
        """Per posture: the largest real part (1/s) of the frozen-posture PD closed loop; > 0 grows."""
        return np.array([self._sway_rate(h, m, kp, kd) for _, h, m in self._postures(joints)])

    def torso_mass_errors(self, joints: np.ndarray, kp: float, torso_mass_scale: float) -> np.ndarray:
        """Per posture: the largest static joint error (rad) when the torso's mass is torso_mass_scale times
        the planned one and a uniform PD with stiffness kp makes up the missing gravity torque:
        (kp I + Hess V) dtheta = -dG. Below the floor this equilibrium is unstable (see sway_rates)."""
        return np.array([self._torso_error(q, h, kp, torso_mass_scale) for q, h, _ in self._postures(joints)])

    def worst(self, joints: np.ndarray, kp: float, kd: float, torso_mass_scale: float) -> tuple[float, float, float]:
        """The largest floor, sway rate and torso-mass static error over the postures, each matrix built once."""
        postures = self._postures(joints)
        return (max(self._floor(h) for _, h, _ in postures),
                max(self._sway_rate(h, m, kp, kd) for _, h, m in postures),
                max(self._torso_error(q, h, kp, torso_mass_scale) for q, h, _ in postures))


@lru_cache(maxsize=4)
def statics_for(robot: RobotParams) -> JointPDStatics:
    """One JointPDStatics per robot description (building the Hessian takes a moment)."""
    return JointPDStatics(BipedModel(robot))
