"""GaitPlan: a solved step you sample by time, with its metrics, solver stats and verification figures.

Time runs over one step, t in [0, T]: SSP from toe-off, heel strike at T_SSP, then the DSP phase(s).
Positions are in the step frame: origin at the SSP support heel, x forward, y up (the DSP phases are
solved in the frame of the new support heel, one step length ahead, and shifted back here).
Legs are named by their role in the SSP: leg "a" supports, leg "b" swings and lands at heel strike.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .config import VerificationThresholds
from .gaits import Gait, Phase, free_coordinates, relabel_point
from .model import JOINT_MATRIX, JOINT_OFFSET, POINT_NAMES, RELABEL, BipedModel, Contact
from .stability import signed_margin, transition_margin
from .transcription import Mesh

# Output joints, per physical leg, hip -> ankle: indices into the model's joint vector
# (support_ankle, support_knee, support_hip, swing_hip, swing_knee, swing_ankle).
LEG_JOINT_NAMES = ("a_hip", "a_knee", "a_ankle", "b_hip", "b_knee", "b_ankle")
_MODEL_TO_LEG = np.array([2, 1, 0, 3, 4, 5])
FOOT_FORCE_NAMES = ("a_heel_fx", "a_heel_fy", "a_toe_fx", "a_toe_fy",
                    "b_heel_fx", "b_heel_fy", "b_toe_fx", "b_toe_fy")
DEFAULT_THRESHOLDS = VerificationThresholds()


@dataclass(frozen=True)
class PhaseTrajectory:
    """Solved values of one phase at its 2N + 1 collocation points (phase labelling and frame)."""

    phase: Phase
    t_start: float
    duration: float
    fractions: np.ndarray  # each interval's fraction of the phase duration (the mesh; sums to 1)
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
        return len(self.fractions)

    @property
    def knots(self) -> np.ndarray:
        """Interval ends in phase time (s), N + 1 values from 0 to the duration."""
        knots = np.concatenate([[0.0], np.cumsum(self.fractions)]) * self.duration
        knots[-1] = self.duration
        return knots

    def interval_of(self, t_local: np.ndarray) -> np.ndarray:
        """Index of the interval holding each phase time (the last interval holds the phase end)."""
        return np.clip(np.searchsorted(self.knots, t_local, side="right") - 1, 0, self.n_intervals - 1)

    def interpolate(self, t_local: np.ndarray) -> dict[str, np.ndarray]:
        """Hermite-Simpson interpolants at phase times t_local (s): q, qd cubic; qdd, u, forces quadratic."""
        knots = self.knots
        k = self.interval_of(t_local)
        h = knots[k + 1] - knots[k]
        s = np.clip((t_local - knots[k]) / h, 0.0, 1.0)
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
    com: np.ndarray  # (2, n) m, step frame: centre of mass of the whole robot
    clearance_floor: np.ndarray  # (n,) m: the clearance curve f(t) of eq. 26 in SSP phases, NaN elsewhere
    # The base (hip, torso pitch about +y as in the base pose): x, z rates (m/s) and pitch rate (rad/s) ...
    base_velocity: np.ndarray  # (3, n)
    base_acceleration: np.ndarray  # (3, n) ... and their accelerations (m/s^2, rad/s^2)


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
    rounds: int = 1  # solves on successive meshes (1 = no refinement)
    round_iterations: tuple[int, ...] = ()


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
    verification_failures: tuple[str, ...] = ()
    # NLP rows tightened at the collocation points while it was solved (family -> rad or rad/s; Planner.plan)
    bound_backoff: dict[str, float] = field(default_factory=dict)

    @property
    def mesh(self) -> Mesh:
        """The collocation mesh the plan was solved on."""
        return Mesh(tuple(ph.fractions for ph in self.phases))

    @property
    def intervals_per_phase(self) -> tuple[int, ...]:
        return tuple(ph.n_intervals for ph in self.phases)

    @property
    def period_s(self) -> float:
        return self.phases[-1].t_end

    @property
    def phase_boundaries_s(self) -> list[float]:
        return [p.t_start for p in self.phases] + [self.period_s]

    @property
    def t_dsp1_s(self) -> float:
        return next((p.duration for p in self.phases if p.phase.name == "dsp1"), float("nan"))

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
            ("energy", n), ("com", (2, n)), ("floor", n), ("hip_v", (2, n)), ("hip_a", (2, n)))}
        m = self.model
        for i, ph in enumerate(self.phases):
            sel = np.nonzero(idx == i)[0]
            if sel.size == 0:
                continue
            t_local = np.clip(t[sel] - ph.t_start, 0.0, ph.duration)
            v = ph.interpolate(t_local)
            k = sel.size
            zmp = np.asarray(mapped(m.zmp, k)(v["q"], v["qd"], v["qdd"])[0]).ravel()
            pts = np.asarray(mapped(m.points, k)(v["q"])).reshape(2, k, 10).transpose(0, 2, 1)
            names = list(POINT_NAMES)
            a = pts[0, names.index(ph.phase.support_polygon[0])]
            b = pts[0, names.index(ph.phase.support_polygon[1])]
            lo, hi = np.minimum(a, b), np.maximum(a, b)  # the hull (feet overlap in x for steps shorter than the foot)
            out["zmp_des"][sel] = ph.zmp_desired(t_local) + ph.frame_offset_x
            relabel = RELABEL if ph.swapped else np.eye(7)
            q_a = relabel @ v["q"]
            out["q"][:, sel], out["qd"][:, sel] = q_a, relabel @ v["qd"]
            out["qdd"][:, sel] = relabel @ v["qdd"]
            out["u"][:, sel] = v["u"][::-1] if ph.swapped else v["u"]
            out["forces"][:, sel] = self._foot_forces(ph, v["forces"])
            out["zmp"][sel] = zmp + ph.frame_offset_x
            out["energy"][sel] = np.asarray(mapped(m.energy, k)(v["q"], v["qd"])).ravel()
            hip_v, hip_a = mapped(m.hip_motion, k)(v["q"], v["qd"], v["qdd"])
            out["hip_v"][:, sel], out["hip_a"][:, sel] = np.asarray(hip_v), np.asarray(hip_a)
            coms = np.asarray(mapped(m.link_coms, k)(v["q"])).reshape(2, k, 7)
            masses = self._link_masses()
            out["com"][:, sel] = coms @ masses / masses.sum() + np.array([[ph.frame_offset_x], [0.0]])
            out["floor"][sel] = (self._clearance_floor(t_local, ph) if ph.phase.swing_clearance else np.nan)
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
            mechanical_energy_j=out["energy"], com=out["com"], clearance_floor=out["floor"],
            base_velocity=np.vstack([out["hip_v"], -out["qd"][3]]),
            base_acceleration=np.vstack([out["hip_a"], -out["qdd"][3]]))

    def _link_masses(self) -> np.ndarray:
        """Masses of the seven links in model order (kg)."""
        r = self.model.robot
        leg = [r.foot.mass_kg, r.tibia.mass_kg, r.femur.mass_kg]
        return np.array(leg + [r.torso.mass_kg] + leg[::-1])

    def _clearance_floor(self, t_local: np.ndarray, ph: PhaseTrajectory) -> np.ndarray:
        """Eq. 26's f(t) over the SSP (m): h (t (t - T_SSP) / ((T_SSP / 2)(T_SSP / 2 - T_SSP)))^2."""
        t_ssp, h = ph.group_duration, float(self.request.clearance_height_m)
        return h * (t_local * (t_local - t_ssp) / ((t_ssp / 2) * (t_ssp / 2 - t_ssp))) ** 2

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
            "intervals_per_phase": list(self.intervals_per_phase), "mesh_rounds": self.solver.rounds,
            "round_iterations": list(self.solver.round_iterations), "verified": not self.verification_failures,
        }
        out.update(self.metrics)
        out.update(self.verification)
        return out


