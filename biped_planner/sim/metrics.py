"""Figures of merit of a simulated run against its plan (SI units in the names)."""

from __future__ import annotations

import numpy as np

from ..core.config import load_robot
from .joint_pd import statics_for
from .mjcf import LEGS
from .reference import Reference, other_leg
from .runner import STOP_REASONS, SimRun

IMPACT_WINDOW_S = 0.05  # heel strike +- this: where the landing foot's peak normal force is taken
TOUCHDOWN_WINDOW_S = 0.08  # a touchdown is looked for within this of the planned heel strike
TOUCHDOWN_FORCE_N = 2.0  # normal force that counts as the landing foot touching
EARLY_DSP_S = 0.03  # the landing foot's load over this long after the planned strike, against the plan's


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else float("nan")


def ssp_joint_angles(ref: Reference) -> np.ndarray:
    """(6, n) joint angles of the first step's single support, in the model's order (support ankle, knee,
    hip, swing hip, knee, ankle); the steps repeat, so one is enough."""
    rows = [2, 1, 0, 3, 4, 5] if ref.support_leg(0) == LEGS[0] else [5, 4, 3, 0, 1, 2]
    return ref.positions[rows][:, ref.t < ref.heel_strike_s(0)]


def joint_pd_statics(ref: Reference, kp: float, kd: float, torso_mass_scale: float = 1.0) -> dict[str, float]:
    """The plan's single support under a uniform joint PD (biped_planner.sim.joint_pd), planned robot: the largest
    stiffness floor (N m/rad), the largest frozen-posture sway rate at these gains (1/s), and the largest
    static joint error (rad) a torso torso_mass_scale times heavier leaves at this kp."""
    floor, rate, error = statics_for(load_robot()).worst(ssp_joint_angles(ref), kp, kd, torso_mass_scale)
    return {"ssp_stiffness_floor_n_m_rad": floor, "ssp_sway_rate_1_s": rate, "ssp_torso_mass_static_error_rad": error}


def run_metrics(run: SimRun) -> dict[str, object]:
    """Steps walked, why it stopped, tracking, PD / FF ratio, impacts, support-foot tipping and slip, speed."""
    ref, cfg = run.reference, run.config
    joint_error = run.qpos[:, 3:] - run.q_ref
    pd = run.torque - run.feed_forward
    impact_sim, impact_plan = [], []
    tipping, slip = [], []
    timing, load_ratio, landing_slide = [], [], []
    for step in range(ref.num_steps):
        strike = ref.heel_strike_s(step)
        leg = LEGS.index(other_leg(ref.support_leg(step)))
        if run.t[-1] >= strike + TOUCHDOWN_WINDOW_S:
            near = np.abs(run.t - strike) <= TOUCHDOWN_WINDOW_S
            touching = run.foot_force[near, leg, 1] > TOUCHDOWN_FORCE_N
            timing.append(float(run.t[near][np.argmax(touching)] - strike) if touching.any() else float("nan"))
            early = (run.t >= strike) & (run.t <= strike + EARLY_DSP_S)
            plan_early = (ref.t >= strike) & (ref.t <= strike + EARLY_DSP_S)
            planned = float(ref.foot_forces[2 * leg + 1, plan_early].mean())
            if planned > TOUCHDOWN_FORCE_N:
                load_ratio.append(float(run.foot_force[early, leg, 1].mean()) / planned)
        # Double support after this strike: the plan holds the landing heel where it struck.
        dsp = (run.t >= strike) & (run.t < (step + 1) * ref.period_s)
        if dsp.any() and run.t[-1] >= (step + 1) * ref.period_s:
            heel_x = run.foot_points[dsp, leg, 0, 0]
            landing_slide.append(float(heel_x.max() - heel_x.min()))
        window = np.abs(run.t - strike) <= IMPACT_WINDOW_S
        if window.any() and run.t[-1] >= strike + IMPACT_WINDOW_S:
            impact_sim.append(float(run.foot_force[window, leg, 1].max()))
            plan_window = np.abs(ref.t - strike) <= IMPACT_WINDOW_S
            impact_plan.append(float(ref.foot_forces[2 * leg + 1, plan_window].max()))
        # Single support of this step: the support foot should stay flat and still.
        ssp = (run.t >= step * ref.period_s) & (run.t < strike)
        if ssp.any():
            support = LEGS.index(ref.support_leg(step))
            tipping.append(float(np.abs(run.foot_pitch[ssp, support]).max()))
            heel_x = run.foot_points[ssp, support, 0, 0]
            slip.append(float(heel_x.max() - heel_x.min()))
    walked_time = max(run.t[-1], 1e-9)
    return {
        "gait": ref.label, "kp_n_m_rad": cfg.kp_n_m_rad, "kd_n_m_s_rad": cfg.kd,
        "torso_mass_scale": cfg.torso_mass_scale, "steps_planned": ref.num_steps,
        "steps_walked": run.steps_walked, "stop_reason": run.stop_reason,
        "stop_explanation": STOP_REASONS[run.stop_reason], "t_stop_s": run.t_stop_s,
        "rms_joint_error_rad": _rms(joint_error), "max_joint_error_rad": float(np.abs(joint_error).max()),
        "rms_torso_pitch_error_rad": _rms(run.qpos[:, 2] - np.interp(run.t, ref.t, ref.torso_pitch)),
        "pd_ff_torque_ratio": _rms(pd) / max(_rms(run.feed_forward), 1e-12),
        "touchdown_timing_errors_s": timing,  # per heel strike: first contact - planned (nan: none within 80 ms)
        "max_touchdown_timing_error_s": max((abs(x) for x in timing if x == x), default=float("nan")),
        "missed_touchdowns": sum(x != x for x in timing),
        "min_early_dsp_load_ratio": min(load_ratio, default=float("nan")),
        "peak_impact_force_n": max(impact_sim, default=float("nan")),
        "planned_peak_impact_force_n": max(impact_plan, default=float("nan")),
        "max_support_foot_pitch_rad": max(tipping, default=float("nan")),
        "max_support_foot_slip_m": max(slip, default=float("nan")),
        "landing_heel_slide_m": landing_slide,  # per double support: the landing heel's x range
        "max_landing_heel_slide_m": max(landing_slide, default=float("nan")),
        "speed_achieved_m_s": float((run.qpos[-1, 0] - run.qpos[0, 0]) / walked_time),
        "speed_planned_m_s": ref.speed_m_s,
        "min_hip_height_m": float(run.qpos[:, 1].min()), "planned_min_hip_height_m": float(ref.hip[1].min()),
        **joint_pd_statics(ref, cfg.kp_n_m_rad, cfg.kd, cfg.torso_mass_scale),
    }


