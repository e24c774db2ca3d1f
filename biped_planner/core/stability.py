"""ZMP stability margins (m): signed distance to the support polygon, and the paper's transition margin."""

from __future__ import annotations

import numpy as np


def signed_margin(zmp_x: np.ndarray | float, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    """Distance from the ZMP to the nearest end of [lo, hi]; negative outside (and for an empty interval)."""
    # Inside, both terms are >= 0; outside, the far end gives the (negative) distance to the near end.
    return np.minimum(np.asarray(zmp_x, float) - lo, hi - np.asarray(zmp_x, float))


def transition_margin(zmp_before: float, zmp_after: float, polygon_before: tuple[float, float],
                      polygon_after: tuple[float, float]) -> float:
    """Margin at a phase switch: both one-sided ZMP values against the intersection of the two polygons.

    The worse of the two counts. When the intersection is one point (two-phase gait at DSP -> SSP: the
    front heel) the margin is at most 0.
    """
    lo = max(polygon_before[0], polygon_after[0])
    hi = min(polygon_before[1], polygon_after[1])
    return float(min(signed_margin(zmp_before, lo, hi), signed_margin(zmp_after, lo, hi)))