_MAPPED: dict[tuple[int, int], tuple[ca.Function, ca.Function]] = {}
_MAPPED_LOCK = threading.Lock()


def mapped(fn: ca.Function, k: int) -> ca.Function:
    """fn.map(k), built once per (function, k) (a map costs ~0.2 ms to build; dense grids repeat their k)."""
    key = (id(fn), k)
    hit = _MAPPED.get(key)
    if hit is None or hit[0] is not fn:
        with _MAPPED_LOCK:
            if len(_MAPPED) > 512:
                _MAPPED.clear()
            hit = _MAPPED[key] = (fn, fn.map(k))  # the function itself is kept: its id is not reused
    return hit[1]


def _quadratic_coefficients(a: np.ndarray) -> np.ndarray:
    """Per interval, f0 + b s + c s^2 through the knot, midpoint and knot values: (rows, N, 3)."""
    f0, fm, f1 = a[:, 0:-1:2], a[:, 1::2], a[:, 2::2]
    return np.stack([f0, -3 * f0 + 4 * fm - f1, 2 * f0 - 4 * fm + 2 * f1], axis=-1)


def mechanical_work(plan: GaitPlan) -> float:
    """Integral of sum_j |u_j * joint rate_j| dt over the step (J), exact for the interpolants.

    Per interval the torque is quadratic and the joint rate cubic in s = (t - t_k) / h, so each joint's
    power is a quintic; its roots in (0, 1) (sign changes on a 64-cell grid, refined by Newton) split the
    interval into pieces of one sign, each integrated exactly with the antiderivative.
    """
    polys = []  # ascending coefficients in s of each (interval, joint) power, already times h
    i0 = slice(0, -1, 2)
    for ph in plan.phases:
        h = np.diff(ph.knots)
        u = _quadratic_coefficients(ph.u)  # (6, N, 3)
        acc = _quadratic_coefficients(JOINT_MATRIX @ ph.qdd)  # joint accelerations (6, N, 3)
        rate0 = (JOINT_MATRIX @ ph.qd)[:, i0]
        rate = np.stack([rate0, h * acc[..., 0], h * acc[..., 1] / 2, h * acc[..., 2] / 3], axis=-1)
        power = np.zeros(u.shape[:2] + (6,))
        for a in range(3):
            for b in range(4):
                power[..., a + b] += u[..., a] * rate[..., b]
        polys.append((power * h[None, :, None]).reshape(-1, 6))
    c = np.concatenate(polys)
    anti = np.concatenate([np.zeros((len(c), 1)), c / np.arange(1, 7)], axis=1)  # P(s), P(0) = 0
    grid = np.linspace(0.0, 1.0, 65)

    def val(coeffs: np.ndarray, x: np.ndarray) -> np.ndarray:  # Horner, per row
        out = np.broadcast_to(coeffs[:, -1:], x.shape).copy()
        for j in range(coeffs.shape[1] - 2, -1, -1):
            out = out * x + coeffs[:, j:j + 1]
        return out

    g = np.broadcast_to(grid, (len(c), grid.size))
    pv = val(c, g)
    lo, hi, plo, phi = g[:, :-1], g[:, 1:], pv[:, :-1], pv[:, 1:]
    change = plo * phi < 0
    root = np.where(change, lo - plo * (hi - lo) / np.where(change, phi - plo, 1.0), lo)
    deriv = c[:, 1:] * np.arange(1, 6)
    for _ in range(4):  # Newton, kept inside the cell
        step = val(c, root) / np.where(np.abs(val(deriv, root)) > 0, val(deriv, root), 1.0)
        root = np.where(change, np.clip(root - step, lo, hi), lo)
    a_lo, a_root, a_hi = val(anti, lo), val(anti, root), val(anti, hi)
    return float(np.sum(np.abs(a_root - a_lo) + np.abs(a_hi - a_root)))


