"""Robot and planner parameters: one home (YAML under msg_config/config), frozen validated dataclasses."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError


def default_config_dir() -> Path:
    """Directory holding robot.yaml and planner.yaml (source tree, or the installed share/)."""
    here = Path(__file__).resolve().parent
    candidates = [here.parents[1] / "msg_config" / "config", here / "config"]
    try:  # installed as a ROS package: share/biped_planner/config
        import sys

        candidates.append(Path(sys.prefix) / "share" / "biped_planner" / "config")
    except Exception:  # pragma: no cover
        pass
    for path in candidates:
        if (path / "robot.yaml").is_file():
            return path
    raise ConfigError(f"robot.yaml not found in any of {[str(c) for c in candidates]}")


def _positive(name: str, value: Any) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ConfigError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _interval(name: str, value: Any, allow_equal: bool = False) -> tuple[float, float]:
    lo, hi = (float(v) for v in value)
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi or (lo == hi and not allow_equal):
        raise ConfigError(f"{name} must be an interval [lo, hi] with lo < hi, got {value!r}")
    return lo, hi


@dataclass(frozen=True)
class LinkParams:
    """A rigid link: mass (kg), length (m), rotational inertia about its CoM (kg m^2)."""

    mass_kg: float
    length_m: float
    inertia_kg_m2: float


@dataclass(frozen=True)
class FootParams(LinkParams):
    """The foot: a rigid sole of length_m with the ankle ankle_height_m above it."""

    ankle_height_m: float = 0.035
    forefoot_ratio: float = 0.5

    @property
    def heel_to_ankle_m(self) -> float:
        """Distance along the sole from the heel to the point below the ankle (m)."""
        return self.length_m * (1.0 - self.forefoot_ratio)


@dataclass(frozen=True)
class JointLimits:
    """Relative joint limits in the URDF convention (rad), effort (N m) and velocity (rad/s)."""

    ankle_rad: tuple[float, float]
    knee_rad: tuple[float, float]
    hip_rad: tuple[float, float]
    effort_n_m: float
    velocity_rad_s: float

    def for_joint(self, kind: str) -> tuple[float, float]:
        """Position limits for a joint kind: 'ankle', 'knee' or 'hip'."""
        return {"ankle": self.ankle_rad, "knee": self.knee_rad, "hip": self.hip_rad}[kind]


@dataclass(frozen=True)
class RobotParams:
    """Table 1 of the paper: the seven-link planar biped (legs identical)."""

    gravity_m_s2: float
    foot: FootParams
    tibia: LinkParams
    femur: LinkParams
    torso: LinkParams
    joint_limits: JointLimits

    @property
    def total_mass_kg(self) -> float:
        """Mass of the whole robot (kg)."""
        return 2 * (self.foot.mass_kg + self.tibia.mass_kg + self.femur.mass_kg) + self.torso.mass_kg

    @property
    def leg_length_m(self) -> float:
        """Hip height above the sole with the leg straight (m)."""
        return self.foot.ankle_height_m + self.tibia.length_m + self.femur.length_m


@dataclass(frozen=True)
class SolverOptions:
    """IPOPT limits and tolerances."""

    max_iter: int = 3000
    tol: float = 1e-8
    constr_viol_tol: float = 1e-9
    acceptable_tol: float = 1e-6
    max_wall_time_s: float = 120.0
    linear_solver: str = "mumps"
    # MUMPS fill-reducing ordering per gait (IPOPT's mumps_pivot_order: 0 AMD, ..., 7 MUMPS's own choice).
    mumps_pivot_order: tuple[tuple[str, int], ...] = ()
    # The NLP's Jacobian, gradient and Hessian: "compiled" (per-point pieces in C, cached on disk), "assembled"
    # (the same pieces in CasADi's virtual machine) or "casadi" (CasADi's own); biped_planner.core.derivatives.
    derivatives: str = "compiled"

    def pivot_order(self, gait_type: str) -> int:
        """The MUMPS ordering for a gait (7, MUMPS's automatic choice, when planner.yaml names none)."""
        return dict(self.mumps_pivot_order).get(gait_type, 7)


@dataclass(frozen=True)
class MeshRefinement:
    """How the mesh is refined after a solve (planner.yaml, mesh_refinement)."""

    max_rounds: int = 4
    count_factors: tuple[float, ...] = (1.0, 1.5, 2.0, 3.0)
    error_order: float = 3.0
    target_fraction: float = 0.3
    max_interval_growth: float = 2.0
    min_improvement: float = 1.25
    max_cached_nlps: int = 4
    backoff_factor: float = 2.0  # a joint limit overshot between collocation points: tighten by this x the overshoot
    max_joint_position_backoff_rad: float = 0.05
    max_joint_velocity_backoff_rad_s: float = 0.5


@dataclass(frozen=True)
class VerificationThresholds:
    """The verification gate (planner.yaml, verification): limits every answered plan meets, dense grid."""

    dense_samples_per_interval: int = 10
    dense_max_spacing_s: float = 0.001
    dynamics_residual_rel: float = 1e-3
    force_tolerance_body_weights: float = 1e-3
    distance_tolerance_m: float = 1e-4
    joint_position_tolerance_rad: float = 1e-3
    joint_velocity_tolerance_rad_s: float = 1e-2
    effort_tolerance_n_m: float = 0.1
    zmp_outside_support_m: float = 1e-3
    zmp_cop_gap_m: float = 1e-3  # the published ZMP (eq. 21) from the centre of pressure of the published forces
    contact_drift_m: float = 1e-4
    # Each foot's friction ratio |F_x| / (mu F_y) - 1 (figure max_friction_ratio_excess) over the samples where
    # that foot carries more than this load, besides the cone's absolute excess above.
    friction_ratio_min_normal_body_weights: float = 0.005
    friction_ratio_excess: float = 1e-3
    # The joint torques the published motion misses (its residual in the bag's coordinates: base_link and the six
    # joints), each over the step's peak |effort| of that joint kind (hip, knee, ankle; figure
    # max_effort_residual_share): an inverse dynamics of the bag agrees with its efforts to this share.
    effort_residual_share: float = 1e-2
    periodicity: float = 1e-6
    collocation_violation: float = 1e-6


@dataclass(frozen=True)
class ProfileParams:
    """Constraints a profile adds to the paper's (planner.yaml, profiles.<name>); all off = the paper's NLP."""

    # Landing cone: over the SSP from this fraction of its duration on, the swing heel's horizontal speed is
    # at most rate x its height (1/s; 0 = off), i.e. the heel is at least |x speed| / rate high: it comes
    # down steeply instead of skimming the ground (checked by the gate like the clearance, in metres).
    landing_cone_rate_1_s: float = 0.0
    landing_cone_from_ssp_fraction: float = 0.5


PAPER_PROFILE = "paper"
# Profile names a request may use, when planner.yaml defines them (docs/robustness.md for "robust").
PROFILES = (PAPER_PROFILE, "robust")
DERIVATIVE_MODES = ("compiled", "assembled", "casadi")  # SolverOptions.derivatives


@dataclass(frozen=True)
class WalkParams:
    """Walks (planner.yaml, walk): standing phases and the limits of a walk request."""

    stand_duration_s: tuple[float, float] = (0.3, 1.2)  # a standing phase of an initiation / termination (s)
    max_segments: int = 16
    max_steps_per_segment: int = 100
    # A transition steps the speed and the step length by at most this fraction of the larger of the two
    # segments' values per transient step (more change: intermediate periodic plans in between).
    max_change_per_transition: float = 0.35
    # Weight of a transient step's smoothing term (sum of squared point-to-point changes of the scaled forces,
    # torques and accelerations; transcription._smoothing).
    smoothing_weight: float = 10.0
    standing_knee_flexion_min_rad: float = 0.15  # both knees at least this bent while standing (rad)
    # The last step lands this fraction of its segment's step length ahead (0: feet side by side): the support
    # ahead of the centre of mass to stop on, a staggered stance at the end.
    termination_step_fraction: float = 0.5
    # A walk starts from standing into, and stops from, periodic walking at most this fast (m/s): a faster
    # segment is reached and left through transition steps (a gentler start and stop; docs/model.md, Walks).
    max_start_stop_speed_m_s: float = 0.55
    # ... and stops from periodic steps at most this long (m): a longer last segment is left through a
    # transition to a stop anchor at this step length (two-phase stops from 0.55 m/s x 0.5 m were infeasible).
    max_stop_step_length_m: float = 0.45
    # The standing phase that ends a walk lasts this long (s): the centre of mass settles over the support within
    # the plan (at 0.3 s, three-phase walks swayed 0.013-0.018 rad in the hold at Kp 800; docs/model.md, Walks).
    termination_stand_duration_s: tuple[float, float] = (1.2, 1.5)
    # A transition that fails at both timings is split at a periodic state half-way, up to this many times.
    max_transition_splits: int = 2
    # The largest grid_tolerance a walk request may give (relative): the grid is ~14 % apart, so 0.07 reaches
    # the nearest entry from anywhere in it.
    max_grid_tolerance: float = 0.1
    # With stored walk pieces (core.library.pieces): a walk whose first (last) segment is not a stored gait
    # starts (stops) through the stored gait within max_grid_tolerance of it, a transition in place of a solved
    # initiation (termination): measured 6.4 s (42 iterations) against 30.4 s (143) for a termination.
    start_stop_via_stored_gait: bool = True
    # A walk's trajectory / JointState rate when the request names none (Hz). At 100 Hz the cubic interpolation of
    # the samples misses the plan's velocity by up to 1.2 rad/s where contacts switch (0.44 at 200 Hz), and
    # three-phase 'speeding up' stood at Kp 800 in 1 of 8 model and simulation variants, at 200 Hz in 8
    # (docs/walking.md, Sample rate).
    sample_rate_hz: float = 200.0
    # A transient step's IPOPT solve (each attempt, each refinement round) stops after this many iterations per
    # kind, and the next attempt (timing, mesh) starts: a shipped piece's solve took at most 780 / 149 / 475
    # iterations (initiation / transition / termination), a three-phase transition that failed ran 1115
    # iterations into the 120 s wall-time limit before the next attempt succeeded in 55, another ran 296 of 300
    # (35 s) before the next answered in 57 (docs/benchmark.md, levers 11 and 16).
    max_transient_iterations: tuple[tuple[str, int], ...] = (
        ("initiation", 1500), ("termination", 1000), ("transition", 200))
    # ... and gives up (status Stalled) after this many iterations without progress (core.planner._Run.stalled).
    transient_stall_iterations: int = 25
    # Gaits whose re-plan from a measured state (core.state.replan_step) tries the uniform first mesh before the
    # target plan's refined one: two-phase re-plans pass the gate there in 22-24 iterations, 0.40-0.82 s against
    # 27-37 iterations, 0.82-1.69 s on (40, 30); three-phase ones miss the landing cone on uniform meshes (7.8 mm
    # at 20 intervals, 5.4 mm at 30: the swing needs the target's 60), so they keep the target's mesh first.
    replan_uniform_mesh_first: tuple[str, ...] = ("two_phase",)

    def transient_iteration_cap(self, kind: str) -> int | None:
        """The iteration cap of a transient step of this kind (initiation, transition, termination)."""
        return dict(self.max_transient_iterations).get(kind)


@dataclass(frozen=True)
class PlannerParams:
    """Table 2 of the paper plus the project's documented readings (paper-notes.md)."""

    intervals_per_phase: int
    dsp_fraction: float
    dsp1_fraction_bounds: tuple[float, float]
    weight: float
    k_zmp: float
    tanh_alpha_m: float
    zmp_transition_fraction: float
    friction_coefficient: float
    friction_backoff_fraction: float
    min_normal_force_body_weights: float
    clearance_height_m: float
    foot_angle_bounds_rad: tuple[float, float]
    leg_angle_offset_bounds_rad: tuple[float, float]
    torso_angle_offset_bounds_rad: tuple[float, float]
    angular_rate_bound_rad_s: float
    angular_acceleration_bound_rad_s2: float
    contact_force_bound_body_weights: float
    reachable_step_length_m: tuple[float, float]
    reachable_speed_m_s: tuple[float, float]
    reachable_step_period_s: tuple[float, float]
    reachable_clearance_height_m: tuple[float, float]
    paper_step_length_m: float
    paper_speed_m_s: float
    solver: SolverOptions = field(default_factory=SolverOptions)
    default_profile: str = PAPER_PROFILE
    # Constraint profiles by name (planner.yaml, profiles); "paper" adds nothing to the paper's constraints.
    profiles: tuple[tuple[str, ProfileParams], ...] = ((PAPER_PROFILE, ProfileParams()),)
    # Measured reachable region per gait: rows [step length (m), slowest, fastest speed (m/s)] (feasibility map).
    reachable_region: dict[str, tuple[tuple[float, float, float], ...]] = field(default_factory=dict)
    # A profile's own measured region (same rows), where it reaches less than reachable_region: per profile, per gait.
    reachable_profile_regions: dict[str, dict[str, tuple[tuple[float, float, float], ...]]] = field(
        default_factory=dict)
    mesh: MeshRefinement = field(default_factory=MeshRefinement)
    verification: VerificationThresholds = field(default_factory=VerificationThresholds)
    walk: WalkParams = field(default_factory=WalkParams)
    # Objective weights tried, in order, when a request names no weight and no plan at `weight` passes the gate
    # (planner.yaml objective.fallback_weights; the answer's request carries the weight it was planned at).
    fallback_weights: tuple[float, ...] = ()

    def interval_counts(self) -> tuple[int, ...]:
        """The ladder of interval counts a phase may take (count_factors x intervals_per_phase)."""
        return tuple(sorted({max(2, int(round(f * self.intervals_per_phase))) for f in self.mesh.count_factors}))

    def profile(self, name: str | None = None) -> ProfileParams:
        """The constraints of a profile (default: default_profile). Raises KeyError for an unknown name."""
        return dict(self.profiles)[name or self.default_profile]

    @property
    def profile_names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.profiles)

    def region(self, gait_type: str, profile: str | None = None) -> tuple[tuple[float, float, float], ...]:
        """Rows [step length, slowest, fastest speed] of a gait's measured reachable region in a profile (default:
        default_profile): the profile's own rows, else reachable_region's; () when none is configured."""
        own = self.reachable_profile_regions.get(profile or self.default_profile, {})
        return own.get(gait_type) or self.reachable_region.get(gait_type, ())

    def with_overrides(self, **changes: Any) -> PlannerParams:
        """A copy with some fields replaced (validated again)."""
        new = replace(self, **changes)
        _validate_planner(new)
        return new


