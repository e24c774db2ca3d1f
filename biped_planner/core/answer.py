"""The answer path: how a request is answered with the gait library (plan_with_library), in this order:

1. restored: a grid point's stored entry, judged by this process's gate once (no solve);
2. predictor: the nearest entry's predicted optimum (entry + stored sensitivities x the parameter change), when
   it passes the gate (no solve);
3. predictor_corrector: IPOPT from that prediction (smallest barrier), when it is nearly as feasible as the entry;
4. library_start: IPOPT from the nearest entry (time-scaled primal point), one on the common mesh preferred;
5. continuation: from the nearest entries in small steps toward the request (core.continuation); where the
   continuation map verified only a fallback weight near the request (map_weight_hint), that weight first;
6. objective_fallback: the same continuation at planner.yaml objective.fallback_weights;
7. cold: Planner.plan from the default guess.

The answer (LibraryPlan) carries its path as data (`source`, one of ANSWER_PATHS): the node puts it in the
PlanGait / PlanWalk results' `answer_path`, the CLI in its JSON; `describe()` is the human sentence.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from .config import PlannerParams
from .continuation import RUNTIME_MIN_STEPS, ContinuationError, continue_to
from .errors import SolverFailedError, SolverTimeoutError, VerificationError
from .library.lookup import GaitLibrary
from .library.store import LibraryEntry
from .request import PlanRequest, fallback_points, validate_request
from .sensitivity import PrimalDual, check_active_set, predict

if TYPE_CHECKING:
    from .planner import Planner
    from .solution import GaitPlan

PREFER_COMMON_MESH_WITHIN = 1.0  # grid steps: a start from the common mesh rather than build another NLP
# A predicted optimum is IPOPT's start when its constraint violation is below this many times the entry's own
# at the request (measured: 1.2x still cut 22 iterations to 6, 3.4x saved nothing, 23x cost more; benchmark.md)
PREDICTION_START_RATIO = 2.0
# Every answer path, in the order plan_with_library tries them (LibraryPlan.source; the results' `answer_path`).
ANSWER_PATHS = ("restored", "predictor", "predictor_corrector", "library_start", "continuation",
                "objective_fallback", "cold")


@dataclass
class LibraryPlan:
    """plan_with_library's answer: the plan and the path that answered (`source`, one of ANSWER_PATHS)."""

    plan: GaitPlan
    # "restored" (grid point, no solve) | "predictor" (the entry's predicted optimum passed the gate, no solve)
    # | "predictor_corrector" (IPOPT from the predicted optimum) | "library_start" (from the nearest entry)
    # | "continuation" (from the nearest entry in steps, after the direct start failed) | "objective_fallback"
    # (continuation at objective.fallback_weights, after the default weight failed: the plan's request has it) | "cold"
    source: str
    entry_key: str | None = None
    distance: float | None = None  # grid steps from the entry used
    fallback_reason: str = ""  # continuation / cold: why the library start was not used; else why the grid
    # point's own entry was refused (it failed the gate)
    solves: int = 1  # planner.plan calls of the path that answered (continuation: its steps; restored: 0)
    prediction: str = ""  # the predictor's figures when it was tried (violation, active set, why not used)
    weight_hint: str = ""  # why the weight was tried before the default one (map_weight_hint), when it answered

    @property
    def answer_path(self) -> str:
        """The path that answered (ANSWER_PATHS): what the PlanGait / PlanWalk results and the CLI's JSON carry."""
        return self.source

    def describe(self) -> str:
        """How the plan was found, in one phrase (for a response message or a log)."""
        refused = (f"; the grid point's own entry was refused: {self.fallback_reason[:160]}"
                   if self.fallback_reason and self.source in ("predictor", "predictor_corrector", "library_start")
                   else "")
        return self._how() + refused

    def _how(self) -> str:
        if self.source == "restored":
            return f"answered from library entry {self.entry_key} (no solve)"
        if self.source == "predictor":
            return (f"predicted from library entry {self.entry_key} ({self.distance:.2f} grid steps away) by its "
                    f"sensitivities, no solve ({self.prediction})")
        if self.source == "predictor_corrector":
            return (f"predicted from library entry {self.entry_key} ({self.distance:.2f} grid steps away) by its "
                    f"sensitivities, then corrected by IPOPT ({self.prediction})")
        if self.source == "library_start":
            return (f"started from library entry {self.entry_key} ({self.distance:.2f} grid steps away)"
                    + (f"; predictor not used: {self.prediction}" if self.prediction else ""))
        if self.source == "continuation":
            return (f"continuation from library entry {self.entry_key} ({self.distance:.2f} grid steps away) in "
                    f"{self.solves} steps, after the direct start failed ({self.fallback_reason[:120]})")
        if self.source == "objective_fallback" and self.weight_hint:
            return (f"planned at objective weight {self.plan.request.weight:g} by continuation from library entry "
                    f"{self.entry_key} in {self.solves} steps after the library start failed, that weight before the "
                    f"default's continuation: {self.weight_hint} ({self.fallback_reason[:120]})")
        if self.source == "objective_fallback":
            return (f"planned at objective weight {self.plan.request.weight:g} by continuation from library entry "
                    f"{self.entry_key} in {self.solves} steps: no plan at the default weight passed the gate "
                    f"({self.fallback_reason[:120]})")
        return "cold start" + (f" (library start failed: {self.fallback_reason[:120]})" if self.fallback_reason else "")