METRIC_NAMES = frozenset({
    "t_dsp1_s", "torque_squared", "energy_j", "cost_of_transport", "peak_torque_n_m", "transition_margin_m",
    "min_margin_m", "hip_height_min_m", "hip_height_max_m", "zmp_tracking_rms_m", "ssp_start_zmp_x_m",
    "dsp_end_zmp_x_m"})  # the keys of compute_metrics (stored metrics with other keys are recomputed)


def compute_metrics(plan: GaitPlan, thresholds: VerificationThresholds = DEFAULT_THRESHOLDS) -> dict[str, float]:
    """Energy and stability figures of a plan (ZMP figures on the dense grid, work exact)."""
    m = plan.model
    t = dense_times(plan, thresholds)
    smp = plan.sample(t)
    work = mechanical_work(plan)
    torque_sq = 0.0
    for ph in plan.phases:  # Simpson, as in the objective
        usq = (ph.u**2).sum(axis=0)
        h = np.diff(ph.knots)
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
    step = plan.request.landing_distance_m
    return {
        "t_dsp1_s": plan.t_dsp1_s,
        "torque_squared": torque_sq,
        "energy_j": work,
        "cost_of_transport": work / (m.body_weight_n * step) if step > 0 else float("nan"),
        "peak_torque_n_m": float(np.max(np.abs(smp.joint_torques))),
        "transition_margin_m": trans,
        "min_margin_m": float(np.min(margin)),
        "hip_height_min_m": float(hip_y.min()),
        "hip_height_max_m": float(hip_y.max()),
        "zmp_tracking_rms_m": float(np.sqrt(np.mean((smp.zmp_x - smp.zmp_desired_x) ** 2))),
        "ssp_start_zmp_x_m": float(right.zmp_x[0]),
        "dsp_end_zmp_x_m": float(left.zmp_x[0] - shift),
    }


