"""Initial guesses: a deterministic kinematic walking guess, and the paper's uniform random protocol."""

from __future__ import annotations

import casadi as ca
import numpy as np

from .request import PlanRequest
from .solution import GaitPlan
from .transcription import GaitTranscription, Mesh

# Shape of the default guess (rad, m): foot pitch at toe-off and at heel strike, hip height, swing lift.
TOE_OFF_FOOT_ANGLE_RAD = -0.5
HEEL_STRIKE_FOOT_ANGLE_RAD = 0.3
HIP_HEIGHT_FRACTION = 0.92  # of the straight-leg hip height
SWING_LIFT_EXTRA_M = 0.03  # above the clearance height


def _leg_ik(ankle: np.ndarray, hip: np.ndarray, tibia: float, femur: float) -> tuple[float, float]:
    """Tibia and femur directions (distal -> proximal) of a leg from ankle to hip, knee forward."""
    d = hip - ankle
    dist = min(np.hypot(*d), 0.999 * (tibia + femur))
    gamma = np.arctan2(d[1], d[0])
    alpha = np.arccos(np.clip((tibia**2 + dist**2 - femur**2) / (2 * tibia * dist), -1.0, 1.0))
    tibia_angle = gamma - alpha
    knee = ankle + tibia * np.array([np.cos(tibia_angle), np.sin(tibia_angle)])
    femur_angle = np.arctan2(*(hip - knee)[::-1])
    return tibia_angle, femur_angle


def _rot(angle: float, v: tuple[float, float]) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def standing_posture(model) -> np.ndarray:
    """Link angles (rad) of standing with both feet flat side by side, the hips above the ankles at
    HIP_HEIGHT_FRACTION of the straight-leg height, the torso upright (a walk's guess, not a constraint)."""
    r = model.robot
    ankle = np.array([r.foot.heel_to_ankle_m, r.foot.ankle_height_m])
    hip = np.array([ankle[0], HIP_HEIGHT_FRACTION * r.leg_length_m])
    tibia, femur = _leg_ik(ankle, hip, r.tibia.length_m, r.femur.length_m)
    return np.array([0.0, tibia, femur, np.pi / 2, femur, tibia, 0.0])