@dataclass(frozen=True)
class Prediction:
    """The predicted optimum of a request from an entry, and whether to start from it."""

    point: PrimalDual
    objective: float
    violation: float  # largest NLP constraint or bound violation at the collocation points
    entry_violation: float  # the same of the entry's own optimum at the request (what a library start begins at)
    active_set: str

    @property
    def worth_starting(self) -> bool:
        return self.violation < PREDICTION_START_RATIO * self.entry_violation

    def phrase(self) -> str:
        return f"predicted violation {self.violation:.1e}, the entry's {self.entry_violation:.1e}; {self.active_set}"


def predict_from_entry(planner: Planner, entry: LibraryEntry, request: PlanRequest) -> Prediction | None:
    """The entry's tangential prediction at a validated request on the entry's mesh (None: the entry holds no
    sensitivities, or its NLP is not built: the answer path never builds one)."""
    point = entry.primal_dual()
    if point is None or entry.sensitivity is None:
        return None
    predicted = predict(point, entry.sensitivity, entry.request, request)
    try:
        _, entry_violation, _, (lbg, ubg, lbx, ubx) = planner.evaluate(request, entry.mesh, point.x)
        # inside the box bounds: a fixed variable (a two-phase step's phase durations) is then exactly its bound
        inside = replace(predicted, x=np.clip(predicted.x, lbx, ubx))
        objective, violation, g, _ = planner.evaluate(request, entry.mesh, inside.x)
    except KeyError:
        return None
    check = check_active_set(point, predicted, g, lbg, ubg, lbx, ubx, planner.params.verification.collocation_violation)
    return Prediction(inside, objective, violation, entry_violation, check.phrase())


# Run-time continuation: the nearest entries it starts from in turn (at a region's edge the nearest plan can fail the
# gate where the next one, a grid step along the edge, passes: docs/library.md, audit).
CONTINUATION_STARTS = 2


