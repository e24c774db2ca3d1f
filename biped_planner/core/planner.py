"""The planning core's entry point: plan(request) -> GaitPlan, verified. No ROS here.

A plan is answered only if it passes the verification gate (planner.yaml, verification) on the dense
resampling of its interpolants. The first solve uses the uniform mesh of intervals_per_phase; while the
gate fails, the mesh is refined where the dense figures say (biped_planner.core.mesh) and the problem is
solved again from the previous plan resampled on the new mesh, up to mesh_refinement.max_rounds.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from .config import PlannerParams, RobotParams, SolverOptions, load_planner, load_robot
from .derivatives import CACHE_ENV, nlp_derivatives
from .errors import PlanCancelledError, SolverFailedError, SolverTimeoutError, VerificationError
from .gaits import make_gait
from .guess import GuessBuilder
from .mesh import refine
from .model import BipedModel
from .request import PlanRequest, validate_request
from .sensitivity import KKTSystem, PrimalDual, Sensitivity
from .solution import (
    INEQUALITY_FIGURES,
    INEQUALITY_TOLERANCES,
    METRIC_NAMES,
    GaitPlan,
    PhaseTrajectory,
    SolverStats,
    compute_metrics,
    verify,
)
from .transcription import GaitTranscription, Mesh

SUCCESS_STATUSES = ("Solve_Succeeded",)
# A walk's transient step may also end at IPOPT's acceptable level (planner.yaml solver.acceptable_tol): its
# standing phase's force distribution is flat in the objective, and the last digits of the dual infeasibility
# come slowly. The verification gate judges its physics on the dense resampling like every other plan's.
TRANSIENT_SUCCESS_STATUSES = SUCCESS_STATUSES + ("Solved_To_Acceptable_Level",)
# For the same reason a transient step's dual infeasibility keeps bouncing between 1e-6 and 1e-3 at a converged
# point (objective and constraints settled to 1e-11): stop at 1e-6, or after 5 iterations at 1e-4. Optimality
# only; the gate's thresholds are the same for every step (docs/walking.md).
TRANSIENT_OPTIONS = {"ipopt.tol": 1e-6, "ipopt.acceptable_tol": 1e-4, "ipopt.acceptable_iter": 5,
                     "ipopt.acceptable_constr_viol_tol": 1e-9}
TIMEOUT_STATUSES = ("Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded")
# IPOPT warm start from a neighbouring solution (time-scaled to the new period): keep the point and the
# multipliers, start with a small barrier (docs/benchmark.md, "What was tried").
WARM_START_OPTIONS = {
    "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-4, "ipopt.warm_start_bound_push": 1e-9,
    "ipopt.warm_start_bound_frac": 1e-9, "ipopt.warm_start_slack_bound_push": 1e-9,
    "ipopt.warm_start_slack_bound_frac": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9,
}
# A start from a plan (a gait library entry time-scaled to the request, or a refinement round's resampled
# plan), primal point only: a small barrier, the point pushed 1e-3 inside its bounds (fewest iterations through
# the gate on the shipped library; docs/benchmark.md).
RESUME_OPTIONS = {"ipopt.mu_init": 1e-4, "ipopt.bound_push": 1e-3, "ipopt.bound_frac": 1e-3}
# A start from a predicted optimum (core.sensitivity: a library entry + its sensitivities x the parameter change):
# point and multipliers kept, the barrier at the entry's own final value (its complementarity, ~1e-9), so that
# near the entry the solve is a few Newton steps (docs/benchmark.md, "Predictor-corrector starts"). At most
# PREDICTED_MAX_ITER iterations: a prediction that needs more is no better than the plain library start that
# follows (measured: one took 127 iterations where the library start took 30).
PREDICTED_MAX_ITER = 20
PREDICTED_OPTIONS = {**WARM_START_OPTIONS, "ipopt.mu_init": 1e-9, "ipopt.max_iter": PREDICTED_MAX_ITER}
# MUMPS ordering of a walk's transient steps by kind where planner.yaml's solver.mumps_pivot_order names no
# "GAIT/KIND" key (other kinds: the base gait's, i.e. AMD for three-phase, 7 for two-phase). Interleaved A/B runs
# on a loaded 2-core machine (issue 35, docs/benchmark.md "Walks through the node"): a two-phase initiation takes
# 69 iterations under AMD (0) against 82 under MUMPS's own choice (7), 0.5-0.8x per iteration; three-phase
# initiations and terminations also favour AMD (84 against 103 iterations; 92 against 21-65 iterations inside the
# same 120 s limit); a two-phase termination does not (302 against 262 iterations, per iteration within the noise).
TRANSIENT_PIVOT_ORDERS = {"initiation": 0}
PROGRESS_PERIOD_S = 0.1  # progress callbacks at most 10 Hz
# A solve given stall_iterations (a walk's transient attempts) is stalled when its primal infeasibility, while
# above STALL_MIN_PRIMAL, has not fallen by STALL_PRIMAL_REL (relative) and its objective has not moved by
# STALL_OBJECTIVE_REL (relative) for that many iterations: a failing three-phase transition sat at 2.339e-4 (to
# 10 digits) and objective 183.3388 (to 1e-8) from iteration 53 to 1115.
STALL_MIN_PRIMAL = 1e-6
STALL_PRIMAL_REL = 1e-3
STALL_OBJECTIVE_REL = 1e-6
RESTORE_NLPS = 2  # NLPs kept apart for judging stored solutions on meshes no request solves on


@dataclass(frozen=True)
class SolveProgress:
    """One IPOPT iteration as reported to a progress callback (infeasibilities of the scaled NLP)."""

    iteration: int  # within the current refinement round
    objective: float
    primal_infeasibility: float  # largest violation of a constraint or bound
    dual_infeasibility: float  # largest |gradient of the Lagrangian|
    refinement_round: int  # 0 = the first mesh
    intervals_per_phase: tuple[int, ...]
    elapsed_s: float  # since plan() started


class _IterationHook(ca.Callback):
    """IPOPT's intermediate callback: reports progress, stops on cancel or at the overall deadline."""

    def __init__(self, name: str, nx: int, ng: int, np_: int) -> None:
        ca.Callback.__init__(self)
        self.nx, self.ng, self.np_ = nx, ng, np_
        self.handler: Callable[[dict], bool] | None = None
        self.construct(name, {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "stop"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        n = ca.nlpsol_out(i)
        sizes = {"f": 1, "x": self.nx, "lam_x": self.nx, "g": self.ng, "lam_g": self.ng, "lam_p": self.np_}
        return ca.Sparsity.dense(sizes[n]) if n in sizes else ca.Sparsity(0, 0)

    def eval(self, arg: list) -> list:
        if self.handler is None:
            return [0]
        values = {ca.nlpsol_out(i): a for i, a in enumerate(arg)}
        return [1 if self.handler(values) else 0]


@dataclass
class _GaitSolver:
    """One NLP (gait x interval counts) and its solvers, built once per process."""

    transcription: GaitTranscription
    guesses: GuessBuilder
    constraint_fn: ca.Function
    build_time_s: float  # transcription, then every solver variant built so far
    options: dict
    hook: _IterationHook
    lock: threading.Lock = field(default_factory=threading.Lock)  # one solve at a time
    build_lock: threading.Lock = field(default_factory=threading.Lock)
    # Solvers (each holds its own derivative functions: ~100-400 MB), built on first use only: a refined
    # mesh is only ever solved from a resampled plan ("resume"), the first mesh from a guess ("cold").
    variants: dict[str, ca.Function] = field(default_factory=dict)
    objective_fn: ca.Function | None = None
    kkt: KKTSystem | None = None  # built on first use (a library's sensitivities)
    derivatives: str = "casadi"  # solver.derivatives, added to `options` by solver_options() (first solver built)

    def solver_options(self) -> dict:
        """The nlpsol options, with the NLP's derivative functions (built on first call: an NLP that only judges
        stored solutions, a restore, never needs them)."""
        with self.build_lock:
            if self.derivatives != "casadi":
                t0 = time.perf_counter()
                self.options.update(nlp_derivatives(self.transcription, self.derivatives))
                self.derivatives = "casadi"
                self.build_time_s += time.perf_counter() - t0
            return self.options

    def variant(self, kind: str) -> ca.Function:
        """The solver for a kind of start: 'cold', 'warm' (point + multipliers), 'resume' (point only) or
        'predicted' (a predicted optimum: point + multipliers, the smallest barrier)."""
        extra = {"cold": {}, "warm": WARM_START_OPTIONS, "resume": RESUME_OPTIONS, "predicted": PREDICTED_OPTIONS}[kind]
        options = self.solver_options()
        with self.build_lock:
            if kind not in self.variants:
                t0 = time.perf_counter()
                name = f"{kind}_{self.transcription.gait.ident}_{'_'.join(map(str, self.transcription.counts))}"
                self.variants[kind] = ca.nlpsol(name, "ipopt", self.transcription.nlp, {**options, **extra})
                self.build_time_s += time.perf_counter() - t0
            return self.variants[kind]

    @property
    def solver(self) -> ca.Function:
        """The cold-start solver (built on first use)."""
        return self.variant("cold")


class _Run:
    """Book-keeping of one plan() call across refinement rounds: progress, cancel, deadline."""

    def __init__(self, progress: Callable[[SolveProgress], None] | None, cancel: threading.Event | None,
                 deadline_s: float, max_iterations: int | None = None, stall_iterations: int | None = None) -> None:
        self.progress, self.cancel, self.deadline_s = progress, cancel, deadline_s
        self.max_iterations = max_iterations  # per solve (None: IPOPT's max_iter only)
        self.stall_iterations = stall_iterations  # per solve: give up when stalled this long (None: never)
        self.capped = False  # the last solve stopped by max_iterations or stall_iterations ("why": capped_status)
        self.capped_status = ""
        self.stall_reference: tuple[int, float, float] = (0, np.inf, np.inf)  # (iteration, primal, objective)
        self.t0 = time.perf_counter()
        self.solved_s = 0.0  # IPOPT time of the finished rounds (NLP builds do not count)
        self.solve_start = self.t0
        self.round, self.counts, self.iteration = 0, (), 0
        self.last_report = -np.inf
        self.cancelled = self.timed_out = False
        self.lbg = self.ubg = self.lbx = self.ubx = self.p = None
        self.grad: ca.Function | None = None

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def on_iteration(self, values: dict) -> bool:
        """Called by IPOPT each iteration; True stops the solve."""
        self.iteration += 1
        if self.cancel is not None and self.cancel.is_set():
            self.cancelled = True
            return True
        if self.solved_s + time.perf_counter() - self.solve_start > self.deadline_s:
            self.timed_out = True
            return True
        if self.max_iterations is not None and self.iteration > self.max_iterations:
            self.capped, self.capped_status = True, "Maximum_Iterations_Exceeded"
            return True
        now = self.elapsed()  # since plan() started (builds included), as reported
        report = self.progress is not None and now - self.last_report >= PROGRESS_PERIOD_S
        if report or self.stall_iterations is not None:
            x = np.asarray(values["x"]).ravel()
            g = np.asarray(values["g"]).ravel()
            primal = float(max(np.max(np.maximum(self.lbg - g, 0) + np.maximum(g - self.ubg, 0), initial=0.0),
                               np.max(np.maximum(self.lbx - x, 0) + np.maximum(x - self.ubx, 0), initial=0.0)))
            if self.stalled(primal, float(values["f"])):
                self.capped, self.capped_status = True, "Stalled"
                return True
        if report:
            self.last_report = now
            grad = np.asarray(self.grad(x, self.p, 1.0, values["lam_g"])[2]).ravel()
            dual = float(np.max(np.abs(grad + np.asarray(values["lam_x"]).ravel()), initial=0.0))
            self.progress(SolveProgress(self.iteration, float(values["f"]), primal, dual, self.round, self.counts,
                                        now))
        return False

    def stalled(self, primal: float, objective: float) -> bool:
        """No progress for stall_iterations iterations: the primal infeasibility, above STALL_MIN_PRIMAL, has not
        fallen by STALL_PRIMAL_REL and the objective has not moved by STALL_OBJECTIVE_REL since the reference."""
        if self.stall_iterations is None:
            return False
        start, ref_primal, ref_objective = self.stall_reference
        if (primal < ref_primal * (1 - STALL_PRIMAL_REL) or primal <= STALL_MIN_PRIMAL
                or abs(objective - ref_objective) > STALL_OBJECTIVE_REL * max(abs(ref_objective), 1.0)):
            self.stall_reference = (self.iteration, primal, objective)
            return False
        return self.iteration - start >= self.stall_iterations


def _serialized(method: Callable) -> Callable:
    """Run a Planner method under the planner's API lock (one plan / restore / warm-up at a time)."""

    @functools.wraps(method)
    def locked(self, *args, **kwargs):
        with self._api_lock:
            return method(self, *args, **kwargs)

    return locked


class Planner:
    """Holds the model and the NLPs (per gait and interval counts), built on first use and kept."""

    def __init__(self, robot: RobotParams | None = None, params: PlannerParams | None = None,
                 ipopt_options: dict | None = None) -> None:
        self.robot = robot or load_robot()
        self.params = params or load_planner()
        self.model = BipedModel(self.robot)
        self._ipopt_options = ipopt_options or {}
        # NLPs by (gait, interval counts, profile), least recently used first.
        self._solvers: OrderedDict[tuple[str, tuple[int, ...], str], _GaitSolver] = OrderedDict()
        self._checkers: OrderedDict[tuple[str, tuple[int, ...], str], _GaitSolver] = OrderedDict()  # restores only
        self._locks_guard = threading.Lock()
        self._build_locks: dict[tuple[str, tuple[int, ...], str], threading.Lock] = {}
        self._pinned: set[tuple[str, tuple[int, ...], str]] = set()  # warm_up's start meshes: never evicted
        # One plan / restore / warm-up at a time: CasADi releases the GIL, and building one NLP's solver while
        # another thread builds or evaluates CasADi functions crashes the process (seen: a segfault in
        # libcasadi when a request met the node's background warm-up).
        self._api_lock = threading.RLock()

    def base_counts(self, gait_type: str) -> tuple[int, ...]:
        """Interval counts of the first mesh: intervals_per_phase in every phase."""
        n = self.params.intervals_per_phase
        # A standing phase (a walk's first or last step) moves slowly: half the intervals.
        return tuple(max(2, n // 2) if ph.group == "stand" else n
                     for ph in make_gait(gait_type, self.params.dsp1_fraction_bounds).phases)

    @property
    def max_wall_time_s(self) -> float:
        """Wall-time limit of the IPOPT solves of one plan() call, all refinement rounds together (s)."""
        return float(self._ipopt_options.get("ipopt.max_wall_time", self.params.solver.max_wall_time_s))

    def solver_for(self, gait_type: str, counts: tuple[int, ...] | None = None,
                   profile: str | None = None) -> _GaitSolver:
        """The (cached) NLP and solver of a gait on a mesh of the given interval counts (default: first mesh),
        with a profile's constraints (default: the configured default profile)."""
        counts = tuple(counts or self.base_counts(gait_type))
        key = (gait_type, counts, profile or self.params.default_profile)
        with self._locks_guard:
            lock = self._build_locks.setdefault(key, threading.Lock())
        with lock:  # one per NLP: builds of different NLPs don't queue
            if key not in self._solvers:
                with self._locks_guard:
                    checker = self._checkers.pop(key, None)  # built for a restore: becomes a solving NLP
                self._solvers[key] = checker or self._build(*key)
                self._evict(keep=key)
            with self._locks_guard:
                self._solvers.move_to_end(key)
            return self._solvers[key]

    def _checker_for(self, gait_type: str, counts: tuple[int, ...], profile: str) -> _GaitSolver:
        """An NLP to judge a stored solution with (restore): the solving NLP when it is cached, else one kept
        apart (RESTORE_NLPS of them), so restores never evict the NLPs that requests solve on."""
        key = (gait_type, tuple(counts), profile)
        with self._locks_guard:
            if key in self._solvers:
                return self._solvers[key]
            if key in self._checkers:
                self._checkers.move_to_end(key)
                return self._checkers[key]
        checker = self._build(*key)
        with self._locks_guard:
            self._checkers[key] = checker
            while len(self._checkers) > RESTORE_NLPS:
                self._checkers.popitem(last=False)
        return checker

    def _build(self, gait_type: str, counts: tuple[int, ...], profile: str) -> _GaitSolver:
        """A gait's NLP on a mesh of these interval counts with a profile's constraints (its solvers are built
        on first use)."""
        t0 = time.perf_counter()
        tr = GaitTranscription(self.model, make_gait(gait_type, self.params.dsp1_fraction_bounds),
                               self.params, counts, self.params.profile(profile))
        s = self.params.solver
        hook = _IterationHook(f"progress_{gait_type.replace('/', '_')}_{'_'.join(map(str, counts))}", tr.layout.size,
                              int(tr.g.numel()), int(tr.p.numel()))
        opts = {
            "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
            "ipopt.max_iter": s.max_iter, "ipopt.tol": s.tol, "ipopt.constr_viol_tol": s.constr_viol_tol,
            "ipopt.acceptable_tol": s.acceptable_tol, "ipopt.max_wall_time": s.max_wall_time_s,
            "ipopt.linear_solver": s.linear_solver, "iteration_callback": hook,
        }
        if s.linear_solver == "mumps":
            opts["ipopt.mumps_pivot_order"] = _pivot_order(s, gait_type)
        if tr.gait.kind != "periodic":
            opts.update(TRANSIENT_OPTIONS)
        opts.update(self._ipopt_options)
        constraint_fn = ca.Function("g", [tr.x, tr.p], [tr.g])
        objective_fn = ca.Function("f", [tr.x, tr.p], [tr.nlp["f"]])
        return _GaitSolver(tr, GuessBuilder(tr), constraint_fn, time.perf_counter() - t0, opts, hook,
                           objective_fn=objective_fn, derivatives=s.derivatives)

    def _evict(self, keep: tuple) -> None:
        """Keep at most mesh_refinement.max_cached_nlps NLPs (least recently used go; first meshes and `keep`,
        the one about to be used, stay)."""
        with self._locks_guard:
            refined = [k for k in self._solvers
                       if k[1] != self.base_counts(k[0]) and k != keep and k not in self._pinned]
            for key in refined[: max(0, len(self._solvers) - self.params.mesh.max_cached_nlps)]:
                del self._solvers[key]

    @_serialized
    def warm_up(self, gait_types: tuple[str, ...] = ("two_phase", "three_phase"),
                start_meshes: dict[str, tuple[int, ...]] | None = None, profiles: tuple[str, ...] = ()) -> None:
        """Build the first-mesh NLPs and their cold-start solvers ahead of the first request, and the
        start-from-a-plan and start-from-a-prediction solvers of start_meshes (per gait: interval counts, e.g. a
        gait library's), for each of `profiles` in turn (default: the default profile only). The start meshes'
        NLPs are kept from then on like the first meshes, so requests on other meshes never evict them."""
        for profile in profiles or (self.params.default_profile,):
            for g in gait_types:
                self.solver_for(g, profile=profile).variant("cold")
            for g, counts in (start_meshes or {}).items():
                with self._locks_guard:
                    self._pinned.add((g, tuple(counts), profile))
                gs = self.solver_for(g, counts, profile)
                gs.variant("resume")
                gs.variant("predicted")

    @_serialized
    def plan(self, request: PlanRequest, *, warm_start: GaitPlan | None = None, start_from: GaitPlan | None = None,
             solver_options: dict | None = None, progress: Callable[[SolveProgress], None] | None = None,
             cancel: threading.Event | None = None, refine_mesh: bool = True,
             check_reachable: bool = True, mesh: Mesh | None = None,
             guess: Callable[[GuessBuilder, Mesh, np.ndarray, np.ndarray], np.ndarray] | None = None,
             initial_point: PrimalDual | None = None, max_iterations: int | None = None,
             stall_iterations: int | None = None) -> GaitPlan:
        """Validate, solve, verify (refining the mesh as needed) one periodic step.

        Raises a PlannerError subclass: InvalidRequestError / UnreachableRequestError before any solve,
        SolverFailedError / SolverTimeoutError, PlanCancelledError (cancel set: within one iteration),
        VerificationError (the gate still fails after refinement; nothing is returned).
        warm_start: a converged plan of the same gait (a neighbouring request) to start from, on its mesh,
        with its multipliers. start_from: the same, primal point only (time-scaled; small barrier: the
        gait library's start). solver_options: extra IPOPT options (builds a one-off solver; no refinement
        solver variants). progress: called from the solving thread at most every 0.1 s. check_reachable:
        False lets studies (the feasibility map) solve outside the reachable region. mesh: the first mesh
        (default: the start's, else uniform on the configured counts); a start plan is resampled onto it.
        guess: builds the cold start instead of the default guess, (the NLP's GuessBuilder, mesh, lbx, ubx) -> x0 (a
        walk's transient steps start from their neighbouring periodic plans so). initial_point: a predicted
        optimum on `mesh` (point and multipliers, core.sensitivity.predict) to start from with the smallest barrier.
        max_iterations: each solve (refinement round) fails with Maximum_Iterations_Exceeded after this many
        iterations (a walk's transient attempts: walk.max_transient_iterations; no solver is rebuilt for it);
        stall_iterations: ... with status Stalled after this many iterations without progress (_Run.stalled).
        """
        request = validate_request(request, self.params, check_reachable)
        run = _Run(progress, cancel, self.max_wall_time_s, max_iterations, stall_iterations)
        for start in (warm_start, start_from):
            if start is not None and (start.gait.name != request.gait_type or start.raw_solution is None):
                raise ValueError("warm_start / start_from must be a plan of the same gait")
        seed_plan = warm_start or start_from
        if initial_point is not None and (seed_plan is not None or mesh is None):
            raise ValueError("initial_point goes with its mesh and no other start")
        if mesh is None:
            mesh = seed_plan.mesh if seed_plan is not None else Mesh.uniform(self.base_counts(request.gait_type))
        elif warm_start is not None and mesh.counts != warm_start.mesh.counts:
            raise ValueError("warm_start needs its own interval counts (its multipliers); use start_from")
        previous: GaitPlan | None = start_from
        backoff: dict[str, float] = {}
        best_worst, stalled = np.inf, 0
        stats: list[SolverStats] = []
        max_rounds = self.params.mesh.max_rounds if refine_mesh else 0
        for round_index in range(max_rounds + 1):
            run.round, run.counts = round_index, mesh.counts
            gs = self.solver_for(request.gait_type, mesh.counts, request.profile)
            tr = gs.transcription
            lbx, ubx = tr.bounds(request)
            p = tr.nlp_parameters(request, mesh)
            extra: dict = {}
            if previous is not None:
                kind, x0 = "resume", gs.guesses.from_plan(previous, request, mesh, lbx, ubx)
            elif initial_point is not None:
                kind, x0 = "predicted", np.clip(initial_point.x, lbx, ubx)
                extra = {"lam_x0": initial_point.lam_x, "lam_g0": initial_point.lam_g}
            elif warm_start is not None:
                kind = "warm"
                x0 = np.clip(self._time_scaled(tr, warm_start, request), lbx, ubx)
                extra = {"lam_x0": warm_start.raw_multipliers["lam_x"], "lam_g0": warm_start.raw_multipliers["lam_g"]}
            else:
                kind = "cold"
                if guess is not None:
                    x0 = np.clip(guess(gs.guesses, mesh, lbx, ubx), lbx, ubx)
                elif request.guess == "random":
                    x0 = gs.guesses.random(request, lbx, ubx)
                else:
                    x0 = gs.guesses.default(request, lbx, ubx, mesh)
            solver = (ca.nlpsol("plan_custom", "ipopt", tr.nlp, {**gs.solver_options(), **solver_options})
                      if solver_options else gs.variant(kind))
            plan = self._solve(gs, solver, run, request, mesh, x0, lbx, ubx, p, extra, tr.g_bounds(backoff))
            plan.bound_backoff = dict(backoff)
            stats.append(plan.solver)
            plan.solver = _combined(stats)
            check = self._gate(plan, tr, p)
            if check.passed:
                return plan
            # A transient step's boundary states are its neighbours' (equalities), which may sit on a joint limit: its
            # rows are never backed off.
            tightened = self._tightened(backoff, check.figures) if tr.gait.kind == "periodic" else backoff
            worst = float(max(e.max() for e in check.interval_errors))
            stalled = stalled + 1 if worst > best_worst / self.params.mesh.min_improvement else 0
            best_worst = min(best_worst, worst)
            if stalled >= 2 and tightened == backoff:
                break  # two rounds without progress: the error is not one of the mesh
            next_mesh = refine(mesh, check.interval_errors, self.params.interval_counts(), self.params.mesh)
            if next_mesh is None and tightened != backoff:
                next_mesh = mesh  # the same mesh, its overshot joint limits tightened
            if next_mesh is None or round_index == max_rounds:
                break
            previous, mesh, backoff = plan, next_mesh, tightened
        raise VerificationError(
            f"{request.gait_type}: the plan fails the verification gate after {len(stats)} mesh(es) "
            f"(intervals per phase {mesh.counts}): " + "; ".join(check.failures),
            check.failures, check.figures, mesh.counts, plan)

    @_serialized
    def restore(self, request: PlanRequest, mesh: Mesh, raw_solution: np.ndarray, objective: float = float("nan"),
                raw_multipliers: dict[str, np.ndarray] | None = None,
                metrics: dict[str, float] | None = None, bound_backoff: dict[str, float] | None = None) -> GaitPlan:
        """A stored solution (e.g. a gait library entry) as a plan, judged by the gate without solving.

        metrics: the figures stored with it (compute_metrics of this solution), reused when they have exactly
        today's keys (a changed metric set recomputes them). Raises VerificationError when it fails the gate
        (e.g. a library built with other thresholds). bound_backoff: the NLP rows its solve tightened."""
        request = validate_request(request, self.params, check_reachable=False)
        gs = self._checker_for(request.gait_type, mesh.counts, request.profile)
        tr = gs.transcription
        x = np.asarray(raw_solution, float).ravel()
        if x.size != tr.layout.size:
            raise ValueError(f"stored solution has {x.size} values, the NLP of mesh {mesh.counts} {tr.layout.size}")
        p = tr.nlp_parameters(request, mesh)
        lbx, ubx = tr.bounds(request)
        key = self._verdict_key(request, mesh, x, bound_backoff, metrics)
        verdict = _read_verdict(key)
        plan = GaitPlan(
            gait=tr.gait, request=request, phases=self._phases(tr, x, request, mesh), model=self.model,
            solver=SolverStats(status="Restored", success=True, iterations=0, solve_time_s=0.0, build_time_s=0.0,
                               n_variables=tr.layout.size, n_constraints=int(tr.g.numel()), objective=objective,
                               rounds=0),
            verification={"max_constraint_violation": self._violation(gs, x, p, lbx, ubx)} if verdict is None else {},
            raw_solution=x, raw_multipliers=dict(raw_multipliers or {}), bound_backoff=dict(bound_backoff or {}))
        if verdict is None:  # judged here, and the verdict kept for the next process
            check = self._gate(plan, tr, p, metrics)
            verdict = {"passed": bool(check.passed), "figures": dict(check.figures),
                       "failures": list(check.failures), "metrics": dict(plan.metrics) if check.passed else {}}
            _write_verdict(key, verdict)
        else:
            plan.verification, plan.metrics = dict(verdict["figures"]), dict(verdict["metrics"])
        if not verdict["passed"]:
            raise VerificationError(f"{request.gait_type}: stored plan fails the verification gate: "
                                    + "; ".join(verdict["failures"]), tuple(verdict["failures"]),
                                    verdict["figures"], mesh.counts, plan=plan)
        return plan

    def _verdict_key(self, request: PlanRequest, mesh: Mesh, x: np.ndarray, bound_backoff: dict | None,
                     metrics: dict | None) -> str:
        """What a stored solution's gate verdict depends on: the solution, its request, mesh and back-off, the
        stored metrics' names, this planner's parameters and robot, and the planning core's code and libraries."""
        h = hashlib.sha256()
        for part in (repr(request), repr(sorted((bound_backoff or {}).items())), repr(sorted(metrics or {})),
                     repr(self.params), repr(self.robot), _code_fingerprint()):
            h.update(part.encode())
        h.update(np.ascontiguousarray(x, float).tobytes())
        for f in mesh.fractions:
            h.update(np.ascontiguousarray(f, float).tobytes())
        return h.hexdigest()

    @_serialized
    def evaluate(self, request: PlanRequest, mesh: Mesh, x: np.ndarray
                 ) -> tuple[float, float, np.ndarray, tuple[np.ndarray, ...]]:
        """A point on a mesh whose NLP is built (KeyError otherwise: no build): its objective, the largest
        violation of an NLP constraint or bound at the collocation points, g, and (lbg, ubg, lbx, ubx)."""
        request = validate_request(request, self.params, check_reachable=False)
        gs = self._built(request.gait_type, mesh.counts, request.profile)
        tr = gs.transcription
        p = tr.nlp_parameters(request, mesh)
        lbx, ubx = tr.bounds(request)
        g = np.asarray(gs.constraint_fn(x, p)).ravel()
        return (float(gs.objective_fn(x, p)), self._violation(gs, x, p, lbx, ubx), g, (tr.lbg, tr.ubg, lbx, ubx))

    def _built(self, gait_type: str, counts: tuple[int, ...], profile: str) -> _GaitSolver:
        key = (gait_type, tuple(counts), profile)
        with self._locks_guard:
            found = self._solvers.get(key) or self._checkers.get(key)
        if found is None:
            raise KeyError(f"no NLP built for {key}")
        return found

    @_serialized
    def sensitivity(self, plan: GaitPlan) -> Sensitivity:
        """d(optimum)/d(speed, step length) of a converged plan with its multipliers (core.sensitivity)."""
        if not plan.raw_multipliers or "lam_g" not in plan.raw_multipliers:
            raise ValueError("a sensitivity needs the plan's multipliers (a solved plan)")
        gs = self.solver_for(plan.request.gait_type, plan.mesh.counts, plan.request.profile)
        if gs.kkt is None:
            gs.kkt = KKTSystem(gs.transcription, gs.variant("resume"))
        point = PrimalDual(plan.raw_solution, plan.raw_multipliers["lam_g"], plan.raw_multipliers["lam_x"])
        return gs.kkt.sensitivity(plan.request, plan.mesh, point, plan.bound_backoff)

    def _gate(self, plan: GaitPlan, tr: GaitTranscription, p: np.ndarray, stored_metrics: dict | None = None):
        """Verify a plan in place (figures, failures; metrics when it passes); returns the Verification."""
        check = verify(plan, tr.path_functions, tr.path_parameters(plan.request, self.params.friction_coefficient),
                       plan.verification["max_constraint_violation"], self.params.verification)
        plan.verification, plan.verification_failures = check.figures, check.failures
        if check.passed:
            if stored_metrics is not None and set(stored_metrics) == METRIC_NAMES:
                plan.metrics = {k: float(v) for k, v in stored_metrics.items()}
            else:
                plan.metrics = compute_metrics(plan, self.params.verification)
        return check

    def _tightened(self, backoff: dict[str, float], figures: dict[str, float]) -> dict[str, float]:
        """The next round's back-off: each joint-limit family whose dense samples overshoot the gate's tolerance
        tightened by mesh_refinement.backoff_factor x the overshoot, up to its cap (a new dict; equal to
        `backoff` when nothing changes)."""
        m, th = self.params.mesh, self.params.verification
        caps = {"joint_limit": m.max_joint_position_backoff_rad,
                "joint_velocity_limit": m.max_joint_velocity_backoff_rad_s}
        out = dict(backoff)
        for family, cap in caps.items():
            over = float(figures.get(INEQUALITY_FIGURES[family], 0.0))
            if over > getattr(th, INEQUALITY_TOLERANCES[family]):
                out[family] = min(cap, backoff.get(family, 0.0) + m.backoff_factor * over)
        return {k: v for k, v in out.items() if v > 0.0}

    @staticmethod
    def _violation(gs: _GaitSolver, x: np.ndarray, p: np.ndarray, lbx: np.ndarray, ubx: np.ndarray) -> float:
        """Largest violation of an NLP constraint or bound at the collocation points."""
        tr = gs.transcription
        g = np.asarray(gs.constraint_fn(x, p)).ravel()
        violation = float(np.max(np.maximum(tr.lbg - g, 0) + np.maximum(g - tr.ubg, 0), initial=0.0))
        return max(violation, float(np.max(np.maximum(lbx - x, 0) + np.maximum(x - ubx, 0))))

    def _solve(self, gs: _GaitSolver, solver: ca.Function, run: _Run, request: PlanRequest, mesh: Mesh,
               x0: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, p: np.ndarray, extra: dict,
               g_bounds: tuple[np.ndarray, np.ndarray] | None = None) -> GaitPlan:
        """One IPOPT solve on one mesh -> an unverified GaitPlan (raises on failure, cancel, timeout). g_bounds:
        (lbg, ubg) to solve with (default the NLP's own; the plan's collocation violation is the NLP's own)."""
        tr = gs.transcription
        lbg, ubg = g_bounds if g_bounds is not None else (tr.lbg, tr.ubg)
        run.lbg, run.ubg, run.lbx, run.ubx, run.p, run.iteration = lbg, ubg, lbx, ubx, p, 0
        run.capped, run.stall_reference = False, (0, np.inf, np.inf)
        if run.progress is not None:
            run.grad = solver.get_function("nlp_grad")  # for the dual infeasibility
        with gs.lock:
            gs.hook.handler = run.on_iteration
            t0 = run.solve_start = time.perf_counter()
            try:
                sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, p=p, **extra)
            finally:
                gs.hook.handler = None
            solve_time = time.perf_counter() - t0
            run.solved_s += solve_time
            stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iterations = int(stats.get("iter_count", -1))
        if run.cancelled:
            raise PlanCancelledError(iterations, run.elapsed())
        if run.timed_out:
            raise SolverTimeoutError("Maximum_WallTime_Exceeded", iterations, run.solved_s,
                                     f"the solves of all refinement rounds together exceed {run.deadline_s:g} s")
        if run.capped:
            raise SolverFailedError(run.capped_status, iterations, solve_time)
        accepted = SUCCESS_STATUSES if tr.gait.kind == "periodic" else TRANSIENT_SUCCESS_STATUSES
        if status not in accepted:
            err = SolverTimeoutError if status in TIMEOUT_STATUSES else SolverFailedError
            raise err(status, iterations, solve_time)
        x = np.asarray(sol["x"]).ravel()
        violation = self._violation(gs, x, p, lbx, ubx)
        return GaitPlan(
            gait=tr.gait, request=request, phases=self._phases(tr, x, request, mesh), model=self.model,
            solver=SolverStats(status=status, success=True, iterations=iterations, solve_time_s=solve_time,
                               build_time_s=gs.build_time_s, n_variables=tr.layout.size,
                               n_constraints=int(tr.g.numel()), objective=float(sol["f"])),
            verification={"max_constraint_violation": violation},
            raw_solution=x, raw_multipliers={"lam_x": np.asarray(sol["lam_x"]).ravel(),
                                             "lam_g": np.asarray(sol["lam_g"]).ravel()})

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

    def _phases(self, tr: GaitTranscription, x: np.ndarray, request: PlanRequest,
                mesh: Mesh) -> list[PhaseTrajectory]:
        m = self.model
        groups = {k: float(v) for k, v in tr.group_durations(np.array(tr.param_vector(request))).items()}
        anchors = {k: (float(a), float(b))
                   for k, (a, b) in tr.zmp_reference_anchors(request.landing_distance_m).items()}
        out, t, elapsed, swapped = [], 0.0, {"ssp": 0.0, "dsp": 0.0, "stand": 0.0}, False
        for ph, fractions in zip(tr.gait.phases, mesh.fractions):
            get = lambda name, ph=ph: tr.layout.get(x, f"{ph.name}.{name}")  # noqa: E731
            swapped = swapped or ph.starts_with_reset
            dur = float(get("duration")[0, 0])
            out.append(PhaseTrajectory(
                phase=ph, t_start=t, duration=dur, fractions=np.asarray(fractions, float), swapped=swapped,
                frame_offset_x=request.landing_distance_m if swapped else 0.0,
                q=get("q"), qd=get("qd"), qdd=get("qdd"), u=get("u"), forces=get("lam") * m.body_weight_n,
                group_offset=elapsed[ph.group], group_duration=groups.get(ph.group, dur),
                zmp_reference=anchors[ph.group]))
            t += dur
            elapsed[ph.group] += dur
        return out


@functools.cache
def _code_fingerprint() -> str:
    """The planning core's sources (every module of this package folder) and the numeric libraries' versions."""
    h = hashlib.sha256(f"{ca.__version__} {np.__version__}".encode())
    for path in sorted(Path(__file__).parent.glob("*.py")):
        h.update(path.read_bytes())
    return h.hexdigest()


def verdict_dir() -> Path:
    """Where restore() keeps the gate's verdicts on stored solutions ($BIPED_PLANNER_CACHE_DIR/verdicts, else
    ~/.cache/biped_planner/verdicts): a process that restores a gait library again (the node's warm-up) reads
    them instead of judging every entry anew (issue 35: 58 % of a restore was the gate)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]) / "verdicts"
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "biped_planner" / "verdicts"


def _read_verdict(key: str) -> dict | None:
    try:
        verdict = json.loads((verdict_dir() / f"{key}.json").read_text())
    except (OSError, ValueError):
        return None
    keys = {"passed", "figures", "failures", "metrics"}
    return verdict if isinstance(verdict, dict) and keys <= set(verdict) else None


def _write_verdict(key: str, verdict: dict) -> None:
    """Atomically (a concurrent reader sees the whole file or none); a cache that cannot be written is skipped."""
    folder = verdict_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".{key}.{os.getpid()}.tmp"
        tmp.write_text(json.dumps(verdict, default=float))
        os.replace(tmp, folder / f"{key}.json")
    except OSError:
        pass


def _pivot_order(solver: SolverOptions, gait_type: str) -> int:
    """The MUMPS ordering of a gait ("GAIT" or "GAIT/KIND"): planner.yaml's key for it, else the kind's
    TRANSIENT_PIVOT_ORDERS entry, else the base gait's."""
    named = dict(solver.mumps_pivot_order)
    if gait_type in named:
        return int(named[gait_type])
    base, _, kind = gait_type.partition("/")
    return TRANSIENT_PIVOT_ORDERS.get(kind, solver.pivot_order(base))


def _combined(rounds: list[SolverStats]) -> SolverStats:
    """Solver figures of a plan over its refinement rounds: the last round's status, size and objective,
    iterations and solve time summed, build time of the NLPs used."""
    last = rounds[-1]
    return SolverStats(status=last.status, success=last.success, iterations=sum(r.iterations for r in rounds),
                       solve_time_s=sum(r.solve_time_s for r in rounds), build_time_s=last.build_time_s,
                       n_variables=last.n_variables, n_constraints=last.n_constraints, objective=last.objective,
                       rounds=len(rounds), round_iterations=tuple(r.iterations for r in rounds))


_default_planner: Planner | None = None


def plan(request: PlanRequest) -> GaitPlan:
    """Plan with a process-wide default Planner (built on first call)."""
    global _default_planner
    if _default_planner is None:
        _default_planner = Planner()
    return _default_planner.plan(request)
