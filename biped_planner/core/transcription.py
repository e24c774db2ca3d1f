"""Multiphase Hermite-Simpson transcription of one gait, built once and reused for every request.

Per phase: N intervals, 2N + 1 points (knots and midpoints, separated form), at each point the state
(q, qd), the acceleration qdd, the torques u and the contact forces lam (in body weights). At every
point: equations of motion, contact acceleration of every non-root contact, and the path inequalities.
Request values (speed, step length, weight, clearance) and the mesh (each interval's fraction of its
phase) are NLP parameters, so one NLP per gait and interval counts serves every request and every mesh
of those counts; request-dependent bounds (phase durations) are numbers passed at solve time.

A transient step of a walk (Gait.kind initiation / transition / termination) is the same loop over its
phases with boundary conditions in place of periodicity: a standing end (at rest, qd = qdd = 0, both feet
flat side by side) or a fixed state (q, qd of the neighbouring periodic plan at toe-off: NLP parameters).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .config import PlannerParams, ProfileParams
from .gaits import Gait, Phase, free_coordinates, touchdown_contacts
from .model import JOINT_KINDS, JOINT_MATRIX, JOINT_OFFSET, N_Q, RELABEL, ROOT_CONTACT, BipedModel, Contact
from .request import PlanRequest

# Per-point parameters of the path functions: the request's values and the friction coefficient of the
# cones (the NLP's is backed off from mu, the verification's is mu).
# landing_m: where the swing heel lands ahead of the support heel (the step length, but 0 for a walk's last
# step, which brings the feet side by side).
PARAM_NAMES = ("speed_m_s", "step_length_m", "weight", "clearance_height_m", "friction_coefficient", "landing_m")
# A fixed boundary state of a transient step: q and qd (rad, rad/s), the step's own frame.
BOUNDARY_SIZE = 2 * N_Q
POINT_BLOCKS = ("q", "qd", "qdd", "u", "lam")
# Typical magnitudes (rad, rad/s, rad/s^2, N m, body weights): the NLP sees value / scale. Measured on the
# paper case: three-phase 105 -> 85 iterations, two-phase unchanged (docs/benchmark.md).
VARIABLE_SCALES = {"q": 1.0, "qd": 5.0, "qdd": 50.0, "u": 20.0, "lam": 1.0}


class Layout:
    """Named blocks of a flat symbolic vector; decoding goes by name, never by raw strides."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.blocks: dict[str, tuple[int, int, int]] = {}
        self.scales: dict[str, float] = {}
        self._parts: list[ca.SX] = []
        self.size = 0

    def add(self, name: str, rows: int, cols: int = 1, scale: float = 1.0) -> ca.SX:
        """A block of variables; the NLP sees value / scale (so scaled variables are O(1))."""
        sym = ca.SX.sym(f"{self.prefix}{name}", rows, cols)
        self.blocks[name] = (self.size, rows, cols)
        self.scales[name] = scale
        self._parts.append(ca.vec(sym))
        self.size += rows * cols
        return sym * scale

    def vector(self) -> ca.SX:
        return ca.vertcat(*self._parts)

    def get(self, flat: np.ndarray, name: str) -> np.ndarray:
        """Physical values of a block from the NLP vector."""
        off, rows, cols = self.blocks[name]
        return self.scales[name] * np.asarray(flat[off:off + rows * cols]).reshape((rows, cols), order="F")

    def put(self, flat: np.ndarray, name: str, value: np.ndarray | float) -> None:
        """Write physical values of a block into the NLP vector."""
        off, rows, cols = self.blocks[name]
        flat[off:off + rows * cols] = (np.broadcast_to(value, (rows, cols)).reshape(-1, order="F")
                                       / self.scales[name])


@dataclass
class ConstraintBlock:
    name: str
    size: int
    kind: str  # "eq" (= 0) or "ineq" (>= 0)
    upper: np.ndarray | None = None  # "ineq" rows: upper bounds (default +inf), a range row in one NLP row


@dataclass(frozen=True)
class Mesh:
    """Collocation mesh: per phase, each interval's fraction of the phase duration (each sums to 1)."""

    fractions: tuple[np.ndarray, ...]

    @staticmethod
    def uniform(counts: tuple[int, ...]) -> Mesh:
        return Mesh(tuple(np.full(n, 1.0 / n) for n in counts))

    @property
    def counts(self) -> tuple[int, ...]:
        return tuple(len(f) for f in self.fractions)

    def point_fractions(self, phase_index: int) -> np.ndarray:
        """Times of the 2N + 1 points (knots and midpoints) as fractions of the phase duration."""
        return point_fractions(self.fractions[phase_index])

    def vector(self) -> list[float]:
        return [float(v) for f in self.fractions for v in f]

    def resampled(self, counts: tuple[int, ...]) -> Mesh:
        """The same density of knots with other interval counts (knots placed uniformly in interval index)."""
        out = []
        for f, n in zip(self.fractions, counts):
            if n == len(f):
                out.append(np.asarray(f, float))
                continue
            knots = np.concatenate([[0.0], np.cumsum(f)])
            new = np.interp(np.linspace(0.0, len(f), n + 1), np.arange(len(f) + 1), knots)
            new[0], new[-1] = 0.0, 1.0
            out.append(np.diff(new))
        return Mesh(tuple(out))


