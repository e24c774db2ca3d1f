"""The planning core's entry point: plan(request) -> GaitPlan. No ROS here."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .config import PlannerParams, RobotParams, load_planner, load_robot
from .errors import SolverFailedError, SolverTimeoutError
from .gaits import GAIT_TYPES, make_gait
from .guess import GuessBuilder
from .model import BipedModel
from .request import PlanRequest, validate_request
from .solution import GaitPlan, PhaseTrajectory, SolverStats, compute_metrics, verify
from .transcription import GaitTranscription

SUCCESS_STATUSES = ("Solve_Succeeded",)
# IPOPT warm start from a neighbouring solution (time-scaled to the new period): keep the point and the
# multipliers, start with a small barrier. Two-phase neighbours (+-5/10 %): mu_init 1e-6 median 3.1 s,
# 1e-4 1.7 s (fewest iterations), 1e-2 1.65 s.
WARM_START_OPTIONS = {
    "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-4, "ipopt.warm_start_bound_push": 1e-9,
    "ipopt.warm_start_bound_frac": 1e-9, "ipopt.warm_start_slack_bound_push": 1e-9,
    "ipopt.warm_start_slack_bound_frac": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9,
}
TIMEOUT_STATUSES = ("Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded")


@dataclass
class _GaitSolver:
    transcription: GaitTranscription
    solver: ca.Function
    guesses: GuessBuilder
    constraint_fn: ca.Function
    build_time_s: float
    options: dict
    warm_solver: ca.Function | None = None


class Planner:
    """Holds the model and one NLP per gait, built on first use and kept for the process's lifetime."""

    def __init__(self, robot: RobotParams | None = None, params: PlannerParams | None = None,
                 ipopt_options: dict | None = None) -> None:
        self.robot = robot or load_robot()
        self.params = params or load_planner()
        self.model = BipedModel(self.robot)
        self._ipopt_options = ipopt_options or {}
        self._solvers: dict[str, _GaitSolver] = {}
        self._build_locks = {g: threading.Lock() for g in GAIT_TYPES}  # one per gait: builds don't queue

    def solver_for(self, gait_type: str) -> _GaitSolver:
        """The (cached) NLP and solver of a gait."""
        with self._build_locks[gait_type]:
            if gait_type not in self._solvers:
                t0 = time.perf_counter()
                tr = GaitTranscription(self.model, make_gait(gait_type, self.params.dsp1_fraction_bounds),
                                       self.params)
                s = self.params.solver
                opts = {
                    "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
                    "ipopt.max_iter": s.max_iter, "ipopt.tol": s.tol, "ipopt.constr_viol_tol": s.constr_viol_tol,
                    "ipopt.acceptable_tol": s.acceptable_tol, "ipopt.max_wall_time": s.max_wall_time_s,
                    "ipopt.linear_solver": s.linear_solver,
                }
                opts.update(self._ipopt_options)
                solver = ca.nlpsol(f"plan_{gait_type}", "ipopt", tr.nlp, opts)
                constraint_fn = ca.Function("g", [tr.x, tr.p], [tr.g])
                self._solvers[gait_type] = _GaitSolver(tr, solver, GuessBuilder(tr), constraint_fn,
                                                       time.perf_counter() - t0, opts)
            return self._solvers[gait_type]

    def warm_up(self, gait_types: tuple[str, ...] = GAIT_TYPES) -> None:
        """Build the NLPs ahead of the first request."""
        for g in gait_types:
            self.solver_for(g)

    def plan(self, request: PlanRequest, *, warm_start: GaitPlan | None = None,
             solver_options: dict | None = None) -> GaitPlan:
        """Validate, solve and verify one periodic step. Raises a PlannerError subclass on failure.

        warm_start: a converged plan of the same gait (a neighbouring request) to start from, with its
        multipliers. solver_options: extra IPOPT options for this call (builds a one-off solver).
        """
        request = validate_request(request, self.params)
        gs = self.solver_for(request.gait_type)
        tr = gs.transcription
        lbx, ubx = tr.bounds(request)
        p = np.array(tr.param_vector(request))
        solver, extra = gs.solver, {}
        if warm_start is not None:
            if warm_start.gait.name != request.gait_type or warm_start.raw_solution is None:
                raise ValueError("warm_start must be a plan of the same gait")
            x0 = np.clip(self._time_scaled(tr, warm_start, request), lbx, ubx)
            extra = {"lam_x0": warm_start.raw_multipliers["lam_x"], "lam_g0": warm_start.raw_multipliers["lam_g"]}
            if gs.warm_solver is None:
                gs.warm_solver = ca.nlpsol(f"warm_{request.gait_type}", "ipopt", tr.nlp,
                                           {**gs.options, **WARM_START_OPTIONS})
            solver = gs.warm_solver
        else:
            x0 = (gs.guesses.random(request, lbx, ubx) if request.guess == "random"
                  else gs.guesses.default(request, lbx, ubx))
        if solver_options:
            solver = ca.nlpsol("plan_custom", "ipopt", tr.nlp, {**gs.options, **solver_options})
        t0 = time.perf_counter()
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=tr.lbg, ubg=tr.ubg, p=p, **extra)
        solve_time = time.perf_counter() - t0
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iterations = int(stats.get("iter_count", -1))
        if status not in SUCCESS_STATUSES:
            err = SolverTimeoutError if status in TIMEOUT_STATUSES else SolverFailedError
            raise err(status, iterations, solve_time)
        x = np.asarray(sol["x"]).ravel()
        g = np.asarray(gs.constraint_fn(x, p)).ravel()
        violation = float(np.max(np.maximum(tr.lbg - g, 0) + np.maximum(g - tr.ubg, 0), initial=0.0))
        violation = max(violation, float(np.max(np.maximum(lbx - x, 0) + np.maximum(x - ubx, 0))))
        plan = GaitPlan(
            gait=tr.gait, request=request, phases=self._phases(tr, x, request), model=self.model,
            solver=SolverStats(status=status, success=True, iterations=iterations, solve_time_s=solve_time,
                               build_time_s=gs.build_time_s, n_variables=tr.layout.size,
                               n_constraints=int(tr.g.numel()), objective=float(sol["f"])),
            raw_solution=x, raw_multipliers={"lam_x": np.asarray(sol["lam_x"]).ravel(),
                                             "lam_g": np.asarray(sol["lam_g"]).ravel()})
        plan.metrics = compute_metrics(plan)
        plan.verification = verify(plan, tr.path_functions, p, violation)
        return plan

    @staticmethod
    def _time_scaled(tr: GaitTranscription, previous: GaitPlan, request: PlanRequest) -> np.ndarray:
        """The previous solution stretched to the new step period: rates x s, accelerations x s^2, durations / s."""
        x = previous.raw_solution.copy()
        s = previous.period_s / request.step_period_s
        for ph in tr.gait.phases:
            for name, factor in (("qd", s), ("qdd", s * s), ("duration", 1.0 / s)):
                block = f"{ph.name}.{name}"
                tr.layout.put(x, block, tr.layout.get(x, block) * factor)
        return x

    def _phases(self, tr: GaitTranscription, x: np.ndarray, request: PlanRequest) -> list[PhaseTrajectory]:
        m = self.model
        groups = {k: float(v) for k, v in tr.group_durations(np.array(tr.param_vector(request))).items()}
        anchors = {k: (float(a), float(b)) for k, (a, b) in tr.zmp_reference_anchors(request.step_length_m).items()}
        out, t, elapsed, swapped = [], 0.0, {"ssp": 0.0, "dsp": 0.0}, False
        for ph in tr.gait.phases:
            get = lambda name, ph=ph: tr.layout.get(x, f"{ph.name}.{name}")  # noqa: E731
            swapped = swapped or ph.starts_with_reset
            dur = float(get("duration")[0, 0])
            out.append(PhaseTrajectory(
                phase=ph, t_start=t, duration=dur, swapped=swapped,
                frame_offset_x=request.step_length_m if swapped else 0.0,
                q=get("q"), qd=get("qd"), qdd=get("qdd"), u=get("u"), forces=get("lam") * m.body_weight_n,
                group_offset=elapsed[ph.group], group_duration=groups[ph.group],
                zmp_reference=anchors[ph.group]))
            t += dur
            elapsed[ph.group] += dur
        return out


_default_planner: Planner | None = None


def plan(request: PlanRequest) -> GaitPlan:
    """Plan with a process-wide default Planner (built on first call)."""
    global _default_planner
    if _default_planner is None:
        _default_planner = Planner()
    return _default_planner.plan(request)
