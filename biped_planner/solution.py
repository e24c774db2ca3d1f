"""GaitPlan: a solved step you sample by time, with its metrics, solver stats and verification figures.

Time runs over one step, t in [0, T]: SSP from toe-off, heel strike at T_SSP, then the DSP phase(s).
Positions are in the step frame: origin at the SSP support heel, x forward, y up (the DSP phases are
solved in the frame of the new support heel, one step length ahead, and shifted back here).
Legs are named by their role in the SSP: leg "a" supports, leg "b" swings and lands at heel strike.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .gaits import Gait, Phase, relabel_point
from .model import JOINT_MATRIX, JOINT_OFFSET, POINT_NAMES, RELABEL, BipedModel
from .stability import signed_margin, transition_margin

# Output joints, per physical leg, hip -> ankle: indices into the model's joint vector
# (support_ankle, support_knee, support_hip, swing_hip, swing_knee, swing_ankle).
LEG_JOINT_NAMES = ("a_hip", "a_knee", "a_ankle", "b_hip", "b_knee", "b_ankle")
_MODEL_TO_LEG = np.array([2, 1, 0, 3, 4, 5])
FOOT_FORCE_NAMES = ("a_heel_fx", "a_heel_fy", "a_toe_fx", "a_toe_fy",
                    "b_heel_fx", "b_heel_fy", "b_toe_fx", "b_toe_fy")
DENSE_FACTOR = 10  # verification samples per collocation interval


@dataclass(frozen=True)
class PhaseTrajectory:
    """Solved values of one phase at its 2N + 1 collocation points (phase labelling and frame)."""

    phase: Phase
    t_start: float
    duration: float
    swapped: bool  # True after the heel-strike leg swap: model 'support' is physical leg b
    frame_offset_x: float  # add to phase-frame x to get step-frame x (m)
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    u: np.ndarray  # N m
    forces: np.ndarray  # N, rows = phase.force_names
    group_offset: float  # time from the start of the phase's group (SSP or DSP) to this phase (s)
    group_duration: float  # duration of the phase's group (s)
    zmp_reference: tuple[float, float]  # desired ZMP at the group's start and end (m, phase frame)

    def zmp_desired(self, t_local: np.ndarray) -> np.ndarray:
        """Desired ZMP (m, phase frame): linear over the phase's group."""
        start, end = self.zmp_reference
        return start + (end - start) * (self.group_offset + t_local) / self.group_duration

    @property
    def t_end(self) -> float:
        return self.t_start + self.duration

    @property
    def n_intervals(self) -> int:
        return (self.q.shape[1] - 1) // 2

    def interpolate(self, t_local: np.ndarray) -> dict[str, np.ndarray]:
        """Hermite-Simpson interpolants at phase times t_local (s): q, qd cubic; qdd, u, forces quadratic."""
        n = self.n_intervals
        h = self.duration / n
        k = np.clip(np.floor(t_local / h).astype(int), 0, n - 1)
        s = np.clip(t_local / h - k, 0.0, 1.0)
        i0, im, i1 = 2 * k, 2 * k + 1, 2 * k + 2

        def quad(a: np.ndarray) -> np.ndarray:
            f0, fm, f1 = a[:, i0], a[:, im], a[:, i1]
            return f0 + (-3 * f0 + 4 * fm - f1) * s + (2 * f0 - 4 * fm + 2 * f1) * s**2

        def integral(x: np.ndarray, f: np.ndarray) -> np.ndarray:
            f0, fm, f1 = f[:, i0], f[:, im], f[:, i1]
            return x[:, i0] + h * (f0 * s + 0.5 * (-3 * f0 + 4 * fm - f1) * s**2
                                   + (2 * f0 - 4 * fm + 2 * f1) / 3 * s**3)

        return {"q": integral(self.q, self.qd), "qd": integral(self.qd, self.qdd), "qdd": quad(self.qdd),
                "u": quad(self.u), "forces": quad(self.forces)}


