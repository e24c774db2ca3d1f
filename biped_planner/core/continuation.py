"""Continuation (homotopy in speed and step length): reach a request from a verified plan in small steps.

A request the default guess cannot solve is often a short walk away from one that verifies: each step
changes speed and step length by at most MAX_STEP_LOG (in log), starts from the previous step's plan
(Planner.plan's start_from: time-scaled primal point), and only the last step, the request itself, has to
pass the verification gate (with mesh refinement). A step that does not converge is halved down to
MIN_STEP_LOG. Used at run time by plan_with_library (a library start that fails) and by the continuation map
(run_map: every grid point re-solved from its verified neighbours until nothing changes, on the pool,
resumable). For a point that stays refused, binding() names the constraint family that stops it: the
worst gate figure of the last step when it converged, else the family whose multipliers weigh most in the
last plan that converged on the way.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import PlannerError, SolverFailedError, VerificationError
from .request import PlanRequest

if TYPE_CHECKING:
    from .config import VerificationThresholds
    from .planner import Planner
    from .solution import GaitPlan

# --- parameters (one place; log steps are dimensionless: log of a speed or step-length ratio) ----------
MAX_STEP_LOG = math.log(1.15)  # largest step: 15 % in speed or step length (issue 23: 15 % steps verified
#                                 three-phase 0.62 -> 0.20 m/s at 0.3 m, 2-10 s each)
MIN_STEP_LOG = math.log(1.02)  # a step that does not converge is halved until it is below 2 %: then give up
MAX_SOLVES = 14  # solves along one path, at most (the final step's refinement rounds count as one)
RUNTIME_MIN_STEPS = 2  # at run time the direct jump from the entry has failed already: at least two steps


class ContinuationError(PlannerError):
    """A continuation path did not reach its request. `code` is the last step's error's (so callers that map
    codes, such as the node, see solver_failed / timeout / verification_failed); `last_plan` is the last plan
    that converged on the way (or the start), `reached` its (speed m/s, step length m), `cause` the error."""

    def __init__(self, message: str, cause: PlannerError | None, last_plan: GaitPlan | None,
                 reached: tuple[float, float], solves: int, fraction: float) -> None:
        super().__init__(message)
        self.code = cause.code if cause is not None else "solver_failed"
        self.cause, self.last_plan, self.reached = cause, last_plan, reached
        self.solves, self.fraction = solves, fraction


@dataclass(frozen=True)
class ContinuationPlan:
    """continue_to's answer: the verified plan of the request and the path's cost."""

    plan: GaitPlan
    solves: int  # planner.plan calls along the path (the final one included)
    time_s: float


def continue_to(planner: Planner, start: GaitPlan, request: PlanRequest, *, min_steps: int = 1,
                max_solves: int = MAX_SOLVES, deadline_s: float | None = None, **plan_kwargs: Any) -> ContinuationPlan:
    """Plan `request` from the plan `start` (same gait and profile) in steps of at most MAX_STEP_LOG, linear in
    (log speed, log step length). Intermediate steps solve on the start's mesh without refinement and are used
    as starts even when the gate refuses them (converged: only the answer must pass); the request itself is
    solved with refinement and must pass. plan_kwargs go to Planner.plan (progress, cancel); the request is
    not checked against the reachable region here (the caller has). Raises ContinuationError, or
    PlanCancelledError at once."""
    plan_kwargs.pop("check_reachable", None)
    t0 = time.perf_counter()
    deadline_s = planner.max_wall_time_s if deadline_s is None else deadline_s
    a = np.log([start.request.speed_m_s, start.request.step_length_m])
    b = np.log([request.speed_m_s, request.step_length_m])
    span = float(np.max(np.abs(b - a)))
    full = 1.0 if span <= MAX_STEP_LOG else MAX_STEP_LOG / span  # step as a fraction of the path
    full = min(full, 1.0 / max(1, min_steps))
    ds, s, current, solves = full, 0.0, start, 0
    cause: PlannerError | None = None

    def fail(why: str) -> ContinuationError:
        r = current.request
        return ContinuationError(
            f"continuation from {start.request.speed_m_s:g} m/s x {start.request.step_length_m:g} m toward "
            f"{request.speed_m_s:g} m/s x {request.step_length_m:g} m stopped at {r.speed_m_s:.4g} m/s x "
            f"{r.step_length_m:.4g} m ({s:.0%} of the way, {solves} solves): {why}"
            + (f"; last error: {cause}" if cause is not None else ""),
            cause, current, (r.speed_m_s, r.step_length_m), solves, s)

    while True:
        if solves >= max_solves:
            raise fail(f"{max_solves} solves")
        if time.perf_counter() - t0 > deadline_s:
            raise fail(f"the path's time limit ({deadline_s:g} s)")
        s_next = min(1.0, s + ds)
        final = s_next >= 1.0 - 1e-9
        v, step = np.exp(a + s_next * (b - a))
        target = request if final else replace(request, speed_m_s=float(v), step_length_m=float(step))
        solves += 1
        try:
            plan = planner.plan(target, start_from=current, refine_mesh=final, check_reachable=False, **plan_kwargs)
        except VerificationError as exc:
            if final:
                cause = exc
                if exc.plan is not None:
                    current, s = exc.plan, 1.0
                raise fail("the request's plan fails the gate") from exc
            cause = exc
            current, s = exc.plan if exc.plan is not None else current, s_next
            ds = min(2.0 * ds, full)
            continue
        except SolverFailedError as exc:  # timeouts too
            cause = exc
            ds *= 0.5
            if ds * span < MIN_STEP_LOG:
                raise fail("the step shrank below the smallest") from exc
            continue
        if final:
            return ContinuationPlan(plan, solves, time.perf_counter() - t0)
        current, s, ds = plan, s_next, min(2.0 * ds, full)


# --- why a point is refused --------------------------------------------------------------------------
# Constraint families by the path-inequality row names of the transcription, and each family's unit of
# relaxation: the gate's tolerance of it (planner.yaml verification), so multipliers of rows in rad, m, body
# weights or N m compare as "objective change if the limit gave by one gate tolerance".
ROW_FAMILIES = {
    "joint_limit": ("joint position limit", "joint_position_tolerance_rad"),
    "joint_velocity_limit": ("joint velocity limit", "joint_velocity_tolerance_rad_s"),
    "friction_cone": ("friction cone", "force_tolerance_body_weights"),
    "zmp_in_support_polygon": ("ZMP in the support polygon", "zmp_outside_support_m"),
    "swing_clearance": ("swing clearance", "distance_tolerance_m"),
    "above_ground": ("feet above the ground", "distance_tolerance_m"),
    "landing_cone": ("landing cone", "distance_tolerance_m"),
}
# Box bounds of the decision variables by block kind: (family, unit of relaxation in physical units).
ACCELERATION_UNIT_RAD_S2 = 0.4  # 1e-3 of planner.yaml's 400 rad/s^2 box (no gate figure of its own)
DURATION_UNIT_S = 1e-3  # one dense sample (verification.dense_max_spacing_s)
BOUND_FAMILIES = {
    "q": ("segment angle bounds / hip height", "joint_position_tolerance_rad"),
    "qd": ("angular rate bound", "joint_velocity_tolerance_rad_s"),
    "qdd": ("angular acceleration bound", ACCELERATION_UNIT_RAD_S2),
    "u": ("joint effort limit", "effort_tolerance_n_m"),
    "lam": ("contact force bound", "force_tolerance_body_weights"),
    "lam_normal": ("unilateral contact / minimum normal load", "force_tolerance_body_weights"),
    "duration": ("DSP duration bounds", DURATION_UNIT_S),
}
# The gate's figures (solution.verify) by family, when the last step converged and the gate refused it.
GATE_FAMILIES = {
    "max_dynamics_residual": ("dynamics residual / mesh", "dynamics_residual_rel"),
    "max_friction_violation_body_weights": ("friction cone", "force_tolerance_body_weights"),
    "max_unilateral_violation_body_weights": ("unilateral contact / minimum normal load",
                                              "force_tolerance_body_weights"),
    "max_clearance_violation_m": ("swing clearance", "distance_tolerance_m"),
    "max_joint_position_violation_rad": ("joint position limit", "joint_position_tolerance_rad"),
    "max_joint_velocity_violation_rad_s": ("joint velocity limit", "joint_velocity_tolerance_rad_s"),
    "max_effort_violation_n_m": ("joint effort limit", "effort_tolerance_n_m"),
    "max_zmp_outside_support_m": ("ZMP in the support polygon", "zmp_outside_support_m"),
    "max_landing_cone_violation_m": ("landing cone", "distance_tolerance_m"),
    "max_contact_drift_m": ("contact drift", "contact_drift_m"),
    "periodicity_error": ("periodicity", "periodicity"),
}


def _unit(thresholds: VerificationThresholds, unit: str | float) -> float:
    return float(getattr(thresholds, unit)) if isinstance(unit, str) else float(unit)


def multiplier_families(planner: Planner, plan: GaitPlan) -> dict[str, float]:
    """Per constraint family, the sum of |multiplier| x its unit of relaxation over the family's inequality
    rows and (not fixed) variable bounds of a converged plan, as shares of the total (largest first). Empty
    when the plan carries no multipliers."""
    lam = plan.raw_multipliers or {}
    if "lam_g" not in lam or "lam_x" not in lam:
        return {}
    tr = planner.solver_for(plan.gait.name, plan.mesh.counts, plan.request.profile).transcription
    th = planner.params.verification
    lam_g, lam_x = np.abs(np.asarray(lam["lam_g"]).ravel()), np.abs(np.asarray(lam["lam_x"]).ravel())
    if lam_g.size != tr.lbg.size or lam_x.size != tr.layout.size:
        return {}
    scores: dict[str, float] = {}
    row = 0
    for block in tr.constraint_blocks:
        if block.name.endswith(".path_ineq"):
            fn = tr.path_functions[block.name.split(".")[0]]
            names = [fn.ineq_names[i] for i in fn.nlp_ineq_rows]
            values = lam_g[row:row + block.size].reshape(-1, len(names))  # one row per collocation point
            for k, name in enumerate(names):
                family, unit = ROW_FAMILIES.get(name, (name, 1.0))
                scores[family] = scores.get(family, 0.0) + float(values[:, k].sum()) * _unit(th, unit)
        row += block.size
    lbx, ubx = tr.bounds(plan.request)
    free = lbx < ubx
    for ph in tr.gait.phases:
        for kind in ("q", "qd", "qdd", "u", "lam", "duration"):
            off, rows, cols = tr.layout.blocks[f"{ph.name}.{kind}"]
            sl = slice(off, off + rows * cols)
            values = (lam_x[sl] * free[sl]).reshape(cols, rows) / tr.layout.scales[f"{ph.name}.{kind}"]
            if kind == "lam":
                normal = np.array([n.endswith("_fy") for n in ph.force_names])
                parts = {"lam_normal": values[:, normal].sum(), "lam": values[:, ~normal].sum()}
            else:
                parts = {kind: values.sum()}
            for key, total in parts.items():
                family, unit = BOUND_FAMILIES[key]
                scores[family] = scores.get(family, 0.0) + float(total) * _unit(th, unit)
    total = sum(scores.values())
    if total <= 0.0:
        return {}
    return dict(sorted(((k, v / total) for k, v in scores.items() if v > 0.0), key=lambda kv: -kv[1]))


def gate_family(figures: dict[str, float], thresholds: VerificationThresholds) -> tuple[str, float] | None:
    """The gate figure furthest over its threshold (family, figure / threshold), or None if none is over."""
    worst = None
    for key, (family, unit) in GATE_FAMILIES.items():
        if key in figures:
            ratio = float(figures[key]) / _unit(thresholds, unit)
            if ratio > 1.0 and (worst is None or ratio > worst[1]):
                worst = (family, ratio)
    return worst


def binding(planner: Planner, error: PlannerError, fallback_plan: GaitPlan | None = None) -> str:
    """One line naming the constraint that binds where a request stays refused (see the module docstring):
    the worst gate figure when the request's own plan converged, else the largest multiplier family of the
    last plan that converged on the way (or fallback_plan, e.g. the nearest verified plan)."""
    cause = error.cause if isinstance(error, ContinuationError) else error
    last = error.last_plan if isinstance(error, ContinuationError) else None
    parts = []
    if isinstance(cause, VerificationError):
        worst = gate_family(cause.figures, planner.params.verification)
        if worst is not None:
            parts.append(f"{worst[0]} (gate figure {worst[1]:.3g} x its threshold)")
        last = cause.plan if cause.plan is not None else last
    elif isinstance(cause, SolverFailedError):
        parts.append(f"IPOPT {cause.status}")
    for plan in (last, fallback_plan):
        if plan is None:
            continue
        shares = multiplier_families(planner, plan)
        if shares:
            top = list(shares.items())[:2]
            r = plan.request
            parts.insert(0 if not isinstance(cause, VerificationError) else len(parts),
                         f"{top[0][0]} ({top[0][1]:.0%} of the multipliers at {r.speed_m_s:.3g} m/s x "
                         f"{r.step_length_m:.3g} m; next {top[1][0]} {top[1][1]:.0%})" if len(top) > 1 else
                         f"{top[0][0]} (multipliers at {r.speed_m_s:.3g} m/s x {r.step_length_m:.3g} m)")
            break
    return "; ".join(parts) or (type(cause).__name__ if cause is not None else "unknown")


def binding_family(text: str) -> str:
    """The family named first in a binding() line (what the map's table and the UNREACHABLE message show);
    family names hold no " (" for this reason."""
    return text.split(" (")[0].split(";")[0].strip()
