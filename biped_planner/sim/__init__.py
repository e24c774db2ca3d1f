"""Closed-loop re-simulation of plans in MuJoCo (joint PD + feed-forward), ROS-free.

`simulate(plan, config)` runs a plan's multi-step trajectory; `walk_steps(plan, num_steps, kp)` is the
one-number answer (steps walked before a fall, or num_steps).
"""

from __future__ import annotations

from ..core.solution import GaitPlan
from .reference import Reference, from_plan
from .runner import SimConfig, SimRun, simulate_reference

__all__ = ["Reference", "SimConfig", "SimRun", "simulate", "walk_steps"]


def simulate(plan: GaitPlan, config: SimConfig | None = None) -> SimRun:
    """Simulate config.num_steps steps of a plan at config.rate_hz (default SimConfig())."""
    config = config or SimConfig()
    return simulate_reference(from_plan(plan, config.num_steps, config.rate_hz, config.first_support_leg), config)


def walk_steps(plan: GaitPlan, num_steps: int, kp: float) -> int:
    """Steps walked in simulation (num_steps if it never falls) with PD gain kp (N m/rad), defaults otherwise."""
    return simulate(plan, SimConfig(kp_n_m_rad=kp, num_steps=num_steps)).steps_walked