@dataclass
class PlanSample:
    """A plan sampled at times t (s): arrays with one column per sample."""

    t: np.ndarray
    phase_index: np.ndarray
    phase_label: list[str]
    joint_positions: np.ndarray  # (6, n) rad, LEG_JOINT_NAMES order, URDF convention
    joint_velocities: np.ndarray  # rad/s
    joint_accelerations: np.ndarray  # rad/s^2
    joint_torques: np.ndarray  # N m, conjugate to the joint angles
    link_angles: np.ndarray  # (7, n) absolute, model order in the labelling of SSP (a = support)
    link_rates: np.ndarray
    contact_forces: np.ndarray  # (8, n) N, FOOT_FORCE_NAMES; zero where a point is not in contact
    zmp_x: np.ndarray  # m, step frame
    zmp_desired_x: np.ndarray
    support_min_x: np.ndarray
    support_max_x: np.ndarray
    points: np.ndarray  # (2, 10, n) m, step frame, POINT_NAMES in SSP labelling
    mechanical_energy_j: np.ndarray  # kinetic + potential (ground at y = 0) (J)


@dataclass
class SolverStats:
    status: str
    success: bool
    iterations: int
    solve_time_s: float
    build_time_s: float
    n_variables: int
    n_constraints: int
    objective: float


@dataclass
class GaitPlan:
    """The result of plan(): sample it by time, read its metrics and verification."""

    gait: Gait
    request: object
    phases: list[PhaseTrajectory]
    model: BipedModel = field(repr=False)
    solver: SolverStats
    metrics: dict[str, float] = field(default_factory=dict)
    verification: dict[str, float] = field(default_factory=dict)
    raw_solution: np.ndarray | None = field(default=None, repr=False)
    raw_multipliers: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def period_s(self) -> float:
        return self.phases[-1].t_end

    @property
    def phase_boundaries_s(self) -> list[float]:
        return [p.t_start for p in self.phases] + [self.period_s]

    @property
    def t_dsp1_s(self) -> float:
        return next(p.duration for p in self.phases if p.phase.name == "dsp1")

    def phase_at(self, t: np.ndarray) -> np.ndarray:
        starts = np.array([p.t_start for p in self.phases])
        return np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.phases) - 1)

    def sample(self, t: np.ndarray | list[float]) -> PlanSample:
        """Evaluate the plan at step times t (s), 0 <= t <= T."""
        t = np.atleast_1d(np.asarray(t, float))
        if np.any(~np.isfinite(t)) or np.any(t < -1e-12) or np.any(t > self.period_s + 1e-12):
            raise ValueError(f"sample times must lie in [0, {self.period_s:.4f}] s")
        idx = self.phase_at(t)
        n = t.size
        out = {k: np.zeros(s) for k, s in (
            ("q", (7, n)), ("qd", (7, n)), ("qdd", (7, n)), ("u", (6, n)), ("forces", (8, n)),
            ("zmp", n), ("zmp_des", n), ("sp_lo", n), ("sp_hi", n), ("points", (2, 10, n)),
            ("energy", n))}
        m = self.model
        for i, ph in enumerate(self.phases):
            sel = np.nonzero(idx == i)[0]
            if sel.size == 0:
                continue
            t_local = np.clip(t[sel] - ph.t_start, 0.0, ph.duration)
            v = ph.interpolate(t_local)
            k = sel.size
            zmp = np.asarray(m.zmp.map(k)(v["q"], v["qd"], v["qdd"])[0]).ravel()
            pts = np.asarray(m.points.map(k)(v["q"])).reshape(2, k, 10).transpose(0, 2, 1)
            names = list(POINT_NAMES)
            lo = pts[0, names.index(ph.phase.support_polygon[0])]
            hi = pts[0, names.index(ph.phase.support_polygon[1])]
            out["zmp_des"][sel] = ph.zmp_desired(t_local) + ph.frame_offset_x
            relabel = RELABEL if ph.swapped else np.eye(7)
            q_a = relabel @ v["q"]
            out["q"][:, sel], out["qd"][:, sel] = q_a, relabel @ v["qd"]
            out["qdd"][:, sel] = relabel @ v["qdd"]
            out["u"][:, sel] = v["u"][::-1] if ph.swapped else v["u"]
            out["forces"][:, sel] = self._foot_forces(ph, v["forces"])
            out["zmp"][sel] = zmp + ph.frame_offset_x
            out["energy"][sel] = np.asarray(m.energy.map(k)(v["q"], v["qd"])).ravel()
            out["sp_lo"][sel], out["sp_hi"][sel] = lo + ph.frame_offset_x, hi + ph.frame_offset_x
            pts_a = pts[:, [names.index(relabel_point(nm)) for nm in names]] if ph.swapped else pts
            pts_a = pts_a.copy()
            pts_a[0] += ph.frame_offset_x
            out["points"][:, :, sel] = pts_a
        joints = JOINT_MATRIX @ out["q"] + JOINT_OFFSET[:, None]
        return PlanSample(
            t=t, phase_index=idx, phase_label=[self.phases[i].phase.label for i in idx],
            joint_positions=joints[_MODEL_TO_LEG], joint_velocities=(JOINT_MATRIX @ out["qd"])[_MODEL_TO_LEG],
            joint_accelerations=(JOINT_MATRIX @ out["qdd"])[_MODEL_TO_LEG],
            joint_torques=out["u"][_MODEL_TO_LEG], link_angles=out["q"], link_rates=out["qd"],
            contact_forces=out["forces"], zmp_x=out["zmp"], zmp_desired_x=out["zmp_des"],
            support_min_x=out["sp_lo"], support_max_x=out["sp_hi"], points=out["points"],
            mechanical_energy_j=out["energy"])

    def _foot_forces(self, ph: PhaseTrajectory, forces: np.ndarray) -> np.ndarray:
        out = np.zeros((8, forces.shape[1]))
        for row, name in enumerate(ph.phase.force_names):
            side, rest = name.split("_", 1)  # e.g. support, heel_fx
            leg = ("b" if side == "support" else "a") if ph.swapped else ("a" if side == "support" else "b")
            out[FOOT_FORCE_NAMES.index(f"{leg}_{rest}")] = forces[row]
        return out

    def summary(self) -> dict[str, object]:
        """Flat JSON-able summary (the CLI's --json)."""
        out: dict[str, object] = {
            "gait": self.gait.name, "success": self.solver.success, "status": self.solver.status,
            "iterations": self.solver.iterations, "solve_time_s": self.solver.solve_time_s,
            "build_time_s": self.solver.build_time_s, "n_variables": self.solver.n_variables,
            "n_constraints": self.solver.n_constraints, "objective": self.solver.objective,
            "step_length_m": self.request.step_length_m, "speed_m_s": self.request.speed_m_s,
            "period_s": self.period_s, "weight": self.request.weight,
        }
        out.update(self.metrics)
        out.update(self.verification)
        return out