def phase_dense_times(ph: PhaseTrajectory, thresholds: VerificationThresholds = DEFAULT_THRESHOLDS) -> np.ndarray:
    """Dense phase times (s): per interval at least dense_samples_per_interval cells, none longer than
    dense_max_spacing_s; interval ends included."""
    knots = ph.knots
    parts = []
    for a, b in zip(knots[:-1], knots[1:]):
        cells = max(thresholds.dense_samples_per_interval, int(np.ceil((b - a) / thresholds.dense_max_spacing_s)))
        parts.append(np.linspace(a, b, cells + 1)[:-1])
    parts.append([ph.duration])
    return np.concatenate(parts)


def dense_times(plan: GaitPlan, thresholds: VerificationThresholds = DEFAULT_THRESHOLDS) -> np.ndarray:
    """The dense verification grid over the whole step (s), phase ends included."""
    parts = [ph.t_start + phase_dense_times(ph, thresholds) for ph in plan.phases]
    return np.unique(np.clip(np.concatenate(parts), 0.0, plan.period_s))


# Path-inequality rows (transcription) -> the threshold that bounds their violation on the dense grid.
INEQUALITY_TOLERANCES = {
    "joint_limit": "joint_position_tolerance_rad", "joint_velocity_limit": "joint_velocity_tolerance_rad_s",
    "friction_cone": "force_tolerance_body_weights", "zmp_in_support_polygon": "zmp_outside_support_m",
"swing_clearance": "distance_tolerance_m",
    "above_ground": "distance_tolerance_m", "landing_cone": "distance_tolerance_m",
}
# Figure reported for each inequality kind (the largest violation, in the row's own unit).
INEQUALITY_FIGURES = {
    "joint_limit": "max_joint_position_violation_rad", "joint_velocity_limit": "max_joint_velocity_violation_rad_s",
    "friction_cone": "max_friction_violation_body_weights", "zmp_in_support_polygon": "max_zmp_outside_support_m",
"swing_clearance": "max_clearance_violation_m",
    "above_ground": "max_clearance_violation_m", "landing_cone": "max_landing_cone_violation_m",
}


@dataclass
class Verification:
    """Outcome of the verification gate: figures, failing checks, and per-interval errors for refinement.

    interval_errors[i][k] is the worst local figure in interval k of phase i divided by its threshold
    (<= 1 passes); global figures (periodicity, collocation violation) are not attributed to intervals.
    """

    figures: dict[str, float]
    failures: tuple[str, ...]
    interval_errors: list[np.ndarray]

    @property
    def passed(self) -> bool:
        return not self.failures


def boundary_error(plan: GaitPlan) -> float:
    """How far a step's ends are from where they must be (rad, rad/s, rad/s^2). Periodic: start state = end
    state. A walk's transient step: a standing end at rest (all seven rates and accelerations zero), a given end
    state in the coordinates its phase leaves free (gaits.free_coordinates; the others are held by the contacts,
    whose drift the gate checks); a start in all seven."""
    first, last = plan.phases[0], plan.phases[-1]
    if plan.gait.kind == "periodic":
        return max(float(np.max(np.abs(first.q[:, 0] - last.q[:, -1]))),
                   float(np.max(np.abs(first.qd[:, 0] - last.qd[:, -1]))))
    errors = []
    for ph, col, state in ((first, 0, plan.request.start_state), (last, -1, plan.request.end_state)):
        if state is None:  # standing: at rest
            errors += [np.abs(ph.qd[:, col]), np.abs(ph.qdd[:, col])]
        else:
            free = list(range(7)) if col == 0 else list(free_coordinates(ph.phase))
            target = np.asarray(state, float)
            errors += [np.abs(ph.q[free, col] - target[free]), np.abs(ph.qd[free, col] - target[[7 + i for i in free]])]
    return float(max(e.max() for e in errors))


