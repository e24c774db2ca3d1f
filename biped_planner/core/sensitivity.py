"""Parametric sensitivities of an optimum and the tangential predictor built on them (issue 24).

At a converged interior-point solution the barrier KKT conditions hold,
    grad f(x; p) + J(x; p)^T lam_g + lam_x = 0,   g(x; p) - s = 0,   z (slack) = mu   (every bound),
and the optimal primal-dual point is a smooth function of the request parameters p (speed, step length). Its
derivative solves one linear system with the KKT matrix of the condensed barrier problem (as sIPOPT does):
    [ H + Sigma_x    J^T     ] [ dx     ]   [ -d(grad_x L)/dp + Sigma_x d(bound)/dp ]
    [ J           -Sigma_g^-1 ] [ dlam_g ] = [ -dg/dp                               ]
with Sigma = |multiplier| / slack per bound (an inequality row of g: its slack's), H the Lagrangian's Hessian.
One factorization, one back-solve per parameter. d/dp of the residuals is taken by central differences of the
compiled NLP functions (p enters the NLP, and the bounds through the phase durations).

The predictor: the optimum at a nearby request is entry + sensitivity x parameter change, multipliers included.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from .request import PlanRequest
from .transcription import GaitTranscription, Mesh

SENSITIVITY_PARAMS = ("speed_m_s", "step_length_m")  # the request fields the sensitivities are taken in
BOUND_RELAX = 1e-8  # IPOPT's bound_relax_factor: the slack of a bound a solution sits on
FIXED_STIFFNESS = 1e10  # Sigma of a fixed variable (lower = upper bound): it follows its bound
MAX_INACTIVE_COMPLIANCE = 1e12  # Sigma_g^-1 of an inequality row with no multiplier: its multiplier stays 0
FD_REL_STEP = 1e-6  # central differences in p: relative step
# Sigma_g^-1 of an equality row: IPOPT's own regularization of the constraint block (delta_c), so that dependent
# constraint rows (a coarse mesh's) leave the multipliers' change determined and dx unchanged.
EQUALITY_REGULARIZATION = 1e-10
ACTIVE_MULTIPLIER = 1e-6  # a bound or row whose multiplier exceeds this is taken as active (active-set check)
MAX_SOLVE_RESIDUAL = 1e-6  # |K s - r| / |r| of the KKT solve: above it the matrix is singular, no sensitivities


class SensitivityError(ValueError):
    """The KKT matrix at the optimum is singular (no unique sensitivity)."""


@dataclass(frozen=True)
class PrimalDual:
    """A primal-dual point of one NLP: x, lam_g, lam_x (CasADi's signs: > 0 on an upper bound)."""

    x: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray


@dataclass(frozen=True)
class Sensitivity:
    """d(primal-dual point)/d(SENSITIVITY_PARAMS) at an optimum: one column per parameter."""

    dx: np.ndarray  # (n_x, k)
    dlam_g: np.ndarray  # (n_g, k)
    dlam_x: np.ndarray  # (n_x, k)
    params: tuple[str, ...] = SENSITIVITY_PARAMS

    def arrays(self) -> dict[str, np.ndarray]:
        """For a library point file (single precision: a prediction needs no more)."""
        return {"sens_x": self.dx.astype(np.float32), "sens_lam_g": self.dlam_g.astype(np.float32),
                "sens_lam_x": self.dlam_x.astype(np.float32)}

    @staticmethod
    def from_arrays(z: Any) -> Sensitivity | None:
        if "sens_x" not in z:
            return None
        return Sensitivity(np.asarray(z["sens_x"], float), np.asarray(z["sens_lam_g"], float),
                           np.asarray(z["sens_lam_x"], float))


def parameter_change(source: PlanRequest, target: PlanRequest) -> np.ndarray:
    """target - source in SENSITIVITY_PARAMS."""
    return np.array([getattr(target, f) - getattr(source, f) for f in SENSITIVITY_PARAMS], float)


def predict(point: PrimalDual, sensitivity: Sensitivity, source: PlanRequest, target: PlanRequest) -> PrimalDual:
    """The tangential predictor: the optimum at `target` to first order from the one at `source`."""
    dp = parameter_change(source, target)
    return PrimalDual(point.x + sensitivity.dx @ dp, point.lam_g + sensitivity.dlam_g @ dp,
                      point.lam_x + sensitivity.dlam_x @ dp)


@dataclass(frozen=True)
class ActiveSetCheck:
    """How the predicted point's active set differs from the source's."""

    entering: int  # bounds / inequality rows inactive at the source that the prediction crosses
    leaving: int  # active ones whose predicted multiplier changes sign

    @property
    def unchanged(self) -> bool:
        return self.entering == 0 and self.leaving == 0

    def phrase(self) -> str:
        return "active set unchanged" if self.unchanged else (
            f"active set changes: {self.entering} entering, {self.leaving} leaving")


def check_active_set(source: PrimalDual, predicted: PrimalDual, g_predicted: np.ndarray, lbg: np.ndarray,
                     ubg: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, tolerance: float) -> ActiveSetCheck:
    """Compare the predicted point's active set with the source's: inactive bounds and rows it pushes through by
    more than `tolerance` (entering), and active ones whose multiplier flips sign (leaving)."""
    weak_x, weak_g = np.abs(source.lam_x) <= ACTIVE_MULTIPLIER, np.abs(source.lam_g) <= ACTIVE_MULTIPLIER
    entering = int(np.sum(weak_x & ((predicted.x < lbx - tolerance) | (predicted.x > ubx + tolerance))))
    entering += int(np.sum(weak_g & (lbg != ubg) & ((g_predicted < lbg - tolerance) | (g_predicted > ubg + tolerance))))

    def flips(before: np.ndarray, after: np.ndarray, keep: np.ndarray) -> int:
        return int(np.sum(keep & (np.abs(before) > ACTIVE_MULTIPLIER) & (np.sign(before) != np.sign(after))))

    leaving = flips(source.lam_x, predicted.lam_x, lbx != ubx) + flips(source.lam_g, predicted.lam_g, lbg != ubg)
    return ActiveSetCheck(entering, leaving)


def _sigma(value: np.ndarray, lo: np.ndarray, hi: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per entry, Sigma of the lower and of the upper bound: multiplier / slack (IPOPT's relaxed slack)."""
    finite = lambda b: np.abs(np.nan_to_num(b, posinf=0.0, neginf=0.0))  # noqa: E731
    lower = np.maximum(-lam, 0.0) / (np.maximum(value - lo, 0.0) + BOUND_RELAX * np.maximum(1.0, finite(lo)))
    upper = np.maximum(lam, 0.0) / (np.maximum(hi - value, 0.0) + BOUND_RELAX * np.maximum(1.0, finite(hi)))
    return np.nan_to_num(lower), np.nan_to_num(upper)


class KKTSystem:
    """The condensed barrier KKT matrix of one NLP (its IPOPT solver's own derivative functions) and a solve."""

    def __init__(self, tr: GaitTranscription, solver: ca.Function) -> None:
        self.tr = tr
        n, m, n_p = tr.layout.size, int(tr.g.numel()), int(tr.p.numel())
        x, p, lam_g = ca.MX.sym("x", n), ca.MX.sym("p", n_p), ca.MX.sym("lam_g", m)
        sigma_x, compliance_g = ca.MX.sym("sigma_x", n), ca.MX.sym("compliance_g", m)
        rhs = ca.MX.sym("rhs", n + m, len(SENSITIVITY_PARAMS))
        hessian = ca.triu2symm(solver.get_function("nlp_hess_l")(x, p, 1.0, lam_g))
        g, jac = solver.get_function("nlp_jac_g")(x, p)
        _, grad = solver.get_function("nlp_grad_f")(x, p)
        kkt = ca.blockcat([[hessian + ca.diag(sigma_x), jac.T], [jac, -ca.diag(compliance_g)]])
        solution = ca.solve(kkt, rhs, "mumps")
        self.solve = ca.Function("kkt_solve", [x, p, lam_g, sigma_x, compliance_g, rhs],
                                 [solution, ca.mtimes(kkt, solution) - rhs])
        self.residuals = ca.Function("kkt_residuals", [x, p, lam_g], [grad + ca.mtimes(jac.T, lam_g), g])

    def sensitivity(self, request: PlanRequest, mesh: Mesh, point: PrimalDual,
                    bound_backoff: dict[str, float] | None = None) -> Sensitivity:
        """d(point)/d(SENSITIVITY_PARAMS) at an optimum `point` of `request` on `mesh` (solved with the NLP rows
        in `bound_backoff` tightened: GaitPlan.bound_backoff)."""
        tr = self.tr
        lbg, ubg = tr.g_bounds(bound_backoff)
        n = tr.layout.size
        p = tr.nlp_parameters(request, mesh)
        lbx, ubx = tr.bounds(request)
        g = np.asarray(self.residuals(point.x, p, point.lam_g)[1]).ravel()
        fixed = lbx == ubx
        sig_lo, sig_hi = _sigma(point.x, lbx, ubx, point.lam_x)
        sigma_x = np.where(fixed, FIXED_STIFFNESS, sig_lo + sig_hi)
        g_lo, g_hi = _sigma(g, lbg, ubg, point.lam_g)
        compliance = np.where(lbg == ubg, EQUALITY_REGULARIZATION,
                              1.0 / np.maximum(g_lo + g_hi, 1.0 / MAX_INACTIVE_COMPLIANCE))
        columns = []
        for name in SENSITIVITY_PARAMS:
            h = FD_REL_STEP * abs(getattr(request, name))
            side = []
            for sign in (1.0, -1.0):
                r = replace(request, **{name: getattr(request, name) + sign * h})
                lo, hi = tr.bounds(r)
                dl, dg = self.residuals(point.x, tr.nlp_parameters(r, mesh), point.lam_g)
                side.append((np.asarray(dl).ravel(), np.asarray(dg).ravel(), lo, hi))
            d = [np.nan_to_num((a - b) / (2 * h)) for a, b in zip(side[0], side[1])]
            d_stationarity, d_g, d_lo, d_hi = d
            bound_pull = np.where(fixed, FIXED_STIFFNESS * d_lo, sig_lo * d_lo + sig_hi * d_hi)
            columns.append(np.concatenate([-d_stationarity + bound_pull, -d_g]))
        rhs = np.stack(columns, 1)
        solution, residual = (np.asarray(a) for a in self.solve(point.x, p, point.lam_g, sigma_x, compliance, rhs))
        worst = float(np.max(np.linalg.norm(residual, axis=0) / np.maximum(np.linalg.norm(rhs, axis=0), 1e-300)))
        if not np.all(np.isfinite(solution)) or worst > MAX_SOLVE_RESIDUAL:
            raise SensitivityError(f"the KKT matrix at the optimum is singular (solve residual {worst:.1e})")
        dx, dlam_g = solution[:n], solution[n:]
        # lam_x from the stationarity rows, -(grad f + J^T lam_g): its derivative along (dx, dlam_g, dp)
        dlam_x = np.zeros_like(dx)
        for k, name in enumerate(SENSITIVITY_PARAMS):
            h = FD_REL_STEP * abs(getattr(request, name))
            ends = [np.asarray(self.residuals(point.x + sign * h * dx[:, k],
                                              tr.nlp_parameters(replace(request, **{name: getattr(request, name)
                                                                                    + sign * h}), mesh),
                                              point.lam_g + sign * h * dlam_g[:, k])[0]).ravel()
                    for sign in (1.0, -1.0)]
            dlam_x[:, k] = -(ends[0] - ends[1]) / (2 * h)
        return Sensitivity(dx, dlam_g, dlam_x)

