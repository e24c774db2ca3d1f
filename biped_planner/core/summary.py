"""The side-by-side table of plan summaries that `biped-planner plan` and the main job print."""

from __future__ import annotations

import math
from collections.abc import Sequence

SUMMARY_ROWS = (
    ("status", "solver status", "{}"), ("iterations", "iterations", "{}"),
    ("solve_time_s", "solve time (s)", "{:.3f}"), ("build_time_s", "NLP build time (s)", "{:.2f}"),
    ("t_dsp1_s", "T_DSP1 (s)", "{:.4f}"), ("transition_margin_m", "ZMP margin at DSP->SSP (m)", "{:.4f}"),
    ("min_margin_m", "min ZMP margin over step (m)", "{:.4f}"), ("energy_j", "mechanical work (J)", "{:.3f}"),
    ("torque_squared", "torque-squared integral (N^2 m^2 s)", "{:.2f}"),
    ("cost_of_transport", "cost of transport (-)", "{:.4f}"), ("peak_torque_n_m", "peak torque (N m)", "{:.2f}"),
    ("hip_height_min_m", "hip height min (m)", "{:.4f}"), ("hip_height_max_m", "hip height max (m)", "{:.4f}"),
    ("intervals_per_phase", "mesh: intervals per phase", "{}"), ("mesh_rounds", "mesh: solves", "{}"),
    ("max_dynamics_residual", "dynamics residual, dense (rel.)", "{:.2e}"),
    ("max_constraint_violation", "constraint violation at colloc. pts", "{:.2e}"),
    ("max_path_violation_ratio", "worst dense figure / its threshold", "{:.2f}"),
    ("max_friction_violation_body_weights", "friction cone excess, dense (BW)", "{:.2e}"),
    ("max_zmp_outside_support_m", "ZMP outside support, dense (m)", "{:.2e}"),
    ("max_contact_drift_m", "contact drift, dense (m)", "{:.2e}"),
    ("periodicity_error", "periodicity error", "{:.2e}"),
)


def format_table(summaries: Sequence[dict]) -> str:
    """Side-by-side table of plan summaries (one column per plan)."""
    head = ["quantity"] + [str(s.get("gait", "?")) for s in summaries]
    rows = [head]
    for key, label, fmt in SUMMARY_ROWS:
        cells = [label]
        for s in summaries:
            v = s.get(key)
            cells.append("-" if v is None else (fmt.format(v) if not isinstance(v, float) or math.isfinite(v)
                                                 else str(v)))
        rows.append(cells)
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
             for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)