def compute_metrics(plan: GaitPlan) -> dict[str, float]:
    """Energy and stability figures of a plan (dense sampling, 10x the collocation grid)."""
    m = plan.model
    t = dense_times(plan)
    smp = plan.sample(t)
    power = np.abs(smp.joint_torques * smp.joint_velocities).sum(axis=0)
    work = float(np.trapezoid(power, t))
    torque_sq = 0.0
    for ph in plan.phases:  # Simpson, as in the objective
        usq = (ph.u**2).sum(axis=0)
        h = ph.duration / ph.n_intervals
        torque_sq += float(np.sum(h / 6 * (usq[0:-1:2] + 4 * usq[1::2] + usq[2::2])))
    margin = signed_margin(smp.zmp_x, smp.support_min_x, smp.support_max_x)
    # DSP -> SSP switch: end of the last DSP phase (left value) and start of the SSP (right value);
    # periodicity makes the two frames coincide.
    last = plan.phases[-1]
    left = plan.sample([plan.period_s])
    right = plan.sample([0.0])
    shift = last.frame_offset_x
    trans = transition_margin(
        float(left.zmp_x[0] - shift), float(right.zmp_x[0]),
        (float(left.support_min_x[0] - shift), float(left.support_max_x[0] - shift)),
        (float(right.support_min_x[0]), float(right.support_max_x[0])))
    hip_y = smp.points[1, POINT_NAMES.index("hip")]
    step = plan.request.step_length_m
    return {
        "t_dsp1_s": plan.t_dsp1_s,
        "torque_squared": torque_sq,
        "energy_j": work,
        "cost_of_transport": work / (m.body_weight_n * step),
        "peak_torque_n_m": float(np.max(np.abs(smp.joint_torques))),
        "transition_margin_m": trans,
        "min_margin_m": float(np.min(margin)),
        "hip_height_min_m": float(hip_y.min()),
        "hip_height_max_m": float(hip_y.max()),
        "zmp_tracking_rms_m": float(np.sqrt(np.mean((smp.zmp_x - smp.zmp_desired_x) ** 2))),
        "ssp_start_zmp_x_m": float(right.zmp_x[0]),
        "dsp_end_zmp_x_m": float(left.zmp_x[0] - shift),
    }


