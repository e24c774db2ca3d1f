"""An inverse-dynamics audit of published samples that shares no equations with the planner: Pinocchio on the
project's URDF (core/urdf.py, what urdf/biped_planner.urdf holds), with a planar root (x, z, pitch) added, fed
only what a bag holds per sample (joint positions, rates, accelerations, efforts, the base pose and motion, the ground
reaction at each heel and toe, the phase labels).

The base's rates and accelerations are the published ones (ZmpTrajectory's base motion). The points in contact
(those with a non-zero published force) must not move: the recorded motion's accelerations a are replaced by the
nearest ones in the mass matrix's metric (Gauss's principle; Pinocchio's CRBA and frame Jacobians) that give those
points zero acceleration, a - M^-1 J^T (J M^-1 J^T)^+ (J a + Jdot v), so a motion whose contacts accelerate is judged
as the motion the ground would make of it (the largest contact acceleration is reported). Then RNEA(q, v, a) -
sum J_p^T f_p gives the joint torques the motion and forces need (compared with the published efforts) and, on the
root, Newton's law for the whole robot (the base rows must be zero). The ZMP of the motion (where the ground
reaction that the motion needs has no moment) and the centre of pressure of the published forces are compared with
the published ZMP.

(Reconstructing the base's accelerations from the contacts alone, by least squares, is ill-conditioned where the
points in contact lie close together: a short step's rear toe and front heel 10 mm apart turn a 0.008 m/s^2
contact inconsistency into a pitch acceleration 5 rad/s^2 off, a ZMP of the motion 283 mm off; docs/model.md.)

Every figure the verification gate checks is re-checked from the same samples (issue 38), with the limits as data
(robot.yaml through load_robot, planner.yaml through load_planner: the limits, tolerances, mu, the clearance height
and the profile's landing cone), never the planner's equations: Pinocchio's sole points give the feet's heights (above
the ground; in SSP the swing foot above eq. 26's curve, timed from the samples' own SSP; the landing cone), where each
loaded point touched down (its drift while loaded, its height) and the support polygon (the hull of the loaded
points, which the published ZMP and the ZMP of the motion must lie in); the published forces give the friction cone,
each foot's friction ratio and the unilateral forces; the published joints the effort, position and rate limits;
the first and last sample the rest of a walk's ends, or a periodic step's closure. `violations` names each criterion
an audit fails.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.config import PlannerParams, RobotParams, load_planner, load_robot
from ..core.multistep import CONTACT_POINT_FORCE_NAMES, SteppedSamples
from ..core.urdf import make_urdf

# The audit's own criteria (its agreement with the published samples; issue 34's thresholds).
EFFORT_SHARE = 0.01  # inverse dynamics within 1 % of each joint's peak effort
NEWTON_N = 1.0  # the whole robot's Newton residual (N, N m)
COP_M = 1.0e-3  # centre of pressure of the published forces vs the published ZMP (m)
ZMP_MOTION_M = 1.0e-3  # ZMP of the motion vs the published ZMP (m)
FRICTION_RATIO_REL = 1.0e-3  # each loaded foot's |fx| / fz within mu (1 + this) (audit_study's criterion)
# A walk's ends at rest: the gate's boundary tolerance (planner.yaml verification.periodicity) is on the link
# angles' rates and accelerations; a joint's is the difference of two links', so twice that.
JOINT_PER_LINK = 2.0
POINTS = tuple(f"{s}_{p}" for s in ("left", "right") for p in ("heel", "toe"))
# Criterion names, as violations() reports them (each message starts with its criterion's name).
CRITERIA = ("inverse dynamics effort", "Newton residual", "centre of pressure", "ZMP of the motion", "above ground",
            "swing clearance", "landing cone", "effort limit", "joint position limit", "joint rate limit",
            "contact drift", "contact height", "ZMP in support polygon", "friction cone", "friction ratio",
            "unilateral force", "boundary rest", "periodicity")
# Criteria reported rather than required by tests' assert_audited (none today: the ZMP of the motion within 1 mm was,
# while the audit reconstructed the base's accelerations from the contacts, an ill-conditioned reading; see the
# module's docstring).
REPORTED_ONLY: tuple[str, ...] = ()


@dataclass
class Audit:
    effort_error_n_m: np.ndarray  # (6, n) inverse dynamics - published effort
    peak_effort_n_m: np.ndarray  # (6,) each joint's largest |published effort|
    newton_residual: np.ndarray  # (3, n) base rows: N, N, N m (must be zero)
    zmp_motion_error_m: np.ndarray  # (n,) ZMP of the motion - published ZMP
    cop_error_m: np.ndarray  # (n,) centre of pressure of the published forces - published ZMP
    lowest_sole_m: np.ndarray  # (n,) the lowest heel or toe height (m)
    friction_ratio: np.ndarray  # (2, n) |fx| / fz per foot (left, right); NaN where the foot carries < the floor
    # --- the gate's figures, re-checked (issue 38); each (n,) unless said, NaN where the criterion does not apply
    body_weight_n: float = float("nan")
    friction_coefficient: float = float("nan")
    swing_clearance_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # SSP: swing heel/toe height - floor
    landing_cone_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # late SSP: heel height - |vx| / rate
    effort_excess_n_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # max_j |u_j| - effort limit
    joint_position_excess_rad: np.ndarray = field(default_factory=lambda: np.zeros(0))  # beyond [lower, upper]
    joint_rate_excess_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # max_j |rate_j| - limit
    contact_drift_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # loaded point from its touch-down
    contact_height_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # |height| of the loaded points
    zmp_outside_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # published ZMP outside the loaded hull
    zmp_motion_outside_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # ZMP of the motion outside it
    friction_cone_excess_n: np.ndarray = field(default_factory=lambda: np.zeros(0))  # max per foot |fx| - mu fz
    min_normal_force_n: np.ndarray = field(default_factory=lambda: np.zeros(0))  # smallest published fz
    boundary_rate_rad_s: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))  # first, last sample
    boundary_acceleration_rad_s2: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    periodicity_error: float = float("nan")  # a periodic step: end state, legs swapped, - start state
    # (n,) the largest acceleration of a point in contact in the recorded motion (m/s^2; removed before the RNEA)
    contact_acceleration_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(0))
    # (n,) the largest change of an acceleration that removal makes (m/s^2 on the base, rad/s^2 on the joints)
    acceleration_correction: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def worst_effort_share(self, columns: np.ndarray | slice = slice(None)) -> float:
        """The largest |effort error| as a share of that joint's peak effort (over the given samples)."""
        return float(np.max(np.abs(self.effort_error_n_m[:, columns]) / self.peak_effort_n_m[:, None]))


