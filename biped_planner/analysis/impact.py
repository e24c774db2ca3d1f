"""Why the plan lands the swing heel at rest: the rigid impact of a heel strike with a downward velocity.

The paper's gaits keep the rear foot on the ground through heel strike into double support. Take a plan's
state at heel strike, add swing-leg joint rates that give the landing heel a downward velocity, and solve the
rigid impact with every contact held (rear foot flat, landing heel pinned): M (v+ - v-) = J^T P, J v+ = 0.
If the rear foot's normal impulses come out negative, the rear foot could only stay down by pulling on the
ground: a real impact lifts it, which the gait's double support does not allow. So a touchdown velocity with
its impact map needs another phase sequence (the rear foot leaving at heel strike), not a bound on this one.

    python -m biped_planner.analysis.impact [--gait three_phase] [--speed 0.5119] [--step-length 0.4095]
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from ..core.model import Contact
from ..core.solution import GaitPlan

# Held through the impact (labels before the leg swap): the rear (support) foot flat, the landing heel pinned.
HELD = (Contact("support_heel", "xy"), Contact("support_toe", "y"), Contact("swing_heel", "xy"))
SWING_LEG_ANGLES = (4, 5, 6)  # swing femur, tibia, foot


@dataclass(frozen=True)
class HeelStrikeImpact:
    """Impulses (N s) of a rigid heel strike, per held contact component (HELD order)."""

    heel_down_m_s: float
    impulses: dict[str, float]
    rear_foot_normal_n_s: float  # rear heel + rear toe normal impulse: < 0 means the rear foot lifts

    @property
    def rear_foot_stays(self) -> bool:
        return self.rear_foot_normal_n_s >= 0.0


def heel_strike_impact(plan: GaitPlan, heel_down_m_s: float) -> HeelStrikeImpact:
    """The rigid impact of the plan's heel strike with heel_down_m_s of extra downward heel velocity."""
    m = plan.model
    q, qd = plan.phases[0].q[:, -1], plan.phases[0].qd[:, -1]  # the SSP end (heel strike), old labels
    mass = np.asarray(m.mass_matrix_floating(q))
    jac = np.asarray(m.contact_jacobian(HELD)(q))
    heel_jac = np.asarray(m.contact_jacobian((Contact("swing_heel", "xy"),))(q))[:, 2:]  # angle columns
    extra = np.zeros(7)
    cols = list(SWING_LEG_ANGLES)
    extra[cols] = np.linalg.pinv(heel_jac[:, cols]) @ np.array([0.0, -heel_down_m_s])
    v_pre = np.concatenate([[0.0, 0.0], qd + extra])
    n = jac.shape[0]
    kkt = np.block([[mass, -jac.T], [jac, np.zeros((n, n))]])
    impulses = np.linalg.solve(kkt, np.concatenate([mass @ v_pre, np.zeros(n)]))[9:]
    names = [name for c in HELD for name in c.force_names]
    by_name = dict(zip(names, (float(v) for v in impulses)))
    return HeelStrikeImpact(heel_down_m_s, by_name, by_name["support_heel_fy"] + by_name["support_toe_fy"])


def main(argv: list[str] | None = None) -> int:
    from ..core.config import load_planner
    from ..core.planner import Planner
    from ..core.request import PlanRequest

    params = load_planner()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gait", default="two_phase")
    ap.add_argument("--speed", type=float, default=params.paper_speed_m_s)
    ap.add_argument("--step-length", type=float, default=params.paper_step_length_m)
    args = ap.parse_args(argv)
    plan = Planner().plan(PlanRequest(args.gait, args.speed, args.step_length))
    print(f"{args.gait} {args.speed:g} m/s x {args.step_length:g} m; impulses in N s (rear = old support foot)")
    for v in (0.05, 0.1, 0.2):
        r = heel_strike_impact(plan, v)
        cells = ", ".join(f"{k} {p:+.3f}" for k, p in r.impulses.items())
        print(f"heel down {v:.2f} m/s: {cells}; rear foot {'stays' if r.rear_foot_stays else 'lifts'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
