"""Mesh refinement by error equidistribution (ICLOCS2 / GPOPS-II style), from the verification's errors.

A phase whose intervals all pass keeps its mesh. In a failing phase, interval k of fraction f_k with
normalized error e_k (figure / threshold, <= 1 passes) is assumed to have a local error ~ h^r, so reaching
the target error tau there takes n_k = (e_k / tau)^(1/r) intervals of the new mesh (at least
1 / max_growth, so no interval grows too fast where the error is small). The phase gets the smallest
count of the ladder >= sum n_k; a phase that still fails after a redistribution moves at least to the next
count of the ladder (where active inequalities make the error fall slower than h^r, redistributing alone
stalls). The new knots split the cumulated need sum n_k into equal parts: every new interval is predicted
to meet the target.
"""

from __future__ import annotations

import numpy as np

from .config import MeshRefinement
from .transcription import Mesh

ERROR_FLOOR = 1e-6  # normalized error below which an interval counts as exact


def refine_phase(fractions: np.ndarray, errors: np.ndarray, ladder: tuple[int, ...],
                 settings: MeshRefinement) -> np.ndarray:
    """New interval fractions for one failing phase (see the module docstring)."""
    need = np.maximum((np.maximum(errors, ERROR_FLOOR) / settings.target_fraction) ** (1.0 / settings.error_order),
                      1.0 / settings.max_interval_growth)
    total = float(need.sum())
    count = max(next((n for n in ladder if n >= total), ladder[-1]), len(fractions))
    if not np.allclose(fractions, 1.0 / len(fractions)):  # redistributed before and still failing
        count = max(count, next((n for n in ladder if n > len(fractions)), count))
    # Cumulated need is piecewise linear in phase time; place knots at equal steps of it.
    knots = np.concatenate([[0.0], np.cumsum(fractions)])
    cumulated = np.concatenate([[0.0], np.cumsum(need)])
    new_knots = np.interp(np.linspace(0.0, total, count + 1), cumulated, knots)
    new_knots[0], new_knots[-1] = 0.0, 1.0
    return np.diff(new_knots)


def refine(mesh: Mesh, interval_errors: list[np.ndarray], ladder: tuple[int, ...],
           settings: MeshRefinement) -> Mesh | None:
    """The next mesh, or None when no interval fails (the failure is not a matter of the mesh)."""
    if all(float(e.max()) <= 1.0 for e in interval_errors):
        return None
    return Mesh(tuple(f if float(e.max()) <= 1.0 else refine_phase(f, e, ladder, settings)
                      for f, e in zip(mesh.fractions, interval_errors)))