AuditResult = Audit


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


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each run of True."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1))


def _crossing(t: float, z: float, vz: float, lo: float, hi: float) -> list[float]:
    """Where a point at height z, vertical speed vz, at time t may meet the ground: the bracket [lo, hi] between the
    two samples around it, its two ends and, if it lies inside, a Newton step from the sample next to it. The step
    is only an estimate (the foot's path curves: at 100 Hz it put a three-phase plan's SSP end where the clearance
    curve stood 0.36 mm above a foot that the 1 kHz samples of the same plan show above it), so the criterion takes
    the lowest floor of all three."""
    if abs(vz) > 0.05:
        tc = t - z / vz
        if lo - 1e-9 <= tc <= hi + 1e-9:
            return [lo, tc, hi]
    return [lo, hi]


def audit(samples: SteppedSamples, robot: RobotParams | None = None, friction_floor_n: float | None = None,
          params: PlannerParams | None = None, *, clearance_height_m: float | None = None, profile: str | None = None,
          friction_coefficient: float | None = None, ends_at_rest: tuple[bool, bool] | None = None,
          periodic: bool = False) -> Audit:
    """The audit of every sample (see the module's docstring); robot: robot.yaml's, params: planner.yaml's by default.

    clearance_height_m, profile and friction_coefficient: the plan's (default: planner.yaml's); friction_floor_n:
    the load under which a foot's friction ratio is not judged (default: verification
    friction_ratio_min_normal_body_weights). ends_at_rest: the first / last sample must be at rest (a walk from / to
    standing); periodic: the samples are one periodic step (its last sample, legs swapped, is its first)."""
    import pinocchio as pin

    robot = robot or load_robot()
    params = params or load_planner()
    # A bag's samples carry their request's clearance, profile, mu and ends (bag_samples).
    if clearance_height_m is None:
        clearance_height_m = getattr(samples, "clearance_height_m", None)
    profile = profile or getattr(samples, "profile", None)
    if friction_coefficient is None:
        friction_coefficient = getattr(samples, "friction_coefficient", None)
    if ends_at_rest is None:
        ends_at_rest = tuple(getattr(samples, "ends_at_rest", (False, False)))
    model, frames = _model(robot)
    data = model.createData()
    bw = robot.total_mass_kg * robot.gravity_m_s2
    floor_n = friction_floor_n if friction_floor_n is not None else \
        params.verification.friction_ratio_min_normal_body_weights * bw
    mu = friction_coefficient if friction_coefficient is not None else params.friction_coefficient
    names = list(samples.joint_names)
    # Pinocchio's joint order after the root.
    order = [names.index(model.names[j]) for j in range(2, model.njoints)]
    n = samples.t.size
    point_names = list(POINTS)
    forces = {pt: samples.contact_point_forces[[CONTACT_POINT_FORCE_NAMES.index(f"{pt}_fx"),
                                                  CONTACT_POINT_FORCE_NAMES.index(f"{pt}_fz")]] for pt in point_names}
    effort_err = np.zeros((6, n))
    newton = np.zeros((3, n))
    zmp_err, cop_err, lowest = np.zeros(n), np.zeros(n), np.zeros(n)
    zmp_motion_x = np.full(n, np.nan)
    sole = np.zeros((4, 2, n))  # x, z of each sole point
    sole_v = np.zeros((4, 2, n))  # their velocities
    ratio = np.full((2, n), np.nan)
    contact_acc, correction_max = np.zeros(n), np.zeros(n)
    base_v, base_a = np.asarray(samples.base_velocity, float), np.asarray(samples.base_acceleration, float)
    frame = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    for i in range(n):
        q = np.concatenate([[samples.hip_position[0, i], samples.hip_position[1, i], samples.torso_pitch[i]],
                            samples.positions[order, i]])
        qd_j, qdd_j = samples.velocities[order, i], samples.accelerations[order, i]
        touching = [pt for pt in point_names if forces[pt][1, i] != 0.0]
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        jac = np.vstack([pin.getFrameJacobian(model, data, frames[pt], frame)[[0, 2], :] for pt in touching])
        v = np.concatenate([base_v[:, i], qd_j])
        a = np.concatenate([base_a[:, i], qdd_j])
        pin.forwardKinematics(model, data, q, v, a)
        pin.updateFramePlacements(model, data)
        # The recorded motion's contact accelerations J a + Jdot v (each point's classical acceleration) ...
        acc_c = np.concatenate([pin.getFrameClassicalAcceleration(model, data, frames[pt], frame).linear[[0, 2]]
                                for pt in touching])
        contact_acc[i] = float(np.max(np.abs(acc_c)))
        for p, pt in enumerate(point_names):
            sole[p, :, i] = data.oMf[frames[pt]].translation[[0, 2]]
            sole_v[p, :, i] = pin.getFrameVelocity(model, data, frames[pt], frame).linear[[0, 2]]
        # ... removed in the mass matrix's metric (a flat foot's heel and toe rows are redundant: the pseudo-inverse).
        mass = pin.crba(model, data, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        minv_jt = np.linalg.solve(mass, jac.T)
        correction = minv_jt @ np.linalg.lstsq(jac @ minv_jt, acc_c, rcond=1e-12)[0]
        correction_max[i] = float(np.max(np.abs(correction)))
        a = a - correction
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
        zmp_motion_x[i] = zmp_motion
        fz_total = sum(forces[pt][1, i] for pt in touching)
        cop = sum(data.oMf[frames[pt]].translation[0] * forces[pt][1, i] for pt in touching) / fz_total
        zmp_err[i] = zmp_motion - samples.zmp_x[i]
        cop_err[i] = cop - samples.zmp_x[i]
        lowest[i] = min(data.oMf[frames[pt]].translation[2] for pt in point_names)
        for s, side in enumerate(("left", "right")):
            fxs = forces[f"{side}_heel"][0, i] + forces[f"{side}_toe"][0, i]
            fzs = forces[f"{side}_heel"][1, i] + forces[f"{side}_toe"][1, i]
            if fzs > floor_n:
                ratio[s, i] = abs(fxs) / fzs
    out = Audit(effort_err, np.max(np.abs(samples.efforts), axis=1), newton, zmp_err, cop_err, lowest, ratio,
                body_weight_n=bw, friction_coefficient=mu, contact_acceleration_m_s2=contact_acc,
                acceleration_correction=correction_max)
    fx_all = np.array([forces[pt][0] for pt in point_names])  # (4, n)
    fz_all = np.array([forces[pt][1] for pt in point_names])
    loaded = fz_all != 0.0
    # Joint limits (robot.yaml), the standing knees' bend (planner.yaml walk) in the samples labelled STAND.
    limits = robot.joint_limits
    labels = np.array(list(getattr(samples, "phase_names", [])) or ["?"])[
        np.asarray(getattr(samples, "phase_index", np.zeros(n, int)), int)]
    lo, hi = np.zeros((6, n)), np.zeros((6, n))
    for k, j in enumerate(order):
        kind = model.names[k + 2].rsplit("_", 1)[1]
        lo[j], hi[j] = limits.for_joint(kind)
        if kind == "knee":
            lo[j] = np.where(labels == "STAND", np.maximum(lo[j], params.walk.standing_knee_flexion_min_rad), lo[j])
    out.joint_position_excess_rad = np.max(np.maximum(lo - samples.positions, samples.positions - hi), axis=0)
    out.joint_rate_excess_rad_s = np.max(np.abs(samples.velocities), axis=0) - limits.velocity_rad_s
    out.effort_excess_n_m = np.max(np.abs(samples.efforts), axis=0) - limits.effort_n_m
    # Contacts: each loaded point's height, and its drift from where it touched down (the first loaded sample of
    # its run), while it stays loaded; the support polygon: the hull of the loaded points.
    drift, height = np.zeros(n), np.zeros(n)
    for p in range(4):
        height = np.maximum(height, np.where(loaded[p], np.abs(sole[p, 1]), 0.0))
        for first, last in _runs(loaded[p]):
            moved = np.max(np.abs(sole[p, :, first:last + 1] - sole[p, :, first:first + 1]), axis=0)
            drift[first:last + 1] = np.maximum(drift[first:last + 1], moved)
    out.contact_drift_m, out.contact_height_m = drift, height
    xs = np.where(loaded, sole[:, 0], np.nan)
    rear, front = np.nanmin(xs, axis=0), np.nanmax(xs, axis=0)
    out.zmp_outside_m = np.maximum(np.maximum(rear - samples.zmp_x, samples.zmp_x - front), 0.0)
    out.zmp_motion_outside_m = np.maximum(np.maximum(rear - zmp_motion_x, zmp_motion_x - front), 0.0)
    # Forces: the friction cone per foot (the gate's, absolute), the unilateral normal forces.
    cone = np.full(n, -np.inf)
    for s in range(2):
        fx_s, fz_s = fx_all[2 * s] + fx_all[2 * s + 1], fz_all[2 * s] + fz_all[2 * s + 1]
        cone = np.maximum(cone, np.where(loaded[2 * s] | loaded[2 * s + 1], np.abs(fx_s) - mu * fz_s, -np.inf))
    out.friction_cone_excess_n = cone
    out.min_normal_force_n = np.min(fz_all, axis=0)
    # Swing clearance (eq. 26's curve, h (4 (t - s)(e - t) / (e - s)^2)^2 over each SSP [s, e] seen in the labels)
    # and the profile's landing cone. The SSP's ends are where the swing foot leaves and meets the ground, anywhere
    # between the two samples around each (_crossing: the bracket's ends and a Newton step inside it); the lowest
    # floor of those is used (the clearance is not judged stricter than the samples can tell).
    h = clearance_height_m if clearance_height_m is not None else params.clearance_height_m
    cone_profile = params.profile(profile)
    clearance, landing = np.full(n, np.nan), np.full(n, np.nan)
    t = samples.t
    for first, last in _runs(labels == "SSP"):
        swing = [s for s in range(2) if not loaded[2 * s:2 * s + 2, first:last + 1].any()]
        if len(swing) != 1:
            clearance[first:last + 1] = -np.inf  # an SSP without one foot in the air
            continue
        heel, toe = 2 * swing[0], 2 * swing[0] + 1
        low_first = heel if sole[heel, 1, first] < sole[toe, 1, first] else toe
        starts = _crossing(t[first], sole[low_first, 1, first], sole_v[low_first, 1, first],
                           t[max(first - 1, 0)], t[first])
        low_last = heel if sole[heel, 1, last] < sole[toe, 1, last] else toe
        ends = _crossing(t[last], sole[low_last, 1, last], sole_v[low_last, 1, last], t[last], t[min(last + 1, n - 1)])
        tt = t[first:last + 1]
        floors = []
        for s0 in starts:
            for e0 in ends:
                f = h * (4 * np.clip(tt - s0, 0, None) * np.clip(e0 - tt, 0, None) / (e0 - s0) ** 2) ** 2
                floors.append(f)
        floor = np.min(floors, axis=0)
        clearance[first:last + 1] = np.minimum(sole[heel, 1, first:last + 1], sole[toe, 1, first:last + 1]) - floor
        rate = cone_profile.landing_cone_rate_1_s
        if rate > 0:
            onset = max(s0 + cone_profile.landing_cone_from_ssp_fraction * (e0 - s0) for s0 in starts for e0 in ends)
            late = tt >= onset + 1e-9
            z, vx = sole[heel, 1, first:last + 1], sole_v[heel, 0, first:last + 1]
            landing[first:last + 1] = np.where(late, z - np.abs(vx) / rate, np.nan)
    out.swing_clearance_m, out.landing_cone_m = clearance, landing
    # Ends: at rest (a walk from / to standing); a periodic step's closure (legs swapped, joints and the torso).
    for e, i in enumerate((0, -1)):
        if ends_at_rest[e]:
            out.boundary_rate_rad_s[e] = np.max(np.abs(samples.velocities[:, i]))
            out.boundary_acceleration_rad_s2[e] = np.max(np.abs(samples.accelerations[:, i]))
    if periodic:  # one periodic step repeated: an odd number of steps ends with the legs swapped
        steps = int(np.max(getattr(samples, "step_index", np.zeros(1, int)))) + 1
        swap = np.array([names.index(nm) for nm in (_swapped(names) if steps % 2 else names)])
        out.periodicity_error = float(max(
            np.max(np.abs(samples.positions[swap, -1] - samples.positions[:, 0])),
            np.max(np.abs(samples.velocities[swap, -1] - samples.velocities[:, 0])),
            abs(samples.torso_pitch[-1] - samples.torso_pitch[0]),
            abs(samples.hip_position[1, -1] - samples.hip_position[1, 0])))
    return out


def _swapped(names: list[str]) -> list[str]:
    """Each joint's counterpart on the other leg (the URDF's left_X <-> right_X)."""
    other = {"left": "right", "right": "left"}
    return [other[nm.split("_", 1)[0]] + "_" + nm.split("_", 1)[1] for nm in names]


def violations(result: Audit, params: PlannerParams | None = None) -> list[str]:
    """Each criterion the audit fails, named (CRITERIA) with its worst figure and tolerance. Tolerances: the
    audit's own (EFFORT_SHARE, NEWTON_N, COP_M, ZMP_MOTION_M, FRICTION_RATIO_REL) and planner.yaml verification's."""
    th = (params or load_planner()).verification
    bw = result.body_weight_n
    out: list[str] = []

    def check(name: str, value: float, limit: float, unit: str) -> None:
        if not value <= limit:  # NaN fails too
            out.append(f"{name}: {value:.4g} > {limit:.4g} {unit}")

    def worst(a: np.ndarray) -> float:
        """The largest value, NaN (not judged) left out; -inf when nothing is judged."""
        a = np.asarray(a, float).ravel()
        a = a[~np.isnan(a)]
        return float(a.max()) if a.size else -np.inf

    check("inverse dynamics effort", result.worst_effort_share(), EFFORT_SHARE, "of the peak effort")
    check("Newton residual", float(np.max(np.abs(result.newton_residual))), NEWTON_N, "N / N m")
    check("centre of pressure", float(np.max(np.abs(result.cop_error_m))), COP_M, "m")
    check("ZMP of the motion", worst(np.abs(result.zmp_motion_error_m)), ZMP_MOTION_M, "m")
    check("above ground", worst(-result.lowest_sole_m), th.distance_tolerance_m, "m below")
    check("swing clearance", worst(-result.swing_clearance_m), th.distance_tolerance_m, "m below the clearance curve")
    check("landing cone", worst(-result.landing_cone_m), th.distance_tolerance_m, "m below the cone")
    check("effort limit", worst(result.effort_excess_n_m), th.effort_tolerance_n_m, "N m over")
    check("joint position limit", worst(result.joint_position_excess_rad), th.joint_position_tolerance_rad, "rad past")
    check("joint rate limit", worst(result.joint_rate_excess_rad_s), th.joint_velocity_tolerance_rad_s, "rad/s over")
    check("contact drift", worst(result.contact_drift_m), th.contact_drift_m, "m")
    check("contact height", worst(result.contact_height_m), th.distance_tolerance_m, "m")
    check("ZMP in support polygon", worst(np.maximum(result.zmp_outside_m, result.zmp_motion_outside_m)),
          th.zmp_outside_support_m, "m outside")
    check("friction cone", worst(result.friction_cone_excess_n), th.force_tolerance_body_weights * bw, "N over mu fz")
    if np.isfinite(result.friction_ratio).any():
        check("friction ratio", float(np.nanmax(result.friction_ratio)) / result.friction_coefficient - 1.0,
              FRICTION_RATIO_REL, "over mu (relative)")
    check("unilateral force", worst(-result.min_normal_force_n), th.force_tolerance_body_weights * bw, "N pulling")
    if np.isfinite(result.boundary_rate_rad_s).any():
        check("boundary rest", float(np.nanmax(np.concatenate([result.boundary_rate_rad_s,
                                                                 result.boundary_acceleration_rad_s2]))),
              JOINT_PER_LINK * th.periodicity, "rad/s or rad/s^2")
    if np.isfinite(result.periodicity_error):
        check("periodicity", result.periodicity_error, JOINT_PER_LINK * th.periodicity, "rad, rad/s or m")
    return out


def bag_samples(path) -> SteppedSamples:
    """What the audit needs, read back from a plan's or a walk's bag (its trajectory, ZMP with per-point forces and
    the base motion, base poses) and what its criteria take from the bag's request."""
    import types

    from ..bags.contents import is_walk_bag, load_bag, load_walk_bag

    if is_walk_bag(path):
        b = load_walk_bag(path)
        ends = (b.request.start == "standing", b.request.end == "standing")
    else:  # a plan: periodic steps, neither end at rest
        b = load_bag(path)
        ends = (False, False)
    points, z = b.trajectory.points, b.zmp
    forces = np.array([getattr(z, f"{n.rsplit('_', 1)[0]}_force_{n[-1]}") for n in CONTACT_POINT_FORCE_NAMES])
    return types.SimpleNamespace(  # the SteppedSamples fields audit() reads
        t=b.t, joint_names=list(b.trajectory.joint_names),
        positions=np.array([p.positions for p in points]).T, velocities=np.array([p.velocities for p in points]).T,
        accelerations=np.array([p.accelerations for p in points]).T, efforts=np.array([p.effort for p in points]).T,
        hip_position=b.hip.T, torso_pitch=b.torso_pitch, contact_point_forces=forces, zmp_x=np.asarray(z.zmp_x),
        base_velocity=np.array([z.base_velocity_x, z.base_velocity_z, z.base_pitch_rate]),
        base_acceleration=np.array([z.base_acceleration_x, z.base_acceleration_z, z.base_pitch_acceleration]),
        phase_index=np.asarray(z.phase, int), phase_names=list(z.phase_names),
        # what the audit's criteria take from the request (audit() reads them when not given)
        clearance_height_m=float(b.request.clearance), profile=b.request.profile or None,
        friction_coefficient=float(z.friction_coefficient), ends_at_rest=ends)
