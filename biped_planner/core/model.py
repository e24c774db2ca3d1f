"""Seven-link planar biped: kinematics, Lagrangian dynamics with explicit contact forces, ZMP, reset map.

Coordinates (internal, absolute, counter-clockwise from the +x axis, x forward and y up):
  q = [foot_s, tibia_s, femur_s, torso, femur_w, tibia_w, foot_w]   (s = support leg, w = swing leg)
  foot angles: direction of the sole, heel -> toe (0 = flat);
  tibia / femur angles: direction distal -> proximal (ankle -> knee, knee -> hip) for BOTH legs
  (pi/2 = upright); torso: hip -> top (pi/2 = upright).
Because both legs use the same directions, the leg swap of the reset map (eq. 19) is a permutation.

The model is rooted at the support heel: every phase of both gaits keeps that heel on the ground.
The equations of motion are those of the floating chain (base x, y + 7 angles = 9 rows) evaluated
with the base at rest, so the two base rows are Newton's law for the support-heel reaction force and
every contact force stays explicit: M(q) qdd + h(q, qd) = S^T u + sum_c J_c^T lambda_c.

Actuation: u = six joint torques, each conjugate to its relative joint angle in the URDF convention
(see JOINT_NAMES / joint_angles): power of joint j = u_j * d(joint_angle_j)/dt.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from .config import RobotParams

N_Q = 7
ANGLE_NAMES = ("support_foot", "support_tibia", "support_femur", "torso",
               "swing_femur", "swing_tibia", "swing_foot")
JOINT_NAMES = ("support_ankle", "support_knee", "support_hip", "swing_hip", "swing_knee", "swing_ankle")
JOINT_KINDS = ("ankle", "knee", "hip", "hip", "knee", "ankle")
POINT_NAMES = ("support_heel", "support_toe", "support_ankle", "support_knee", "hip", "torso_top",
               "swing_knee", "swing_ankle", "swing_heel", "swing_toe")
# Absolute angles at the URDF zero pose (standing straight, feet flat).
ZERO_POSE = np.array([0.0, np.pi / 2, np.pi / 2, np.pi / 2, np.pi / 2, np.pi / 2, 0.0])

# Relative joint angles: joint = JOINT_MATRIX @ q + JOINT_OFFSET (URDF convention, +y axis, x forward):
#   ankle = tibia - pi/2 - foot  (+ = plantarflexion), knee = femur - tibia (+ = flexion),
#   hip = torso - femur (+ = extension).
JOINT_MATRIX = np.array([
    [-1, 1, 0, 0, 0, 0, 0],
    [0, -1, 1, 0, 0, 0, 0],
    [0, 0, -1, 1, 0, 0, 0],
    [0, 0, 0, 1, -1, 0, 0],
    [0, 0, 0, 0, 1, -1, 0],
    [0, 0, 0, 0, 0, 1, -1],
], dtype=float)
JOINT_OFFSET = np.array([-np.pi / 2, 0, 0, 0, 0, -np.pi / 2])
# Leg swap (eq. 19): support <-> swing. An involution: RELABEL @ RELABEL = I.
RELABEL = np.eye(N_Q)[::-1].copy()


def joint_angles(q: np.ndarray) -> np.ndarray:
    """Relative joint angles (rad, URDF convention) from absolute angles; q of shape (7,) or (7, n)."""
    q = np.asarray(q)
    return JOINT_MATRIX @ q + (JOINT_OFFSET if q.ndim == 1 else JOINT_OFFSET[:, None])


def _dir(angle: ca.SX) -> ca.SX:
    return ca.vertcat(ca.cos(angle), ca.sin(angle))


def _rot(angle: ca.SX, v: tuple[float, float]) -> ca.SX:
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.vertcat(c * v[0] - s * v[1], s * v[0] + c * v[1])


@dataclass(frozen=True)
class Contact:
    """A contact point of the model and the force directions it transmits ('xy' or 'y')."""

    point: str
    directions: str

    @property
    def force_names(self) -> tuple[str, ...]:
        return tuple(f"{self.point}_f{d}" for d in self.directions)


ROOT_CONTACT = Contact("support_heel", "xy")


class BipedModel:
    """Symbolic model, derived once into named casadi.Functions."""

    def __init__(self, robot: RobotParams) -> None:
        self.robot = robot
        self.total_mass_kg = robot.total_mass_kg
        self.body_weight_n = robot.total_mass_kg * robot.gravity_m_s2
        self.q = ca.SX.sym("q", N_Q)
        self.qd = ca.SX.sym("qd", N_Q)
        self.qdd = ca.SX.sym("qdd", N_Q)
        self.u = ca.SX.sym("u", 6)
        self._base = ca.SX.sym("base", 2)
        self._base_d = ca.SX.sym("base_d", 2)
        self._points_world, self._links = self._kinematics(self._base, self.q)
        q9 = ca.vertcat(self._base, self.q)
        qd9 = ca.vertcat(self._base_d, self.qd)
        self._q9, self._qd9 = q9, qd9

        # Kinetic and potential energy, mass matrix and bias forces of the floating chain.
        g = robot.gravity_m_s2
        kinetic, potential = 0, 0
        mass_matrix = ca.SX.zeros(9, 9)
        for mass, inertia, com, angle_index in self._links:
            jac = ca.jacobian(com, q9)
            omega_row = ca.SX.zeros(1, 9)
            omega_row[2 + angle_index] = 1
            mass_matrix += mass * (jac.T @ jac) + inertia * (omega_row.T @ omega_row)
            potential += mass * g * com[1]
        kinetic = 0.5 * ca.dot(qd9, mass_matrix @ qd9)
        bias = (ca.jacobian(mass_matrix @ qd9, q9) @ qd9 - ca.gradient(kinetic, q9)
                + ca.gradient(potential, q9))
        self._mass_matrix9 = self._rest(mass_matrix)
        self._bias9 = self._rest(bias)
        generalized_torque = ca.vertcat(ca.DM.zeros(2), ca.DM(JOINT_MATRIX).T @ self.u)

        q, qd, qdd = self.q, self.qd, self.qdd
        points = {name: self._rest(p) for name, p in self._points_world.items()}
        self._points = points
        self.points = ca.Function("points", [q], [ca.horzcat(*[points[n] for n in POINT_NAMES])],
                                  ["q"], ["points"])
        # The hip's velocity and acceleration (base pinned at the support heel): the base motion a bag records.
        hip = points["hip"]
        hip_jac = ca.jacobian(hip, q)
        hip_vel = hip_jac @ qd
        self.hip_motion = ca.Function("hip_motion", [q, qd, qdd],
                                      [hip_vel, hip_jac @ qdd + ca.jacobian(hip_vel, q) @ qd],
                                      ["q", "qd", "qdd"], ["velocity", "acceleration"])
        # The bag's coordinates (base_link x, z, pitch, the six joints) over the floating chain's (base, angles):
        # T = d(bag)/d(chain). A residual r of the chain's equations of motion is T^-T r in the bag's coordinates,
        # whose joint rows are the torques the motion misses (what an inverse dynamics of the bag compares with).
        q9 = ca.vertcat(self._base, q)
        bag = ca.vertcat(self._points_world["hip"], -q[3], ca.DM(JOINT_MATRIX) @ q)
        self.bag_coordinates_jacobian = ca.Function("bag_coordinates_jacobian", [q], [self._rest(ca.jacobian(bag, q9))],
                                                    ["q"], ["T"])
        coms = [self._rest(com) for _, _, com, _ in self._links]
        self.link_coms = ca.Function("link_coms", [q], [ca.horzcat(*coms)], ["q"], ["coms"])
        self.mass_matrix = ca.Function("mass_matrix", [q], [self._mass_matrix9[2:, 2:]], ["q"], ["M"])
        # Floating chain (base x, y, then the 7 angles; base at the support heel): impacts need all 9 rows.
        self.mass_matrix_floating = ca.Function("mass_matrix_floating", [q], [self._mass_matrix9], ["q"], ["M9"])
        self.bias_pinned = ca.Function("bias_pinned", [q, qd], [self._bias9[2:]], ["q", "qd"], ["h"])
        self.energy = ca.Function("energy", [q, qd], [self._rest(kinetic + potential)],
                                  ["q", "qd"], ["E"])
        # Pinned chain (support heel on a pin, all 7 angles free): forward dynamics.
        self.forward_dynamics_pinned = ca.Function(
            "forward_dynamics_pinned", [q, qd, self.u],
            [ca.solve(self._mass_matrix9[2:, 2:], (generalized_torque - self._bias9)[2:])],
            ["q", "qd", "u"], ["qdd"])
        # Lagrange form (reference; tests check the two forms agree).
        self.inverse_dynamics_lagrange = ca.Function(
            "inverse_dynamics_lagrange", [q, qd, qdd, self.u],
            [self._mass_matrix9[:, 2:] @ qdd + self._bias9 - generalized_torque], ["q", "qd", "qdd", "u"], ["Q"])

        # Link CoM accelerations, shared by the equations of motion and the ZMP.
        num, den = 0, 0
        virtual_work = -generalized_torque
        for (mass, inertia, com_world, angle_index), com in zip(self._links, coms):
            jac = ca.jacobian(com, q)
            acc = jac @ qdd + ca.jacobian(jac @ qd, q) @ qd
            # Same equations as M qdd + h, written as sum_i J_i^T m_i (a_i - g) + I_i qdd_i: about a
            # quarter of the expression size, which is what the NLP's derivatives cost.
            jac9 = self._rest(ca.jacobian(com_world, q9))
            virtual_work += jac9.T @ (mass * (acc + ca.vertcat(0, g)))
            virtual_work[2 + angle_index] += inertia * qdd[angle_index]
            # ZMP (eq. 21), rotational sign from the moment balance with counter-clockwise angles:
            # + sum I_i qdd_i (tests check it equals the centre of pressure of the contact forces).
            num += mass * (acc[1] + g) * com[0] - mass * acc[0] * com[1] + inertia * qdd[angle_index]
            den += mass * (acc[1] + g)
        self._eom_lhs = virtual_work
        self._zmp_expr = (num / den, den)
        self.zmp = ca.Function("zmp", [q, qd, qdd], [num / den, den], ["q", "qd", "qdd"],
                               ["zmp_x", "normal_force"])
        # Point velocities (base at rest).
        self.point_velocities = ca.Function(
            "point_velocities", [q, qd],
            [ca.horzcat(*[ca.jacobian(points[n], q) @ qd for n in POINT_NAMES])], ["q", "qd"], ["v"])
        self._eom_cache: dict[tuple[Contact, ...], ca.Function] = {}
        self._acc_cache: dict[tuple[Contact, ...], ca.Function] = {}
        self._acc_jacobian_cache: dict[tuple[Contact, ...], ca.Function] = {}

    def _rest(self, expr: ca.SX) -> ca.SX:
        """Evaluate an expression with the base at the origin and at rest."""
        base = ca.vertcat(self._base, self._base_d)
        return ca.substitute([expr], [base], [ca.DM.zeros(4)])[0]

    def _kinematics(self, base: ca.SX, q: ca.SX) -> tuple[dict[str, ca.SX], list]:
        """Joint / contact points and the links (mass, inertia, CoM, index of the link's angle)."""
        r = self.robot
        f, lt, lf, lb = r.foot, r.tibia.length_m, r.femur.length_m, r.torso.length_m
        ankle_offset = (f.heel_to_ankle_m, f.ankle_height_m)
        heel_s = base
        ankle_s = heel_s + _rot(q[0], ankle_offset)
        knee_s = ankle_s + lt * _dir(q[1])
        hip = knee_s + lf * _dir(q[2])
        top = hip + lb * _dir(q[3])
        knee_w = hip - lf * _dir(q[4])
        ankle_w = knee_w - lt * _dir(q[5])
        heel_w = ankle_w - _rot(q[6], ankle_offset)
        points = {
            "support_heel": heel_s, "support_toe": heel_s + f.length_m * _dir(q[0]),
            "support_ankle": ankle_s, "support_knee": knee_s, "hip": hip, "torso_top": top,
            "swing_knee": knee_w, "swing_ankle": ankle_w, "swing_heel": heel_w,
            "swing_toe": heel_w + f.length_m * _dir(q[6]),
        }
        links = [
            (f.mass_kg, f.inertia_kg_m2, heel_s + 0.5 * f.length_m * _dir(q[0]), 0),
            (r.tibia.mass_kg, r.tibia.inertia_kg_m2, 0.5 * (ankle_s + knee_s), 1),
            (r.femur.mass_kg, r.femur.inertia_kg_m2, 0.5 * (knee_s + hip), 2),
            (r.torso.mass_kg, r.torso.inertia_kg_m2, 0.5 * (hip + top), 3),
            (r.femur.mass_kg, r.femur.inertia_kg_m2, 0.5 * (hip + knee_w), 4),
            (r.tibia.mass_kg, r.tibia.inertia_kg_m2, 0.5 * (knee_w + ankle_w), 5),
            (f.mass_kg, f.inertia_kg_m2, heel_w + 0.5 * f.length_m * _dir(q[6]), 6),
        ]
        return points, links

    def contact_jacobian(self, contacts: tuple[Contact, ...]) -> ca.Function:
        """J_c (rows: force components, columns: base x, base y, 7 angles) for a contact set."""
        rows = [self._contact_rows9(c) for c in contacts]
        return ca.Function("contact_jacobian", [self.q], [ca.vertcat(*rows)], ["q"], ["J"])

    def _contact_rows9(self, contact: Contact) -> ca.SX:
        p = self._points_world[contact.point]
        jac = ca.jacobian(p, self._q9)
        picked = [jac[0, :]] * ("x" in contact.directions) + [jac[1, :]] * ("y" in contact.directions)
        return self._rest(ca.vertcat(*picked))

    def eom_residual(self, contacts: tuple[Contact, ...]) -> ca.Function:
        """r(q, qd, qdd, u, lam) = M qdd + h - S^T u - J_c^T lam (9 rows, N and N m); lam in N.

        Outputs: residual, acceleration of the non-root contacts, ZMP x (eq. 21), total normal force.
        """
        if contacts not in self._eom_cache:
            n_force = sum(len(c.directions) for c in contacts)
            lam = ca.SX.sym("lam", n_force)
            jac = ca.vertcat(*[self._contact_rows9(c) for c in contacts])
            res = self._eom_lhs - jac.T @ lam
            acc = self.contact_acceleration(contacts)(self.q, self.qd, self.qdd)
            outputs = ca.cse([res, acc, self._zmp_expr[0], self._zmp_expr[1]])
            self._eom_cache[contacts] = ca.Function(
                "eom_residual", [self.q, self.qd, self.qdd, self.u, lam], outputs,
                ["q", "qd", "qdd", "u", "lam"], ["residual", "contact_acc", "zmp_x", "normal_force"])
        return self._eom_cache[contacts]

    @cached_property
    def eom_scale_terms(self) -> ca.Function:
        """Magnitudes of the terms of the equations of motion: |M qdd|, |h|, |S^T u| (inf-norms)."""
        gen_torque = ca.vertcat(ca.DM.zeros(2), ca.DM(JOINT_MATRIX).T @ self.u)
        terms = ca.vertcat(ca.norm_inf(self._mass_matrix9[:, 2:] @ self.qdd), ca.norm_inf(self._bias9),
                           ca.norm_inf(gen_torque))
        return ca.Function("eom_scale_terms", [self.q, self.qd, self.qdd, self.u], [terms])

    def contact_acceleration(self, contacts: tuple[Contact, ...]) -> ca.Function:
        """Acceleration of each non-root contact point along its constrained directions (m/s^2)."""
        if contacts not in self._acc_cache:
            q, qd, qdd = self.q, self.qd, self.qdd
            rows = []
            for c in contacts:
                if c == ROOT_CONTACT:
                    continue  # the root is held by the pinned base, exactly
                p = self._points[c.point]
                jac = ca.jacobian(p, q)
                acc = jac @ qdd + ca.jacobian(jac @ qd, q) @ qd
                rows += [acc[0]] * ("x" in c.directions) + [acc[1]] * ("y" in c.directions)
            self._acc_cache[contacts] = ca.Function(
                "contact_acceleration", [q, qd, qdd], [ca.vertcat(*rows) if rows else ca.SX(0, 1)],
                ["q", "qd", "qdd"], ["acc"])
        return self._acc_cache[contacts]

    def contact_jacobian_pinned(self, contacts: tuple[Contact, ...]) -> ca.Function:
        """d(contact_acceleration)/d(qdd): the non-root contact rows of J_c over the 7 angles (base pinned)."""
        if contacts not in self._acc_jacobian_cache:
            acc = self.contact_acceleration(contacts)(self.q, self.qd, self.qdd)
            jac = ca.jacobian(acc, self.qdd) if acc.shape[0] else ca.SX(0, N_Q)
            self._acc_jacobian_cache[contacts] = ca.Function("contact_jacobian_pinned", [self.q], [ca.densify(jac)],
                                                             ["q"], ["J"])
        return self._acc_jacobian_cache[contacts]

    def point_expr(self, name: str) -> ca.SX:
        """Symbolic position of a named point as a function of self.q."""
        return self._points[name]

    def reset(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Leg swap at heel strike (eq. 19): relabelled state and the new root (old swing heel) position."""
        heel = np.asarray(self.points(q))[:, POINT_NAMES.index("swing_heel")]
        return RELABEL @ np.asarray(q), RELABEL @ np.asarray(qd), heel