def plan_with_library(planner: Planner, library: GaitLibrary | None, request: PlanRequest, *,
                      continuation: bool = True, predictor: bool = True, **plan_kwargs: Any) -> LibraryPlan:
    """Answer from the library: a grid point restored (no solve); else the nearest entry's predicted optimum
    (predictor: entry + sensitivities x parameter change), the answer when it passes the gate, else IPOPT's start
    when it is not far less feasible than the entry itself; else a start from the nearest entry (one on the common
    mesh when at most PREFER_COMMON_MESH_WITHIN grid steps farther: no NLP to build); else (continuation, issue 23)
    from each of the CONTINUATION_STARTS nearest entries in turn, whatever their meshes, in small steps toward the
    request (continuation.continue_to), then the same at each fallback weight; else the cold path. For a request
    that names no weight and lies nearer a map point verified only at a fallback weight than any entry
    (map_weight_hint), the continuation at that weight comes right after the library start, before the default
    weight's continuation.
    plan_kwargs go to Planner.plan (progress, cancel, check_reachable, ...); a request the planner refuses
    (invalid, unreachable) or a cancel raises as from plan()."""
    validated = validate_request(request, planner.params, plan_kwargs.get("check_reachable", True))
    found = library.nearest(validated) if library is not None else None
    reason = "no library entry of this gait and profile" if found is None else ""
    if found is not None:
        entry, distance = found
        if library.exact(validated, found) is entry:  # judged by this process's gate once (kept), no solve
            try:
                return LibraryPlan(library.start_plan(planner, entry), "restored", entry.key, distance, solves=0)
            except VerificationError as exc:
                reason = f"{type(exc).__name__}: {exc}"[:300]
        try:
            entry, distance = library.nearest(validated, on_common_mesh_within=PREFER_COMMON_MESH_WITHIN)
            if predictor:  # the entry restored (kept) builds the NLP of its mesh the prediction is judged on; the
                try:       # plain start below needs it all the same
                    library.start_plan(planner, entry)
                except VerificationError:
                    pass  # refused by the gate: its prediction may still pass (the NLP is built before the gate)
            prediction = predict_from_entry(planner, entry, validated) if predictor else None
            if prediction is not None and prediction.violation <= planner.params.verification.collocation_violation:
                try:
                    plan = planner.restore(validated, entry.mesh, prediction.point.x, prediction.objective,
                                           {"lam_x": prediction.point.lam_x, "lam_g": prediction.point.lam_g})
                    return LibraryPlan(plan, "predictor", entry.key, distance, solves=0,
                                       prediction=prediction.phrase(), fallback_reason=reason)
                except VerificationError:
                    pass  # the dense check failed: correct it
            phrase = (prediction.phrase() if prediction is not None else
                      "no prediction: the entry holds no multipliers or sensitivities" if predictor else "")
            if prediction is not None and prediction.worth_starting:
                try:
                    plan = planner.plan(request, initial_point=prediction.point, mesh=entry.mesh, **plan_kwargs)
                    return LibraryPlan(plan, "predictor_corrector", entry.key, distance, prediction=phrase,
                                       fallback_reason=reason)
                except (SolverFailedError, SolverTimeoutError, VerificationError) as exc:
                    phrase += f"; the corrector stopped: {type(exc).__name__}: {exc}"[:200]  # the plain start below
            plan = planner.plan(request, start_from=library.start_plan(planner, entry), **plan_kwargs)
            return LibraryPlan(plan, "library_start", entry.key, distance, prediction=phrase,
                               fallback_reason=reason)
        except (SolverFailedError, SolverTimeoutError, VerificationError) as exc:
            reason = "; ".join(filter(None, (reason, f"{type(exc).__name__}: {exc}"[:300])))
        if continuation:  # the library start failed: continuation, the map's weight first where it has one
            starts = library.nearest_k(validated, CONTINUATION_STARTS)
            weights: list[float | None] = [None, *fallback_weights(request, planner.params)]
            hint = map_weight_hint(library, planner.params, request, validated, found[1])
            if hint is not None:  # where the map verified only a fallback weight: its continuation before the default's
                weights.remove(hint[0])
                answer, reason = _continue_from(planner, library, starts, validated, hint[0], reason, plan_kwargs)
                if answer is not None:
                    return replace(answer, weight_hint=hint[1])
            for weight in weights:
                answer, reason = _continue_from(planner, library, starts, validated, weight, reason, plan_kwargs)
                if answer is not None:
                    return answer
    return LibraryPlan(planner.plan(request, **plan_kwargs), "cold", fallback_reason=reason)


def _continue_from(planner: Planner, library: GaitLibrary, starts: list[tuple[LibraryEntry, float]],
                   validated: PlanRequest, weight: float | None, reason: str, plan_kwargs: dict
                   ) -> tuple[LibraryPlan | None, str]:
    """Continuation toward the request (at a fallback weight, or None: its own) from each start in turn: the first
    answer (source continuation, or objective_fallback), else None; and `reason` with each failure added."""
    target = validated if weight is None else replace(validated, weight=weight)
    for entry, distance in starts:
        try:
            path = continue_to(planner, library.start_plan(planner, entry), target, min_steps=RUNTIME_MIN_STEPS,
                               **plan_kwargs)
            return LibraryPlan(path.plan, "continuation" if weight is None else "objective_fallback",
                               entry.key, distance, reason, path.solves), reason
        except (SolverFailedError, SolverTimeoutError, VerificationError, ContinuationError) as exc:
            at = "continuation" if weight is None else f"at weight {weight:g}"
            reason = f"{reason}; {at} from {entry.key}: {exc}"[:900]
    return None, reason


def map_weight_hint(library: GaitLibrary, params: PlannerParams, request: PlanRequest, validated: PlanRequest,
                    entry_distance: float) -> tuple[float, str] | None:
    """For a request that names no weight: (weight, why) when the continuation map's point nearest the request
    verified only at that fallback weight (planner.yaml reachable.fallback_by_profile) and is nearer than the
    nearest library entry (entry_distance, grid steps; the entries are the default weight's plans), so that the
    default weight would most likely fail there too; else None."""
    allowed = fallback_weights(request, params)
    points = [p for p in fallback_points(params, validated.gait_type, validated.profile) if p[2] in allowed]
    if not points:
        return None
    d = library.distances_to(validated, [(v, s) for s, v, _ in points])
    i = int(np.argmin(d))
    if d[i] >= entry_distance:
        return None
    s, v, w = points[i]
    return w, (f"the map verified only that weight at {v:g} m/s x {s:g} m, {d[i]:.2f} grid steps away (the "
               f"nearest library entry: {entry_distance:.2f})")


def fallback_weights(request: PlanRequest, params: PlannerParams) -> tuple[float, ...]:
    """The objective weights to try after the configured one fails (planner.yaml objective.fallback_weights):
    only for a request that names no weight of its own."""
    return params.fallback_weights if request.weight is None else ()