def point_fractions(fractions: np.ndarray) -> np.ndarray:
    """Knots and midpoints (2N + 1 values in [0, 1]) of intervals with the given fractions."""
    knots = np.concatenate([[0.0], np.cumsum(fractions)])
    knots[-1] = 1.0
    out = np.empty(2 * len(fractions) + 1)
    out[0::2] = knots
    out[1::2] = 0.5 * (knots[:-1] + knots[1:])
    return out


# Rows held on the whole interval, not only at its points: linear in the forces (quadratic between knot, midpoint
# and knot), a row is >= 0 all over an interval when its quadratic's Bernstein coefficients are (convex hull), and
# those are the knot values and 2 g_m - (g_0 + g_1) / 2. The NLP's midpoint row is that middle coefficient (which
# implies g_m >= 0), so the friction cones hold between collocation points with the same row count.
WHOLE_INTERVAL_ROWS = ("friction_cone",)


def between_points_rows(ineq: ca.SX, fn: ca.Function) -> ca.SX:
    """A phase's path inequalities (rows x 2N + 1 points) with the midpoint columns of WHOLE_INTERVAL_ROWS replaced
    by their quadratic's middle Bernstein coefficient."""
    rows = [i for i, name in enumerate(fn.ineq_names) if name in WHOLE_INTERVAL_ROWS]
    if not rows or ineq.shape[1] < 3:
        return ineq
    if not fn.whole_interval_linear:
        raise ValueError(f"{fn.name()}: rows {WHOLE_INTERVAL_ROWS} must be linear in the point's variables")
    npts = ineq.shape[1]
    k0, km, k1 = list(range(0, npts - 1, 2)), list(range(1, npts, 2)), list(range(2, npts, 2))
    out = ca.SX(ineq)
    out[rows, km] = 2 * ineq[rows, km] - 0.5 * (ineq[rows, k0] + ineq[rows, k1])
    return out


def point_time_matrix(n: int) -> np.ndarray:
    """(2n + 1) x n: the points' times as fractions of the phase, linear in the interval fractions (knots at the
    cumulated fractions, midpoints halfway): times = this @ fractions (point_fractions, symbolically)."""
    knots = np.vstack([np.zeros((1, n)), np.tril(np.ones((n, n)))])
    out = np.empty((2 * n + 1, n))
    out[0::2] = knots
    out[1::2] = 0.5 * (knots[:-1] + knots[1:])
    return out


def simpson_weight_matrix(n: int) -> np.ndarray:
    """(2n + 1) x n: each point's Simpson weight (times the phase duration) from the interval fractions: a running
    cost c integrates to T sum_j f_j (c_k + 4 c_m + c_k+1) / 6 = T (this @ fractions) . c."""
    out = np.zeros((2 * n + 1, n))
    for j in range(n):
        out[2 * j:2 * j + 3, j] += (1 / 6, 4 / 6, 1 / 6)
    return out


def stand_duration_bounds(gait: Gait, phase: Phase, params: PlannerParams) -> tuple[float, float]:
    """A standing phase's duration bounds (s): walk.termination_stand_duration_s for the one that ends a walk,
    else walk.stand_duration_s."""
    walk = params.walk
    return walk.termination_stand_duration_s if gait.ends_standing and phase is gait.phases[-1] \
        else walk.stand_duration_s


def clearance_curve(t: ca.SX, t_ssp: ca.SX, height: ca.SX) -> ca.SX:
    """Eq. 26: f(t) = h * (t (t - T_SSP) / ((T_SSP/2) (T_SSP/2 - T_SSP)))^2 (m)."""
    return height * (t * (t - t_ssp) / ((t_ssp / 2) * (t_ssp / 2 - t_ssp))) ** 2


