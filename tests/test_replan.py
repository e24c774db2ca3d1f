"""Re-planning from a measured state (issue 36), in the core and in MuJoCo: a walk planned from a perturbed toe-off
state (every joint rate off by 0.1 rad/s, the base speed by 0.05 m/s) starts exactly at the measured state and ends
at rest; a perturbation the swing foot cannot start from as measured is planned from its reported projection; a
tiny closed loop re-plans at a toe-off and walks on."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from biped_planner.core.request import PlanRequest
from biped_planner.core.state import (
    measured_from_model,
    replan_request,
    replan_step,
    to_model_state,
)
from biped_planner.core.urdf import DEFAULT_JOINT_NAMES
from biped_planner.core.walk import plan_walk, toe_off_state

pytestmark = pytest.mark.slow
PAPER = (0.5119, 0.4095)
JOINTS = list(DEFAULT_JOINT_NAMES)
RATE_HZ = 200.0


def perturbed(robot, plan, sign: float, leg: str = "left"):
    """The plan's toe-off state as a perfect sensor reads it, every joint rate and the base speed then off."""
    x = np.asarray(toe_off_state(plan))
    m = measured_from_model(x[:7], x[7:], leg, robot, (0.8, 0.0))
    return replace(m, velocity=tuple(np.asarray(m.velocity) + sign * 0.1),
                   base=replace(m.base, vx=m.base.vx + sign * 0.05))


@pytest.fixture(scope="module")
def planner():
    """The default planner with a 300 s solve limit (the session's 60 s cap timed a termination out on a
    machine loaded 5x over its cores)."""
    from biped_planner.core.planner import Planner

    return Planner(ipopt_options={"ipopt.max_wall_time": 300.0})


@pytest.fixture(scope="module")
def periodic(planner):
    return planner.plan(PlanRequest("two_phase", *PAPER))


@pytest.fixture(scope="module")
def replanned(planner, periodic):
    """A walk re-planned from the perturbed state: start 'walking' from it, one periodic step, then standing."""
    measured = perturbed(planner.robot, periodic, -1.0)
    state = to_model_state(measured, planner.robot)
    walk = plan_walk(planner, replan_request(state, "two_phase", ((*PAPER, 1),)),
                     periodic=lambda r: (periodic, "given"))
    return measured, state, walk


def test_a_walk_from_a_perturbed_state_starts_at_it_and_ends_at_rest(replanned, params):
    measured, state, walk = replanned
    assert state.adjusted == {}  # the rates leave the rear toe upward: nothing to project
    assert state.residuals["left_heel_speed_m_s"] == pytest.approx(0.05, abs=0.02)  # measured, then trusted to legs
    assert [s.kind for s in walk.steps] == ["transition", "periodic", "termination"]
    for s in walk.steps:
        assert not s.plan.verification_failures, (s.kind, s.plan.verification_failures)
    samples = walk.samples(RATE_HZ, JOINTS, state.support_leg)
    assert np.allclose(samples.positions[:, 0], measured.position, atol=1e-6)
    assert np.allclose(samples.velocities[:, 0], measured.velocity, atol=1e-6)
    assert np.max(np.abs(samples.velocities[:, -1])) < 1e-6  # at rest
    assert walk.steps[0].plan.verification["boundary_error"] <= params.verification.periodicity


def test_a_state_the_swing_foot_cannot_start_from_is_planned_from_its_reported_projection(planner, periodic,
                                                                                        replanned):
    """Rates off by +0.1 rad/s drive the rear toe, on the ground at toe-off, into it (-0.055 m/s): the least change
    of the swing leg's rates that stops it is reported, and only that differs from the measured state."""
    _, _, walk = replanned
    measured = perturbed(planner.robot, periodic, +1.0)
    state = to_model_state(measured, planner.robot)
    assert state.residuals["right_toe_vz_m_s"] < -0.05
    assert set(state.adjusted) <= {"velocity[right_hip]", "velocity[right_knee]", "velocity[right_ankle]"}
    assert 0.05 < max(abs(v) for v in state.adjusted.values()) < 0.5
    new = replan_step(planner, walk, 1, state)  # the walk's periodic step re-planned from this state
    assert [s.kind for s in new.steps] == ["transition", "termination"]
    assert new.steps[1].plan is walk.steps[2].plan  # the rest of the walk kept
    s0 = new.samples(RATE_HZ, JOINTS, "left")
    expected = np.asarray(measured.velocity).copy()
    for name, change in state.adjusted.items():
        expected[JOINTS.index(name[len("velocity["):-1])] += change
    assert np.allclose(s0.positions[:, 0], measured.position, atol=1e-6)
    assert np.allclose(s0.velocities[:, 0], expected, atol=1e-6)
    assert np.max(np.abs(s0.velocities[:, -1])) < 1e-6


def test_a_tiny_closed_loop_re_plans_at_a_toe_off_and_walks_on(planner, replanned):
    pytest.importorskip("mujoco")
    from biped_planner.sim.replan import ReplanConfig, Replanner, simulate_replanned
    from biped_planner.sim.runner import SimConfig

    _, _, walk = replanned
    run = simulate_replanned(walk, SimConfig(kp_n_m_rad=1600.0, kd_inertia_kg_m2=0.1, rate_hz=RATE_HZ),
                             ReplanConfig(replan_steps=(1,), latency="zero"), Replanner(planner), RATE_HZ)
    assert len(run.events) == 1, run.events
    e = run.events[0]
    assert e.outcome == "planned" and e.t_applied_s == e.t_measured_s, e
    # at the actual toe-off: the rear foot unloaded, within the window after the planned one
    assert 0.0 <= e.t_measured_s - walk.steps[0].plan.period_s <= ReplanConfig().window_s[1]
    assert run.walked, run.stop_reason


def test_a_two_phase_re_plan_tries_the_uniform_first_mesh_first_and_falls_back(planner, replanned, monkeypatch):
    """walk.replan_uniform_mesh_first: a two-phase re-plan's first attempt is on the uniform first mesh (its
    latency: docs/benchmark.md, lever 17), the target plan's refined mesh next; without the gait listed, the
    refined mesh comes first. Every attempt refused here, so the last refusal is raised."""
    from biped_planner.core.errors import SolverFailedError
    from biped_planner.core.transcription import Mesh

    _, state, walk = replanned
    uniform = Mesh.uniform(planner.base_counts("two_phase/transition")).counts
    meshes: list[tuple[int, ...]] = []

    def refuse(request, **kwargs):
        meshes.append(kwargs["mesh"].counts)
        raise SolverFailedError(f"refused attempt {len(meshes)}", 0, 0.0)

    monkeypatch.setattr(planner, "plan", refuse)
    with pytest.raises(SolverFailedError, match="refused attempt 4"):
        replan_step(planner, walk, 1, state)
    with_uniform_first = list(meshes)
    assert len(with_uniform_first) == 4 and with_uniform_first[0] == uniform, with_uniform_first
    meshes.clear()
    walk_params = replace(planner.params.walk, replan_uniform_mesh_first=())
    monkeypatch.setattr(planner, "params", replace(planner.params, walk=walk_params))
    with pytest.raises(SolverFailedError, match="refused attempt 3"):
        replan_step(planner, walk, 1, state)
    assert meshes == with_uniform_first[1:]  # the same attempts, without the uniform one in front