def friction_ratio_excess(ph: PhaseTrajectory, lam: np.ndarray, mu: float, th: VerificationThresholds
                          ) -> np.ndarray:
    """Per sample, the largest relative excess of a foot's friction ratio over mu, |F_x| / (mu F_y) - 1 (>= 0),
    over the feet that carry more than th.friction_ratio_min_normal_body_weights (lam: forces in body weights)."""
    names = ph.phase.force_names
    excess = np.zeros(lam.shape[1])
    for side in ("support", "swing"):
        fx = [i for i, n in enumerate(names) if n.startswith(side) and n.endswith("_fx")]
        fy = [i for i, n in enumerate(names) if n.startswith(side) and n.endswith("_fy")]
        if not fx:
            continue
        normal = lam[fy].sum(axis=0)
        loaded = normal > th.friction_ratio_min_normal_body_weights
        ratio = np.abs(lam[fx].sum(axis=0)) / np.where(loaded, mu * normal, 1.0)
        excess = np.maximum(excess, np.where(loaded, np.maximum(ratio - 1.0, 0.0), 0.0))
    return excess


def consistent_residual(m: BipedModel, contacts: tuple[Contact, ...], v: dict[str, np.ndarray]
                        ) -> tuple[np.ndarray, float]:
    """The equations of motion's residual (9 x k, N and N m) of the motion the samples publish, judged from its
    kinematics rather than from the NLP's contact variables: the published accelerations are replaced by the
    nearest ones, in the mass matrix's metric, that give every point in contact zero acceleration (Gauss's
    principle: the motion the contacts would make of them), qdd - M^-1 J^T (J M^-1 J^T)^-1 a_c, and that change
    stays in the residual (M times it). A sample whose contacts accelerate (a motion the ground does not allow,
    which an inverse dynamics of the recorded motion sees) fails the dynamics check even when the NLP's own forces
    balance it. Also the largest contact-point acceleration a_c of the samples (m/s^2)."""
    k = v["q"].shape[1]
    res, acc, _, _ = (np.asarray(out) for out in mapped(m.eom_residual(contacts), k)(
        v["q"], v["qd"], v["qdd"], v["u"], v["forces"]))
    if acc.size == 0:
        return res, 0.0
    rows = acc.shape[0]
    jac = np.asarray(mapped(m.contact_jacobian_pinned(contacts), k)(v["q"])).reshape(rows, k, 7).transpose(1, 0, 2)
    mass9 = np.asarray(mapped(m.mass_matrix_floating, k)(v["q"])).reshape(9, k, 9).transpose(1, 0, 2)
    minv_jt = np.linalg.solve(mass9[:, 2:, 2:], jac.transpose(0, 2, 1))  # k x 7 x rows
    dqdd = (minv_jt @ np.linalg.solve(jac @ minv_jt, acc.T[:, :, None]))[:, :, 0]  # k x 7
    correction = np.einsum("kij,kj->ik", mass9[:, :, 2:], dqdd)  # 9 x k
    return res - correction, float(np.max(np.abs(acc)))