def dense_times(plan: GaitPlan) -> np.ndarray:
    """DENSE_FACTOR samples per collocation interval over the whole step (phase ends included)."""
    parts = [ph.t_start + np.linspace(0.0, ph.duration, DENSE_FACTOR * ph.n_intervals + 1)
             for ph in plan.phases]
    return np.unique(np.clip(np.concatenate(parts), 0.0, plan.period_s))


def verify(plan: GaitPlan, path_functions: dict[str, ca.Function], p: np.ndarray,
           collocation_violation: float) -> dict[str, float]:
    """Physics checks on the dense resampling (10x the collocation grid) of every phase."""
    m = plan.model
    worst_res, worst_scale, worst_ineq, worst_contact = 0.0, 0.0, 0.0, 0.0
    worst_zmp_out = 0.0
    scale_fn = m.eom_scale_terms
    for ph in plan.phases:
        fn = path_functions[ph.phase.name]
        t_local = np.linspace(0.0, ph.duration, DENSE_FACTOR * ph.n_intervals + 1)
        v = ph.interpolate(t_local)
        k = t_local.size
        t_group = ph.group_offset + t_local
        _, ineq, _, _, _ = fn.map(k)(v["q"], v["qd"], v["qdd"], v["u"], v["forces"] / m.body_weight_n,
                                      t_local, t_group, np.full(k, ph.group_duration),
                                      np.repeat(np.asarray(p)[:, None], k, axis=1))
        ineq = np.asarray(ineq)
        res = m.eom_residual(ph.phase.contacts).map(k)(v["q"], v["qd"], v["qdd"], v["u"], v["forces"])[0]
        worst_res = max(worst_res, float(np.max(np.abs(np.asarray(res)))))
        worst_scale = max(worst_scale, float(np.max(np.asarray(scale_fn.map(k)(v["q"], v["qd"], v["qdd"], v["u"])))))
        names = fn.ineq_names
        zmp_rows = [i for i, nm in enumerate(names) if nm == "zmp_in_support_polygon"]
        worst_ineq = max(worst_ineq, float(np.max(np.maximum(-ineq, 0.0))))
        worst_zmp_out = max(worst_zmp_out, float(np.max(np.maximum(-ineq[zmp_rows], 0.0), initial=0.0)))
        # Contact points held where they landed (position drift between collocation points).
        pts = np.asarray(m.points.map(k)(v["q"])).reshape(2, k, 10)
        for c in ph.phase.contacts:
            j = POINT_NAMES.index(c.point)
            start = pts[:, 0, j]
            for d, axis in (("x", 0), ("y", 1)):
                if d in c.directions:
                    worst_contact = max(worst_contact, float(np.max(np.abs(pts[axis, :, j] - start[axis]))))
    first, last = plan.phases[0], plan.phases[-1]
    periodicity = max(float(np.max(np.abs(first.q[:, 0] - last.q[:, -1]))),
                      float(np.max(np.abs(first.qd[:, 0] - last.qd[:, -1]))))
    toe_off_vy = float(np.asarray(m.point_velocities(first.q[:, 0], first.qd[:, 0]))[1, POINT_NAMES.index("swing_toe")])
    return {
        "max_dynamics_residual": worst_res / worst_scale,
        "max_dynamics_residual_abs": worst_res,
        "max_constraint_violation": collocation_violation,
        "max_path_violation_between_points": worst_ineq,
        "max_zmp_outside_support_m": worst_zmp_out,
        "max_contact_drift_m": worst_contact,
        "periodicity_error": periodicity,
        "toe_off_toe_vertical_velocity_m_s": toe_off_vy,
    }