METRIC_ROWS = (
    ("steps_walked", "steps walked", "{}"), ("stop_reason", "stopped because", "{}"),
    ("rms_joint_error_rad", "RMS joint error (rad)", "{:.4f}"),
    ("max_joint_error_rad", "max joint error (rad)", "{:.4f}"),
    ("rms_torso_pitch_error_rad", "RMS torso pitch error (rad)", "{:.4f}"),
    ("pd_ff_torque_ratio", "PD / FF torque (RMS ratio)", "{:.3f}"),
    ("max_touchdown_timing_error_s", "worst touchdown timing error (s)", "{:.4f}"),
    ("missed_touchdowns", "heel strikes without contact within 80 ms", "{}"),
    ("min_early_dsp_load_ratio", "landing-foot load, first 30 ms / planned (min)", "{:.2f}"),
    ("peak_impact_force_n", "peak heel-strike force (N)", "{:.0f}"),
    ("planned_peak_impact_force_n", "planned force, same window (N)", "{:.0f}"),
    ("max_support_foot_pitch_rad", "support-foot tipping in SSP (rad)", "{:.4f}"),
    ("max_support_foot_slip_m", "support-foot slip in SSP (m)", "{:.4f}"),
    ("max_landing_heel_slide_m", "landing-heel slide in DSP (m)", "{:.4f}"),
    ("speed_achieved_m_s", "speed achieved (m/s)", "{:.4f}"),
    ("speed_planned_m_s", "speed planned (m/s)", "{:.4f}"),
    ("min_hip_height_m", "min hip height (m)", "{:.4f}"),
    ("ssp_stiffness_floor_n_m_rad", "SSP joint-PD stiffness floor (N m/rad)", "{:.0f}"),
    ("ssp_sway_rate_1_s", "SSP sway rate at these gains (1/s, > 0 grows)", "{:+.2f}"),
    ("ssp_torso_mass_static_error_rad", "SSP static joint error from the torso mass error (rad)", "{:.4f}"),
)


def format_metrics(metrics: dict[str, object]) -> str:
    """Readable two-column table of run_metrics."""
    rows = [(label, fmt.format(metrics[key]) if metrics[key] == metrics[key] else "-")
            for key, label, fmt in METRIC_ROWS]
    width = max(len(label) for label, _ in rows)
    return "\n".join(f"{label.ljust(width)}  {value}" for label, value in rows)