def verify(plan: GaitPlan, path_functions: dict[str, ca.Function], p: np.ndarray, collocation_violation: float,
           thresholds: VerificationThresholds = DEFAULT_THRESHOLDS) -> Verification:
    """The verification gate on the dense resampling of every phase's interpolants.

    p: the request's NLP parameters (speed, step length, weight, clearance). Checks the equations of
    motion (residual relative to the largest generalized-force term over the step), every path inequality
    of the transcription, unilateral forces and the effort limit, contact drift, periodicity, and the NLP
    constraints at the collocation points.
    """
    m, th = plan.model, thresholds
    bw = m.body_weight_n
    effort = m.robot.joint_limits.effort_n_m
    figures = {name: 0.0 for name in set(INEQUALITY_FIGURES.values())}
    figures.update(max_unilateral_violation_body_weights=0.0, max_effort_violation_n_m=0.0, max_contact_drift_m=0.0,
                   max_path_violation_between_points=0.0, max_contact_acceleration_m_s2=0.0,
                   max_friction_ratio_excess=0.0, max_zmp_cop_gap_m=0.0)
    residuals, worst_scale, local = [], 0.0, []
    joint_errors, peak_effort = [], np.zeros(3)  # per phase (3 kinds x k) N m; per kind over the step (N m)
    for ph in plan.phases:
        fn = path_functions[ph.phase.name]
        t_local = phase_dense_times(ph, th)
        # (the rows' own time is the phase's; a nanosecond after, so that rounding cannot put it before the onset)
        onsets = [f * ph.group_duration + 1e-9 for f in getattr(fn, "switch_fractions", ())]
        onsets = [t for t in onsets if 0.0 < t < ph.duration]
        if onsets:  # a row that switches on inside an interval is judged from its onset
            t_local = np.unique(np.concatenate([t_local, onsets]))
        k = t_local.size
        v = ph.interpolate(t_local)
        _, ineq, _, _, _ = mapped(fn, k)(v["q"], v["qd"], v["qdd"], v["u"], v["forces"] / bw, t_local,
                                      ph.group_offset + t_local, np.full(k, ph.group_duration),
                                      np.repeat(np.asarray(p)[:, None], k, axis=1))
        ineq = np.asarray(ineq)
        ratio = np.zeros(k)  # worst violation / tolerance at each sample
        for row, name in enumerate(fn.ineq_names):
            violation = np.maximum(-ineq[row], 0.0)
            key = INEQUALITY_FIGURES[name]
            figures[key] = max(figures[key], float(violation.max()))
            figures["max_path_violation_between_points"] = max(figures["max_path_violation_between_points"],
                                                               figures[key])
            ratio = np.maximum(ratio, violation / getattr(th, INEQUALITY_TOLERANCES[name]))
        # Reported, not yet a check: the shipped library's periodic plans exceed it (docs/model.md, the gate).
        ratio_excess = friction_ratio_excess(ph, v["forces"] / bw, float(p[4]), th)
        figures["max_friction_ratio_excess"] = max(figures["max_friction_ratio_excess"], float(ratio_excess.max()))
        normal_rows = [i for i, n in enumerate(ph.phase.force_names) if n.endswith("_fy")]
        unilateral = np.max(np.maximum(-v["forces"][normal_rows] / bw, 0.0), axis=0)
        over_effort = np.max(np.maximum(np.abs(v["u"]) - effort, 0.0), axis=0)
        figures["max_unilateral_violation_body_weights"] = max(figures["max_unilateral_violation_body_weights"],
                                                               float(unilateral.max()))
        figures["max_effort_violation_n_m"] = max(figures["max_effort_violation_n_m"], float(over_effort.max()))
        ratio = np.maximum(ratio, np.maximum(unilateral / th.force_tolerance_body_weights,
                                             over_effort / th.effort_tolerance_n_m))
        # Contact points held where they are at the phase start (drift between collocation points).
        pts = np.asarray(mapped(m.points, k)(v["q"])).reshape(2, k, 10)
        drift = np.zeros(k)
        for c in ph.phase.contacts:
            j = POINT_NAMES.index(c.point)
            for axis, d in enumerate("xy"):
                if d in c.directions:
                    drift = np.maximum(drift, np.abs(pts[axis, :, j] - pts[axis, 0, j]))
        figures["max_contact_drift_m"] = max(figures["max_contact_drift_m"], float(drift.max()))
        ratio = np.maximum(ratio, drift / th.contact_drift_m)
        # The published ZMP (eq. 21, of the motion) against the centre of pressure of the published forces.
        zmp = np.asarray(mapped(m.zmp, k)(v["q"], v["qd"], v["qdd"])[0]).ravel()
        normal = [(row, POINT_NAMES.index(name.rsplit("_", 1)[0])) for row, name in enumerate(ph.phase.force_names)
                  if name.endswith("_fy")]
        fz = v["forces"][[row for row, _ in normal]]
        cop = np.sum(pts[0][:, [j for _, j in normal]].T * fz, axis=0) / np.sum(fz, axis=0)
        gap = np.abs(cop - zmp)
        figures["max_zmp_cop_gap_m"] = max(figures["max_zmp_cop_gap_m"], float(gap.max()))
        ratio = np.maximum(ratio, gap / th.zmp_cop_gap_m)
        res, contact_acc = consistent_residual(m, ph.phase.contacts, v)
        figures["max_contact_acceleration_m_s2"] = max(figures["max_contact_acceleration_m_s2"], contact_acc)
        residuals.append(np.max(np.abs(res), axis=0))
        # The same residual in the bag's coordinates: its joint rows are the torques an inverse dynamics of the bag
        # would find missing (per joint kind: hip, knee, ankle, both legs).
        bag_t = np.asarray(mapped(m.bag_coordinates_jacobian, k)(v["q"])).reshape(9, k, 9).transpose(1, 0, 2)
        missing = np.abs(np.linalg.solve(bag_t.transpose(0, 2, 1), res.T[:, :, None])[:, 3:, 0].T)[_MODEL_TO_LEG]
        efforts = np.abs(v["u"])[_MODEL_TO_LEG]
        joint_errors.append(np.maximum(missing[:3], missing[3:]))
        peak_effort = np.maximum(peak_effort, np.maximum(efforts[:3], efforts[3:]).max(axis=1))
        worst_scale = max(worst_scale, float(np.max(np.asarray(mapped(m.eom_scale_terms, k)(v["q"], v["qd"], v["qdd"],
                                                                                         v["u"])))))
        local.append((ph, t_local, ratio))
    interval_errors = []
    effort_share = 0.0
    for (ph, t_local, ratio), res, missing in zip(local, residuals, joint_errors):
        share = np.max(missing / np.maximum(peak_effort, 1e-9)[:, None], axis=0)
        effort_share = max(effort_share, float(share.max()))
        ratio = np.maximum(ratio, np.maximum(res / worst_scale / th.dynamics_residual_rel,
                                             share / th.effort_residual_share))
        idx = ph.interval_of(t_local)
        errors = np.zeros(ph.n_intervals)
        np.maximum.at(errors, idx, ratio)
        # A sample on a knot belongs to both intervals it bounds.
        on_knot = np.isin(t_local, ph.knots[1:-1])
        np.maximum.at(errors, np.maximum(idx[on_knot] - 1, 0), ratio[on_knot])
        interval_errors.append(errors)
    first = plan.phases[0]
    worst_res = max(float(r.max()) for r in residuals)
    closure = "periodicity_error" if plan.gait.kind == "periodic" else "boundary_error"
    figures.update(
        max_dynamics_residual=worst_res / worst_scale, max_dynamics_residual_abs=worst_res,
        max_effort_residual_share=effort_share,
        max_constraint_violation=collocation_violation,
        **{closure: boundary_error(plan)},
        **({"end_acceleration_rad_s2": float(np.max(np.abs(plan.phases[-1].qdd[:, -1])))}
           if plan.gait.ends_standing else {}),
        toe_off_toe_vertical_velocity_m_s=float(np.asarray(m.point_velocities(first.q[:, 0], first.qd[:, 0]))[
            1, POINT_NAMES.index("swing_toe")]),
        max_path_violation_ratio=float(max(e.max() for e in interval_errors)),
    )
    checks = (
        ("max_dynamics_residual", th.dynamics_residual_rel, "dynamics residual (relative)"),
        ("max_effort_residual_share", th.effort_residual_share, "effort residual (share of the joint's peak)"),
        ("max_friction_violation_body_weights", th.force_tolerance_body_weights, "friction cone (body weights)"),
        ("max_friction_ratio_excess", th.friction_ratio_excess, "friction ratio over mu (relative)"),
        ("max_unilateral_violation_body_weights", th.force_tolerance_body_weights, "unilateral force (body weights)"),
        ("max_clearance_violation_m", th.distance_tolerance_m, "clearance / ground (m)"),
        ("max_joint_position_violation_rad", th.joint_position_tolerance_rad, "joint position limit (rad)"),
        ("max_joint_velocity_violation_rad_s", th.joint_velocity_tolerance_rad_s, "joint velocity limit (rad/s)"),
        ("max_effort_violation_n_m", th.effort_tolerance_n_m, "effort limit (N m)"),
        ("max_zmp_outside_support_m", th.zmp_outside_support_m, "ZMP outside the support polygon (m)"),
        ("max_zmp_cop_gap_m", th.zmp_cop_gap_m, "ZMP off the centre of pressure (m)"),
        ("max_landing_cone_violation_m", th.distance_tolerance_m, "landing cone (m)"),
        ("max_contact_drift_m", th.contact_drift_m, "contact drift (m)"),
        (closure, th.periodicity, "periodicity" if closure == "periodicity_error" else "boundary states"),
        ("max_constraint_violation", th.collocation_violation, "constraints at collocation points"),
    )
    failures = tuple(f"{label} {figures[key]:.3g} > {limit:.3g}" for key, limit, label in checks
                     if not figures[key] <= limit)
    return Verification(figures, failures, interval_errors)