def _region_rows(d: dict | None) -> dict[str, tuple[tuple[float, float, float], ...]]:
    """planner.yaml region rows per gait -> tuples of floats."""
    return {g: tuple(tuple(float(v) for v in row) for row in rows) for g, rows in (d or {}).items()}


def _link(name: str, d: dict[str, Any]) -> LinkParams:
    return LinkParams(
        mass_kg=_positive(f"{name}.mass_kg", d["mass_kg"]),
        length_m=_positive(f"{name}.length_m", d["length_m"]),
        inertia_kg_m2=_positive(f"{name}.inertia_kg_m2", d["inertia_kg_m2"]),
    )


def load_robot(path: str | Path | None = None) -> RobotParams:
    """Load and validate robot.yaml (defaults to the packaged one)."""
    path = Path(path) if path else default_config_dir() / "robot.yaml"
    try:
        d = yaml.safe_load(path.read_text())
        foot = d["foot"]
        ratio = float(foot["forefoot_ratio"])
        if not 0.0 < ratio < 1.0:
            raise ConfigError(f"foot.forefoot_ratio must lie in (0, 1), got {ratio}")
        jl = d["joint_limits"]
        return RobotParams(
            gravity_m_s2=_positive("gravity_m_s2", d["gravity_m_s2"]),
            foot=FootParams(
                mass_kg=_positive("foot.mass_kg", foot["mass_kg"]),
                length_m=_positive("foot.length_m", foot["length_m"]),
                inertia_kg_m2=_positive("foot.inertia_kg_m2", foot["inertia_kg_m2"]),
                ankle_height_m=_positive("foot.ankle_height_m", foot["ankle_height_m"]),
                forefoot_ratio=ratio,
            ),
            tibia=_link("tibia", d["tibia"]),
            femur=_link("femur", d["femur"]),
            torso=_link("torso", d["torso"]),
            joint_limits=JointLimits(
                ankle_rad=_interval("joint_limits.ankle_rad", jl["ankle_rad"]),
                knee_rad=_interval("joint_limits.knee_rad", jl["knee_rad"]),
                hip_rad=_interval("joint_limits.hip_rad", jl["hip_rad"]),
                effort_n_m=_positive("joint_limits.effort_n_m", jl["effort_n_m"]),
                velocity_rad_s=_positive("joint_limits.velocity_rad_s", jl["velocity_rad_s"]),
            ),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: invalid robot parameters: {exc!r}") from exc


def _validate_planner(p: PlannerParams) -> None:
    if p.intervals_per_phase < 2:
        raise ConfigError("transcription.intervals_per_phase must be at least 2")
    if not 0.0 < p.dsp_fraction < 1.0:
        raise ConfigError("timing.dsp_fraction must lie in (0, 1)")
    lo, hi = p.dsp1_fraction_bounds
    if not 0.0 < lo <= hi < 1.0:
        raise ConfigError("timing.dsp1_fraction_bounds must satisfy 0 < lo <= hi < 1")
    if not 0.0 <= p.weight <= 1.0:
        raise ConfigError("objective.weight must lie in [0, 1]")
    if not 0.0 <= p.min_normal_force_body_weights < 0.1:
        raise ConfigError("contact.min_normal_force_body_weights must lie in [0, 0.1)")
    if not 0.0 <= p.friction_backoff_fraction < 1.0:
        raise ConfigError("contact.friction_backoff_fraction must lie in [0, 1)")
    if not 0.0 <= p.zmp_transition_fraction <= 1.0:
        raise ConfigError("zmp_reference.transition_fraction must lie in [0, 1]")
    m = p.mesh
    if m.max_rounds < 0 or not m.count_factors or min(m.count_factors) < 1.0:
        raise ConfigError("mesh_refinement: max_rounds >= 0 and count_factors >= 1 required")
    if not (m.error_order > 0 and 0 < m.target_fraction <= 1 and m.max_interval_growth > 1):
        raise ConfigError("mesh_refinement: error_order > 0, target_fraction in (0, 1], max_interval_growth > 1")
    if not (m.backoff_factor >= 1.0 and 0.0 <= m.max_joint_position_backoff_rad < 0.5
            and 0.0 <= m.max_joint_velocity_backoff_rad_s < 5.0):
        raise ConfigError("mesh_refinement: backoff_factor >= 1, max_joint_position_backoff_rad in [0, 0.5) and "
                          "max_joint_velocity_backoff_rad_s in [0, 5) required")
    if p.verification.dense_samples_per_interval < 2:
        raise ConfigError("verification.dense_samples_per_interval must be at least 2")
    for name, value in vars(p.verification).items():
        _positive(f"verification.{name}", value)
    if p.profile(PAPER_PROFILE) != ProfileParams() or p.default_profile not in p.profile_names:
        raise ConfigError(f"profiles: {PAPER_PROFILE!r} must add nothing, and default {p.default_profile!r} must be "
                          f"one of {p.profile_names}")
    for name in p.reachable_profile_regions:
        if name not in p.profile_names:
            raise ConfigError(f"reachable.region_by_profile.{name}: no such profile; expected one of {p.profile_names}")
    for name, prof in p.profiles:
        if name not in PROFILES:
            raise ConfigError(f"profiles.{name}: unknown profile; expected one of {PROFILES}")
        if prof.landing_cone_rate_1_s < 0 or not 0.0 <= prof.landing_cone_from_ssp_fraction < 1.0:
            raise ConfigError(f"profiles.{name}: landing_cone_rate_1_s >= 0 and landing_cone_from_ssp_fraction "
                              "in [0, 1) required")
    if not all(0.0 <= w <= 1.0 and w != p.weight for w in p.fallback_weights):
        raise ConfigError(f"objective.fallback_weights must lie in [0, 1], each unlike weight {p.weight:g}; got "
                          f"{list(p.fallback_weights)}")
    for name in ("k_zmp", "tanh_alpha_m", "friction_coefficient", "angular_rate_bound_rad_s",
                 "angular_acceleration_bound_rad_s2", "contact_force_bound_body_weights"):
        _positive(name, getattr(p, name))


def _mesh_refinement(d: dict[str, Any]) -> MeshRefinement:
    d = dict(d)
    if "count_factors" in d:
        d["count_factors"] = tuple(float(f) for f in d["count_factors"])
    return MeshRefinement(**d)


def _profiles(d: dict | None) -> tuple[str, tuple[tuple[str, ProfileParams], ...]]:
    """planner.yaml's profiles section -> (default profile, profiles by name, paper first)."""
    d = dict(d or {})
    default = str(d.pop("default", PAPER_PROFILE))
    named = {PAPER_PROFILE: ProfileParams(), **{str(k): ProfileParams(**(v or {})) for k, v in d.items()}}
    return default, tuple(sorted(named.items(), key=lambda kv: kv[0] != PAPER_PROFILE))


def _solver_options(d: dict) -> SolverOptions:
    """planner.yaml's solver section; mumps_pivot_order maps gait -> an ordering in 0..7."""
    d = dict(d)
    orders = d.pop("mumps_pivot_order", None) or {}
    for gait, order in orders.items():
        if not isinstance(order, int) or not 0 <= order <= 7:
            raise ConfigError(f"solver.mumps_pivot_order.{gait} must be an integer in 0..7, got {order!r}")
    if d.get("derivatives", "compiled") not in DERIVATIVE_MODES:
        raise ConfigError(f"solver.derivatives must be one of {DERIVATIVE_MODES}, got {d['derivatives']!r}")
    return SolverOptions(**d, mumps_pivot_order=tuple(sorted(orders.items())))


def _walk_params(d: dict) -> WalkParams:
    """planner.yaml's walk section (defaults for what it leaves out)."""
    d = dict(d)
    for key in ("stand_duration_s", "termination_stand_duration_s"):
        if key in d:
            d[key] = _interval(f"walk.{key}", d[key])
    if "max_transient_iterations" in d:
        caps = d["max_transient_iterations"] or {}
        if not isinstance(caps, dict) or any(k not in ("initiation", "transition", "termination") or
                                             not isinstance(v, int) or v < 1 for k, v in caps.items()):
            raise ConfigError("walk.max_transient_iterations maps initiation / transition / termination to a "
                              f"positive iteration count, got {caps!r}")
        d["max_transient_iterations"] = tuple(sorted(caps.items()))
    if "replan_uniform_mesh_first" in d:
        gaits = d["replan_uniform_mesh_first"] or []
        if not isinstance(gaits, list) or any(not isinstance(g, str) for g in gaits):
            raise ConfigError(f"walk.replan_uniform_mesh_first is a list of gait names, got {gaits!r}")
        d["replan_uniform_mesh_first"] = tuple(gaits)
    walk = WalkParams(**d)
    if walk.stand_duration_s[0] <= 0 or walk.termination_stand_duration_s[0] <= 0 or walk.max_stop_step_length_m <= 0 \
            or walk.max_segments < 1 or walk.max_steps_per_segment < 1 or walk.transient_stall_iterations < 1 \
            or not 0 < walk.max_change_per_transition <= 1 or not 0 < walk.sample_rate_hz <= 10_000:
        raise ConfigError(f"walk: invalid values {walk}")
    return walk


def load_planner(path: str | Path | None = None) -> PlannerParams:
    """Load and validate planner.yaml (defaults to the packaged one)."""
    path = Path(path) if path else default_config_dir() / "planner.yaml"
    try:
        d = yaml.safe_load(path.read_text())
        b, r, s = d["bounds"], d["reachable"], d.get("solver", {})
        default_profile, profiles = _profiles(d.get("profiles"))
        params = PlannerParams(
            intervals_per_phase=int(d["transcription"]["intervals_per_phase"]),
            dsp_fraction=float(d["timing"]["dsp_fraction"]),
            dsp1_fraction_bounds=_interval("timing.dsp1_fraction_bounds",
                                           d["timing"]["dsp1_fraction_bounds"], allow_equal=True),
            weight=float(d["objective"]["weight"]),
            k_zmp=float(d["objective"]["k_zmp"]),
            tanh_alpha_m=float(d["objective"]["tanh_alpha_m"]),
            zmp_transition_fraction=float(d["zmp_reference"]["transition_fraction"]),
            friction_coefficient=float(d["contact"]["friction_coefficient"]),
            friction_backoff_fraction=float(d["contact"].get("friction_backoff_fraction", 0.0)),
            min_normal_force_body_weights=float(d["contact"].get("min_normal_force_body_weights", 0.0)),
            clearance_height_m=float(d["swing"]["clearance_height_m"]),
            foot_angle_bounds_rad=_interval("bounds.foot_angle_rad", b["foot_angle_rad"]),
            leg_angle_offset_bounds_rad=_interval("bounds.leg_angle_offset_rad", b["leg_angle_offset_rad"]),
            torso_angle_offset_bounds_rad=_interval("bounds.torso_angle_offset_rad",
                                                    b["torso_angle_offset_rad"]),
            angular_rate_bound_rad_s=float(b["angular_rate_rad_s"]),
            angular_acceleration_bound_rad_s2=float(b["angular_acceleration_rad_s2"]),
            contact_force_bound_body_weights=float(b["contact_force_body_weights"]),
            reachable_step_length_m=_interval("reachable.step_length_m", r["step_length_m"]),
            reachable_speed_m_s=_interval("reachable.speed_m_s", r["speed_m_s"]),
            reachable_step_period_s=_interval("reachable.step_period_s", r["step_period_s"]),
            reachable_clearance_height_m=_interval("reachable.clearance_height_m", r["clearance_height_m"]),
            paper_step_length_m=float(d["paper_case"]["step_length_m"]),
            paper_speed_m_s=float(d["paper_case"]["speed_m_s"]),
            reachable_region=_region_rows(r.get("region")),
            reachable_profile_regions={name: _region_rows(rows) for name, rows in
                                       (r.get("region_by_profile") or {}).items()},
            solver=_solver_options(s),
            default_profile=default_profile, profiles=profiles,
            mesh=_mesh_refinement(d.get("mesh_refinement", {})),
            verification=VerificationThresholds(**d.get("verification", {})),
            walk=_walk_params(d.get("walk", {})),
            fallback_weights=tuple(float(w) for w in d["objective"].get("fallback_weights") or ()),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: invalid planner parameters: {exc!r}") from exc
    _validate_planner(params)
    return params


def load_paper_planner() -> PlannerParams:
    """planner.yaml with the paper profile as the default: for the studies that reproduce or measure the paper's
    NLP (reproduce, sweep, benchmark, feasibility map), whatever profiles.default says."""
    return load_planner().with_overrides(default_profile=PAPER_PROFILE)