class GaitTranscription:
    """The NLP of one gait; `solver` is created once."""

    def __init__(self, model: BipedModel, gait: Gait, params: PlannerParams,
                 counts: tuple[int, ...] | None = None, profile: ProfileParams | None = None) -> None:
        self.model, self.gait, self.params = model, gait, params
        self.profile = profile or ProfileParams()
        self.counts = counts or (params.intervals_per_phase,) * len(gait.phases)
        if len(self.counts) != len(gait.phases) or min(self.counts) < 2:
            raise ValueError(f"one interval count >= 2 per phase expected, got {self.counts}")
        self.layout = Layout(f"{gait.name}.")
        self.p_request = ca.SX.sym("p", len(PARAM_NAMES))
        self.p_mesh = [ca.SX.sym(f"mesh_{ph.name}", n) for ph, n in zip(gait.phases, self.counts)]
        # Boundary states of a transient step (start, end), each BOUNDARY_SIZE values; unused by a standing end.
        self.p_boundary = ca.SX.sym("boundary", 0 if gait.kind == "periodic" else 2 * BOUNDARY_SIZE)
        self.p = ca.vertcat(self.p_request, *self.p_mesh, self.p_boundary)
        self.constraint_blocks: list[ConstraintBlock] = []
        self._g: list[ca.SX] = []
        self.path_functions: dict[str, ca.Function] = {}
        self.path_inequalities: dict[str, ca.SX] = {}  # per phase: every gate inequality row x point (>= 0)
        self._build()

    # --- request-dependent timing -------------------------------------------------------------
    def group_durations(self, p: ca.SX | np.ndarray) -> dict[str, ca.SX]:
        """Durations of the SSP and DSP groups (s) from speed and step length. A standing phase's duration is
        its own (free within bounds): group_duration() gives it."""
        period = p[1] / p[0]
        t_dsp = self.params.dsp_fraction * period
        return {"ssp": period - t_dsp, "dsp": t_dsp}

    def group_duration(self, phase: Phase, p: ca.SX | np.ndarray, duration: ca.SX | float) -> ca.SX | float:
        """The duration of a phase's group (s): from the request's timing, or the phase's own when standing."""
        return duration if phase.group == "stand" else self.group_durations(p)[phase.group]

    def duration_bounds(self, request: PlanRequest) -> dict[str, tuple[float, float]]:
        """Numeric bounds (s) on each phase duration for a request."""
        groups = self.group_durations(np.array(self.param_vector(request)))
        out = {}
        for ph in self.gait.phases:
            if ph.group == "stand":
                out[ph.name] = stand_duration_bounds(self.gait, ph, self.params)
                continue
            lo, hi = ph.duration_fraction_bounds or (1.0, 1.0)
            out[ph.name] = (lo * float(groups[ph.group]), hi * float(groups[ph.group]))
        return out

    @staticmethod
    def param_vector(request: PlanRequest) -> list[float]:
        """The request's NLP parameters (speed, step length, weight, clearance)."""
        return [request.speed_m_s, request.step_length_m, float(request.weight),
                float(request.clearance_height_m)]

    def path_parameters(self, request: PlanRequest, friction_coefficient: float) -> np.ndarray:
        """The path functions' parameters (PARAM_NAMES) for a request and a friction coefficient."""
        return np.array(self.param_vector(request) + [friction_coefficient, request.landing_distance_m])

    def nlp_parameters(self, request: PlanRequest, mesh: Mesh) -> np.ndarray:
        """The whole NLP parameter vector: request values, the backed-off friction coefficient (cones hold
        between collocation points too), the mesh's interval fractions, then a transient step's boundary
        states."""
        if mesh.counts != self.counts:
            raise ValueError(f"mesh counts {mesh.counts} do not match this NLP's {self.counts}")
        mu = self.params.friction_coefficient * (1.0 - self.params.friction_backoff_fraction)
        return np.concatenate([self.path_parameters(request, mu), mesh.vector(), self.boundary_vector(request)])

    def boundary_vector(self, request: PlanRequest) -> np.ndarray:
        """A transient step's boundary states (start, then end; zeros for a standing end)."""
        if self.gait.kind == "periodic":
            return np.zeros(0)
        out = np.zeros(2 * BOUNDARY_SIZE)
        for i, state in enumerate((request.start_state, request.end_state)):
            if state is not None:
                out[i * BOUNDARY_SIZE:(i + 1) * BOUNDARY_SIZE] = state
        return out

    def nominal_contact_x(self, point: str, step_length: ca.SX | float) -> ca.SX | float:
        """Where a contact point sits (m, phase frame): support heel 0, support toe l_f, rear toe l_f - L."""
        lf = self.model.robot.foot.length_m
        return {"support_heel": 0.0, "support_toe": lf, "swing_toe": lf - step_length,
                "swing_heel": -step_length}[point]

    def zmp_reference_anchors(self, step_length: ca.SX | float) -> dict[str, tuple]:
        """(start, end) of the desired ZMP (m) over each group, in that group's frame; `step_length` is where the
        swing heel lands (landing_m). Standing: from / to the middle of the feet."""
        ssp = next(ph for ph in self.gait.phases if ph.group == "ssp")
        # The double support the SSP follows (a walk's last step has none: then the SSP's own polygon).
        last_dsp = next((ph for ph in reversed(self.gait.phases) if ph.group == "dsp"), ssp)
        nx = self.nominal_contact_x
        lo = ca.fmax(nx(last_dsp.support_polygon[0], step_length), nx(ssp.support_polygon[0], step_length))
        hi = ca.fmin(nx(last_dsp.support_polygon[1], step_length), nx(ssp.support_polygon[1], step_length))
        transition = lo + self.params.zmp_transition_fraction * (hi - lo)
        heel_strike_point = nx(ssp.support_polygon[1], step_length)  # the support toe
        middle = 0.5 * self.model.robot.foot.length_m
        return {"ssp": (transition, heel_strike_point),
                "dsp": (heel_strike_point - step_length, transition),
                # a walk's last step: to the middle of both flat feet, the swing foot's heel at the landing
                "stand": ((middle, transition) if self.gait.starts_standing
                          else (transition, middle + 0.5 * step_length))}

    # --- building ------------------------------------------------------------------------------
    def _add_constraint(self, name: str, expr: ca.SX, kind: str, upper: np.ndarray | None = None) -> None:
        expr = ca.vec(expr)
        if expr.numel() == 0:
            return
        self.constraint_blocks.append(ConstraintBlock(name, expr.numel(), kind, upper))
        self._g.append(expr)

    def _path_function(self, phase: Phase) -> ca.Function:
        """Per point: equalities (= 0), inequalities (>= 0) and the running cost, as one Function."""
        m, prm = self.model, self.params
        q, qd, qdd, u = m.q, m.qd, m.qdd, m.u
        n_force = len(phase.force_names)
        lam = ca.SX.sym("lam", n_force)  # body weights
        t_phase = ca.SX.sym("t_phase")  # time since the phase start (s)
        t_group = ca.SX.sym("t_group")  # time since the start of the phase's group (s)
        dur_group = ca.SX.sym("dur_group")
        p = ca.SX.sym("p", len(PARAM_NAMES))
        weight, clearance, mu = p[2], p[3], p[4]
        bw = m.body_weight_n
        forces = bw * lam

        residual, contact_acc, zmp, _ = m.eom_residual(phase.contacts)(q, qd, qdd, u, forces)
        # Per constrained direction of each non-root contact: its acceleration (m/s^2, contact_acc's rows in this
        # order); its position and velocity are set where the contact is made (linkage, boundary conditions).
        n_acc = contact_acc.shape[0]
        eqs = [residual / bw] + ([contact_acc] if n_acc else [])
        eq_names = ["dynamics"] * 9 + ["contact_acceleration"] * n_acc

        ineqs, ineq_names = [], []
        joints = ca.DM(JOINT_MATRIX) @ q + ca.DM(JOINT_OFFSET)
        # Two-sided limits of linear expressions: the gate checks both rows (>= 0); the NLP keeps the first of
        # each pair as one range row, 0 <= row <= width, and drops the second (one IPOPT slack, not two).
        range_widths: dict[int, float] = {}  # kept row -> width
        paired: set[int] = set()  # dropped rows

        def add_range(low_side: ca.SX, high_side: ca.SX, width: float, name: str) -> None:
            range_widths[len(ineqs)] = width
            paired.add(len(ineqs) + 1)
            ineqs.extend([low_side, high_side])
            ineq_names.extend([name] * 2)

        for j, kind in enumerate(JOINT_KINDS):
            lo, hi = m.robot.joint_limits.for_joint(kind)
            add_range(joints[j] - lo, hi - joints[j], hi - lo, "joint_limit")
        if phase.group == "stand":
            # Standing knees stay bent (planner.yaml walk.standing_knee_flexion_min_rad): a straight leg between
            # two resting ends is a singular chain, whose rest the contacts could not hold exactly.
            lo_knee = self.params.walk.standing_knee_flexion_min_rad
            for j, kind in enumerate(JOINT_KINDS):
                if kind == "knee":
                    ineqs.append(joints[j] - lo_knee)
                    ineq_names.append("joint_limit")
        joint_rates = ca.DM(JOINT_MATRIX) @ qd
        vmax = m.robot.joint_limits.velocity_rad_s
        for k in range(6):
            add_range(vmax - joint_rates[k], vmax + joint_rates[k], 2 * vmax, "joint_velocity_limit")
        # Friction cone (eq. 25) per foot in contact: |F_x| <= mu * sum F_y over that foot's contacts
        # (in body weights).
        names = phase.force_names
        for side in ("support", "swing"):
            fx = [lam[i] for i, n in enumerate(names) if n.startswith(side) and n.endswith("_fx")]
            fy = [lam[i] for i, n in enumerate(names) if n.startswith(side) and n.endswith("_fy")]
            if fx:
                normal = sum(fy)
                ineqs += [mu * normal - fx[0], mu * normal + fx[0]]
                ineq_names += ["friction_cone"] * 2
        # ZMP (eq. 21) inside the support polygon: the hull of its two contact points. A step shorter than the foot
        # puts the rear toe ahead of the front heel (the sagittal view of feet side by side overlaps in x).
        a = m.point_expr(phase.support_polygon[0])[0]
        b = m.point_expr(phase.support_polygon[1])[0]
        rear, front = ca.fmin(a, b), ca.fmax(a, b)
        ineqs += [zmp - rear, front - zmp]
        ineq_names += ["zmp_in_support_polygon"] * 2
        # Feet never below the ground; in SSP the swing toe and heel stay above f(t) (eq. 26).
        t_ssp = self.group_durations(p)["ssp"]
        floor = clearance_curve(t_phase, t_ssp, clearance) if phase.swing_clearance else 0.0
        for point in phase.airborne_points:
            y = m.point_expr(point)[1]
            is_swing_foot = point.startswith("swing_")
            ineqs.append(y - (floor if is_swing_foot else 0.0))
            ineq_names.append("swing_clearance" if (is_swing_foot and phase.swing_clearance) else "above_ground")
        # Profile: the landing cone over the late SSP, heel height >= |swing heel x speed| / rate (m).
        cone = self.profile.landing_cone_rate_1_s
        if phase.swing_clearance and cone > 0:
            heel = m.point_expr("swing_heel")
            heel_vx = (ca.jacobian(heel, q) @ qd)[0]
            late = t_phase >= self.profile.landing_cone_from_ssp_fraction * t_ssp
            ineqs += [ca.if_else(late, heel[1] - sign * heel_vx / cone, 1.0) for sign in (1, -1)]
            ineq_names += ["landing_cone"] * 2

        # Running cost (eq. 32): w * sum u^2 + (1 - w) * k_zmp * e * tanh(e / alpha), e = ZMP - ZMP_des.
        start, end = self.zmp_reference_anchors(p[5])[phase.group]
        zmp_des = start + (end - start) * t_group / dur_group
        err = zmp - zmp_des
        cost = (weight * ca.sumsqr(u)
                + (1 - weight) * prm.k_zmp * err * ca.tanh(err / prm.tanh_alpha_m))
        fn = ca.Function(
            f"path_{phase.name}", [q, qd, qdd, u, lam, t_phase, t_group, dur_group, p],
            ca.cse([ca.vertcat(*eqs), ca.vertcat(*ineqs), cost, zmp, zmp_des]),
            ["q", "qd", "qdd", "u", "lam", "t_phase", "t_group", "dur_group", "p"],
            ["eq", "ineq", "cost", "zmp", "zmp_des"])
        # Fractions of the group's duration where a row switches on (the landing cone's onset): the gate samples
        # there too, since the onset can fall inside a collocation interval.
        fn.switch_fractions = ((self.profile.landing_cone_from_ssp_fraction,)  # type: ignore[attr-defined]
                               if phase.swing_clearance and cone > 0 else ())
        fn.eq_names = eq_names  # type: ignore[attr-defined]
        # between_points_rows and the compiled derivatives rely on it (their Hessian is then zero)
        whole = ca.vertcat(*[row for row, name in zip(ineqs, ineq_names) if name in WHOLE_INTERVAL_ROWS])
        point_vars = ca.vertcat(q, qd, qdd, u, lam, t_phase, t_group, dur_group)
        fn.whole_interval_linear = (whole.numel() == 0  # type: ignore[attr-defined]
                                    or ca.jacobian(ca.jacobian(whole, point_vars), point_vars).nnz() == 0)
        fn.ineq_names = ineq_names  # type: ignore[attr-defined]
        # The NLP's rows of "ineq" (the paired rows dropped) and their upper bounds.
        fn.nlp_ineq_rows = [i for i in range(len(ineqs)) if i not in paired]  # type: ignore[attr-defined]
        fn.nlp_ineq_upper = np.array([range_widths.get(i, np.inf)  # type: ignore[attr-defined]
                                      for i in fn.nlp_ineq_rows])
        return fn

    def _build(self) -> None:
        m, L = self.model, self.layout
        groups = self.group_durations(self.p_request)
        landing = self.p_request[5]
        sym: dict[str, dict[str, ca.SX]] = {}
        objective = 0
        group_elapsed: dict[str, ca.SX] = {"ssp": 0, "dsp": 0, "stand": 0}
        for ph, n, frac in zip(self.gait.phases, self.counts, self.p_mesh):
            npts = 2 * n + 1
            sc = VARIABLE_SCALES
            blocks = {
                "q": L.add(f"{ph.name}.q", N_Q, npts, sc["q"]), "qd": L.add(f"{ph.name}.qd", N_Q, npts, sc["qd"]),
                "qdd": L.add(f"{ph.name}.qdd", N_Q, npts, sc["qdd"]), "u": L.add(f"{ph.name}.u", 6, npts, sc["u"]),
                "lam": L.add(f"{ph.name}.lam", len(ph.force_names), npts, sc["lam"]),
                "duration": L.add(f"{ph.name}.duration", 1, 1),
            }
            sym[ph.name] = blocks
            dur = blocks["duration"]
            fn = self._path_function(ph)
            self.path_functions[ph.name] = fn
            # Point times from the mesh parameters: knots at the cumulated fractions, midpoints between.
            t_phase = dur * ca.mtimes(point_time_matrix(n), frac).T
            t_group = group_elapsed[ph.group] + t_phase
            eq, ineq, cost, _, _ = fn.map(npts)(
                blocks["q"], blocks["qd"], blocks["qdd"], blocks["u"], blocks["lam"], t_phase, t_group,
                ca.repmat(self.group_duration(ph, self.p_request, dur), 1, npts), ca.repmat(self.p_request, 1, npts))
            self._add_constraint(f"{ph.name}.path_eq", eq, "eq")
            self.path_inequalities[ph.name] = ineq
            self._add_constraint(f"{ph.name}.path_ineq", between_points_rows(ineq, fn)[fn.nlp_ineq_rows, :], "ineq",
                                 np.tile(fn.nlp_ineq_upper, npts))
            group_elapsed[ph.group] = group_elapsed[ph.group] + dur

            # Hermite-Simpson (separated): x_{k+1} - x_k = h/6 (f_k + 4 f_m + f_{k+1}),
            # x_m = (x_k + x_{k+1}) / 2 + h/8 (f_k - f_{k+1}), with x = (q, qd), f = (qd, qdd).
            x = ca.vertcat(blocks["q"], blocks["qd"])
            f = ca.vertcat(blocks["qd"], blocks["qdd"])
            h = dur * frac.T  # interval lengths (s), 1 x N
            k0, km, k1 = slice(0, npts - 1, 2), slice(1, npts, 2), slice(2, npts, 2)
            hh = ca.repmat(h, x.shape[0], 1)
            self._add_constraint(f"{ph.name}.collocation",
                                 x[:, k1] - x[:, k0] - hh / 6 * (f[:, k0] + 4 * f[:, km] + f[:, k1]), "eq")
            self._add_constraint(f"{ph.name}.interpolation",
                                 x[:, km] - (x[:, k0] + x[:, k1]) / 2 - hh / 8 * (f[:, k0] - f[:, k1]), "eq")
            # Simpson quadrature of the running cost.
            objective += dur * ca.mtimes(cost, ca.mtimes(simpson_weight_matrix(n), frac))

        # Phase durations of a group add up to the group's duration (a group of one is fixed by bounds).
        for group, total in groups.items():
            members = [sym[ph.name]["duration"] for ph in self.gait.phases if ph.group == group]
            if len(members) > 1:
                self._add_constraint(f"{group}.duration_sum", sum(members) - total, "eq")

        # Linkage between consecutive phases; the last links back to the first (periodic gait), or a transient
        # step's ends meet its boundary conditions.
        phases = self.gait.phases
        if self.gait.kind != "periodic":
            self._boundary_conditions(sym)
        for i, ph in enumerate(phases):
            if i == 0 and self.gait.kind != "periodic":
                continue
            prev = phases[i - 1]
            end_q, end_qd = sym[prev.name]["q"][:, -1], sym[prev.name]["qd"][:, -1]
            start_q, start_qd = sym[ph.name]["q"][:, 0], sym[ph.name]["qd"][:, 0]
            link = "periodicity" if i == 0 else f"{prev.name}_to_{ph.name}"
            if ph.starts_with_reset:
                # Heel strike (eqs. 28-30): swing heel on the ground, one step ahead, at rest; then the
                # legs swap (eq. 19) and the frame moves to the new support heel.
                heel = ca.substitute([m.point_expr("swing_heel")], [m.q], [end_q])[0]
                heel_vel = ca.substitute([ca.jacobian(m.point_expr("swing_heel"), m.q) @ m.qd],
                                         [m.q, m.qd], [end_q, end_qd])[0]
                self._add_constraint(f"{link}.heel_strike_position", heel - ca.vertcat(landing, 0), "eq")
                self._add_constraint(f"{link}.heel_strike_velocity", heel_vel, "eq")
                end_q, end_qd = ca.DM(RELABEL) @ end_q, ca.DM(RELABEL) @ end_qd
            self._add_constraint(f"{link}.state", ca.vertcat(start_q - end_q, start_qd - end_qd), "eq")
            # Contacts made at the phase start: the point lands where it should, at rest.
            for c in touchdown_contacts(prev, ph):
                pos = ca.substitute([m.point_expr(c.point)], [m.q], [start_q])[0]
                vel = ca.substitute([ca.jacobian(m.point_expr(c.point), m.q) @ m.qd], [m.q, m.qd],
                                    [start_q, start_qd])[0]
                # The swing foot of a walk's last step lands flat ahead of the support foot, without a leg swap.
                ahead = ph.group == "stand" and not ph.starts_with_reset and c.point.startswith("swing_")
                x = (landing + (self.model.robot.foot.length_m if c.point == "swing_toe" else 0.0) if ahead
                     else self.nominal_contact_x(c.point, landing))
                target = ca.vertcat(x, 0)
                rows = [i for i, d in enumerate("xy") if d in c.directions]
                # A walk's last phase lands at rest by its end's zero rates (_boundary_conditions) with the contact
                # held at acceleration level since: a velocity row here too would repeat that up to the
                # integration drift (nearly redundant rows; as rows of the end instead, its rest is exact).
                at_rest = [] if self._ends_walk(ph) else [vel[rows]]
                self._add_constraint(f"{link}.touchdown_{c.point}", ca.vertcat(pos[rows] - target[rows], *at_rest),
                                     "eq")

        self.symbols = sym
        self.x = L.vector()
        self.g = ca.vertcat(*self._g)
        self.smoothing = self._smoothing(sym)
        self.objective = objective + self.smoothing
        self.lbg = np.concatenate([np.zeros(b.size) for b in self.constraint_blocks])
        self.ubg = np.concatenate([np.zeros(b.size) if b.kind == "eq" else
                                   (np.full(b.size, np.inf) if b.upper is None else b.upper)
                                   for b in self.constraint_blocks])
        self.nlp = {"x": self.x, "p": self.p, "f": self.objective, "g": self.g}

    @functools.cached_property
    def g_row_families(self) -> np.ndarray:
        """Per NLP constraint row, its path-inequality family (the path function's ineq name, e.g. "joint_limit";
        "" for every other row)."""
        names = []
        for block in self.constraint_blocks:
            if block.name.endswith(".path_ineq"):
                fn = self.path_functions[block.name.split(".")[0]]
                per_point = [fn.ineq_names[i] for i in fn.nlp_ineq_rows]
                names += per_point * (block.size // len(per_point))
            else:
                names += [""] * block.size
        return np.array(names)

    def g_bounds(self, backoff: dict[str, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(lbg, ubg) with the path rows of each family in `backoff` (g_row_families' names) tightened at the
        collocation points by its amount (rad, rad/s), on both sides of a range row; the NLP's own without."""
        if not backoff:
            return self.lbg, self.ubg
        amounts = np.zeros(self.lbg.size)
        for family, amount in backoff.items():
            amounts[self.g_row_families == family] = amount
        return self.lbg + amounts, self.ubg - amounts  # +inf stays +inf

    def _smoothing(self, sym: dict[str, dict[str, ca.SX]]) -> ca.SX:
        """A transient step's regularisation: walk.smoothing_weight x the sum of squared changes between
        consecutive points of the contact forces (body weights), torques and accelerations (scaled). Its fixed
        ends otherwise let the optimum alternate between knots and midpoints where constraints are active (seen at
        the end of an initiation's double support); a periodic step has none."""
        weight = self.params.walk.smoothing_weight
        if self.gait.kind == "periodic" or weight <= 0:
            return ca.SX(0)
        total = ca.SX(0)
        for ph in self.gait.phases:
            for block in ("lam", "u", "qdd"):
                z = sym[ph.name][block] / VARIABLE_SCALES[block]
                total += ca.sumsqr(z[:, 1:] - z[:, :-1])
        return weight * total

    def _ends_walk(self, phase: Phase) -> bool:
        """The standing phase that ends a walk (its end at rest fixes the velocities of the contacts it makes)."""
        return self.gait.kind != "periodic" and phase.group == "stand" and phase is self.gait.phases[-1]

    def _carried_contacts(self, phase: Phase) -> tuple[Contact, ...]:
        """The contacts of `phase` that the phase before already held (all but those made at its start)."""
        i = self.gait.phases.index(phase)
        if i == 0:
            return (ROOT_CONTACT,)
        made = touchdown_contacts(self.gait.phases[i - 1], phase)
        return tuple(c for c in phase.contacts if c not in made)

    def _boundary_conditions(self, sym: dict[str, dict[str, ca.SX]]) -> None:
        """A transient step's two ends, each fixed in the coordinates its phase's contacts leave free
        (gaits.free_coordinates; the others follow from the closed chain, and fixing them too would make the
        constraints redundant). Standing: at rest. The walk's first point has nothing before it, so all seven
        rates are zero there, the feet flat side by side (swing heel beside the support heel, both toes down) and
        the free coordinates' accelerations zero (the contact rows make the others zero). The last point: the rates of
        every coordinate but those the carried-over contacts fix, and the free coordinates' accelerations, zero (the
        contacts made at the standing phase's start land at rest through these rows, held at acceleration level).
        Otherwise the state given as parameters (the neighbouring periodic plan's toe-off state, q and qd)."""
        m, n = self.model, BOUNDARY_SIZE
        for end, phase, col in (("start", self.gait.phases[0], 0), ("end", self.gait.phases[-1], -1)):
            q, qd, qdd = (sym[phase.name][b][:, col] for b in ("q", "qd", "qdd"))
            # The first point of a phase is constrained by nothing before it: all seven angles are free there.
            free = list(range(N_Q)) if end == "start" and phase.group != "stand" else list(free_coordinates(phase))
            if phase.group == "stand":
                # At the end: every rate but those of the contacts carried over from the phase before (held since
                # that phase's start; the contacts made at this phase's start land by these rows, see _build).
                rates = list(range(N_Q)) if end == "start" else list(free_coordinates(
                    dataclasses.replace(phase, contacts=self._carried_contacts(phase))))
                self._add_constraint(f"{end}.at_rest", ca.vertcat(qd[rates], qdd[free]), "eq")
                if end == "start":
                    heel, toe, support_toe = (ca.substitute([m.point_expr(pt)], [m.q], [q])[0]
                                              for pt in ("swing_heel", "swing_toe", "support_toe"))
                    self._add_constraint(f"{end}.feet_side_by_side", ca.vertcat(heel, toe[1], support_toe[1]), "eq")
            else:
                state = self.p_boundary[0:n] if end == "start" else self.p_boundary[n:2 * n]
                self._add_constraint(f"{end}.boundary_state",
                                     ca.vertcat(q[free] - state[free], qd[free] - state[[N_Q + i for i in free]]),
                                     "eq")

    # --- bounds --------------------------------------------------------------------------------
    def bounds(self, request: PlanRequest) -> tuple[np.ndarray, np.ndarray]:
        """Box bounds on every decision variable for a request."""
        prm = self.params
        lbx = np.full(self.layout.size, -np.inf)
        ubx = np.full(self.layout.size, np.inf)
        half_pi = np.pi / 2
        q_lo = np.array([prm.foot_angle_bounds_rad[0]] + [half_pi + prm.leg_angle_offset_bounds_rad[0]] * 2
                        + [half_pi + prm.torso_angle_offset_bounds_rad[0]]
                        + [half_pi + prm.leg_angle_offset_bounds_rad[0]] * 2 + [prm.foot_angle_bounds_rad[0]])
        q_hi = np.array([prm.foot_angle_bounds_rad[1]] + [half_pi + prm.leg_angle_offset_bounds_rad[1]] * 2
                        + [half_pi + prm.torso_angle_offset_bounds_rad[1]]
                        + [half_pi + prm.leg_angle_offset_bounds_rad[1]] * 2 + [prm.foot_angle_bounds_rad[1]])
        effort = self.model.robot.joint_limits.effort_n_m
        fmax = prm.contact_force_bound_body_weights
        durations = self.duration_bounds(request)
        for ph in self.gait.phases:
            put = self.layout.put
            put(lbx, f"{ph.name}.q", q_lo[:, None])
            put(ubx, f"{ph.name}.q", q_hi[:, None])
            put(lbx, f"{ph.name}.qd", -prm.angular_rate_bound_rad_s)
            put(ubx, f"{ph.name}.qd", prm.angular_rate_bound_rad_s)
            put(lbx, f"{ph.name}.qdd", -prm.angular_acceleration_bound_rad_s2)
            put(ubx, f"{ph.name}.qdd", prm.angular_acceleration_bound_rad_s2)
            put(lbx, f"{ph.name}.u", -effort)
            put(ubx, f"{ph.name}.u", effort)
            # Unilateral contact (eq. 25): normal forces >= a small minimum load, so that the quadratic force
            # interpolants stay >= 0 between collocation points too (the gate checks >= 0).
            fmin = prm.min_normal_force_body_weights
            lam_lo = np.array([fmin if nm.endswith("_fy") else -fmax for nm in ph.force_names])
            put(lbx, f"{ph.name}.lam", lam_lo[:, None])
            put(ubx, f"{ph.name}.lam", fmax)
            lo, hi = durations[ph.name]
            put(lbx, f"{ph.name}.duration", lo)
            put(ubx, f"{ph.name}.duration", hi)
        return lbx, ubx