class GuessBuilder:
    """Builds NLP start points for one transcription."""

    def __init__(self, tr: GaitTranscription) -> None:
        self.tr = tr
        m = tr.model
        z = ca.SX.sym("z", 6 + max(len(ph.force_names) for ph in tr.gait.phases))
        self._force_split: dict[str, ca.Function] = {}
        for ph in tr.gait.phases:
            nf = len(ph.force_names)
            zz = z[: 6 + nf]
            res = m.eom_residual(ph.contacts)(m.q, m.qd, m.qdd, zz[:6], m.body_weight_n * zz[6:])[0]
            jac = ca.jacobian(res, zz)
            self._force_split[ph.name] = ca.Function(
                f"split_{ph.name}", [m.q, m.qd, m.qdd], [jac, ca.substitute(res, zz, ca.DM.zeros(6 + nf))])

    def static_forces(self, phase_name: str, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Torques (N m) and contact forces (body weights) that hold posture q at rest in a phase (least squares)."""
        zero = np.zeros_like(q)
        jac, res0 = (np.asarray(v) for v in self._force_split[phase_name](q, zero, zero))
        z = np.linalg.lstsq(jac, -res0.ravel(), rcond=None)[0]
        return z[:6], z[6:]

    def random(self, request: PlanRequest, lbx: np.ndarray, ubx: np.ndarray) -> np.ndarray:
        """The paper's protocol: every variable uniform within its bounds (seeded)."""
        rng = np.random.default_rng(request.seed)
        return rng.uniform(lbx, ubx)

    def from_plan(self, plan: GaitPlan, request: PlanRequest, mesh: Mesh, lbx: np.ndarray,
                  ubx: np.ndarray) -> np.ndarray:
        """A plan of this gait resampled on `mesh` (its interpolants) and stretched to the request's period:
        rates x s, accelerations x s^2, durations / s, with s = old period / new period."""
        tr = self.tr
        scale = plan.period_s / request.step_period_s
        x0 = np.zeros(tr.layout.size)
        for i, (ph, old) in enumerate(zip(tr.gait.phases, plan.phases)):
            v = old.interpolate(mesh.point_fractions(i) * old.duration)
            for name, value in (("q", v["q"]), ("qd", v["qd"] * scale), ("qdd", v["qdd"] * scale**2),
                                ("u", v["u"]), ("lam", v["forces"] / tr.model.body_weight_n)):
                tr.layout.put(x0, f"{ph.name}.{name}", value)
            tr.layout.put(x0, f"{ph.name}.duration", old.duration / scale)
        return np.clip(x0, lbx, ubx)

    def default(self, request: PlanRequest, lbx: np.ndarray, ubx: np.ndarray, mesh: Mesh) -> np.ndarray:
        """A walking-like kinematic guess with forces and torques from the equations of motion."""
        tr, m = self.tr, self.tr.model
        r = m.robot
        foot = r.foot
        ankle_offset = (foot.heel_to_ankle_m, foot.ankle_height_m)
        step, speed = request.step_length_m, request.speed_m_s
        durations = {k: 0.5 * (lo + hi) for k, (lo, hi) in tr.duration_bounds(request).items()}
        groups = {g: float(v) for g, v in tr.group_durations(np.array(tr.param_vector(request))).items()}
        dsp1_share = durations["dsp1"] / groups["dsp"]
        hip_y = HIP_HEIGHT_FRACTION * r.leg_length_m
        lift = float(request.clearance_height_m) + SWING_LIFT_EXTRA_M
        x0 = np.zeros(tr.layout.size)

        def pose(t_global: float, group: str) -> np.ndarray:
            """Absolute angles at step time t_global, in the labelling of the group's phases."""
            hip_x_a = foot.heel_to_ankle_m + speed * (t_global - groups["ssp"] / 2)
            if group == "ssp":
                s = t_global / groups["ssp"]
                rear_toe = np.array([foot.length_m - step, 0.0])
                heel0 = rear_toe - foot.length_m * np.array([np.cos(TOE_OFF_FOOT_ANGLE_RAD),
                                                             np.sin(TOE_OFF_FOOT_ANGLE_RAD)])
                ankle0 = heel0 + _rot(TOE_OFF_FOOT_ANGLE_RAD, ankle_offset)
                ankle1 = np.array([step, 0.0]) + _rot(HEEL_STRIKE_FOOT_ANGLE_RAD, ankle_offset)
                swing_ankle = (1 - s) * ankle0 + s * ankle1 + np.array([0.0, lift * np.sin(np.pi * s)])
                swing_foot = (1 - s) * TOE_OFF_FOOT_ANGLE_RAD + s * HEEL_STRIKE_FOOT_ANGLE_RAD
                support_foot, hip = 0.0, np.array([hip_x_a, hip_y])
            else:
                s = (t_global - groups["ssp"]) / groups["dsp"]
                support_foot = HEEL_STRIKE_FOOT_ANGLE_RAD * max(0.0, 1.0 - s / dsp1_share)
                swing_foot = TOE_OFF_FOOT_ANGLE_RAD * s
                toe = np.array([foot.length_m - step, 0.0])
                heel = toe - foot.length_m * np.array([np.cos(swing_foot), np.sin(swing_foot)])
                swing_ankle = heel + _rot(swing_foot, ankle_offset)
                hip = np.array([hip_x_a - step, hip_y])
            support_ankle = _rot(support_foot, ankle_offset)
            ts, fs = _leg_ik(support_ankle, hip, r.tibia.length_m, r.femur.length_m)
            tw, fw = _leg_ik(swing_ankle, hip, r.tibia.length_m, r.femur.length_m)
            return np.array([support_foot, ts, fs, np.pi / 2, fw, tw, swing_foot])

        t_start = {"ssp": 0.0, "dsp": groups["ssp"]}
        for i, ph in enumerate(tr.gait.phases):
            dur = durations[ph.name]
            t = t_start[ph.group] + dur * mesh.point_fractions(i)
            t_start[ph.group] += dur
            q = np.stack([pose(ti, ph.group) for ti in t], axis=1)
            if ph.group == "ssp":
                q[0, :] = 0.0
            qd = np.gradient(q, t, axis=1)
            qdd = np.gradient(qd, t, axis=1)
            u = np.zeros((6, t.size))
            lam = np.zeros((len(ph.force_names), t.size))
            split = self._force_split[ph.name]
            for j in range(t.size):
                jac, res0 = (np.asarray(v) for v in split(q[:, j], qd[:, j], qdd[:, j]))
                z = np.linalg.lstsq(jac, -res0.ravel(), rcond=None)[0]
                u[:, j], lam[:, j] = z[:6], z[6:]
            for name, value in (("q", q), ("qd", qd), ("qdd", qdd), ("u", u), ("lam", lam)):
                tr.layout.put(x0, f"{ph.name}.{name}", value)
            tr.layout.put(x0, f"{ph.name}.duration", dur)
        return np.clip(x0, lbx, ubx)

