"""MuJoCo re-simulation: conventions (kinematics, signs, base state, inverse dynamics) and a short walk."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from biped_planner.core.model import JOINT_MATRIX, POINT_NAMES  # noqa: E402
from biped_planner.sim import SimConfig, simulate, walk_steps  # noqa: E402
from biped_planner.sim.metrics import run_metrics  # noqa: E402
from biped_planner.sim.reference import from_plan  # noqa: E402
from biped_planner.sim.runner import Plant  # noqa: E402

# MuJoCo bodies / sites against the model's points, first step (left leg = SSP support leg "a").
BODY_POINTS = {"torso": "hip", "left_tibia": "support_knee", "left_foot": "support_ankle",
               "right_tibia": "swing_knee", "right_foot": "swing_ankle"}
SITE_POINTS = {"left_heel": "support_heel", "left_toe": "support_toe", "right_heel": "swing_heel",
               "right_toe": "swing_toe", "torso_top": "torso_top"}
LEG_ORDER = np.array([2, 1, 0, 3, 4, 5])  # model joints (support ankle, knee, hip, swing ...) -> left hip ...


@pytest.fixture(scope="module")
def two_phase(paper_plans):
    return paper_plans["two_phase"]


def _pose(plant: Plant, ref, i: int) -> None:
    plant.set_state(ref.hip[:, i], float(ref.torso_pitch[i]), ref.positions[:, i], np.zeros(3), ref.velocities[:, i])


def _point(plant: Plant, kind: str, name: str) -> np.ndarray:
    obj = mujoco.mjtObj.mjOBJ_SITE if kind == "site" else mujoco.mjtObj.mjOBJ_BODY
    i = mujoco.mj_name2id(plant.model, obj, name)
    return (plant.data.site_xpos if kind == "site" else plant.data.xpos)[i][[0, 2]]


@pytest.mark.parametrize("gait", ["two_phase", "three_phase"])
def test_planned_pose_puts_mujoco_points_where_the_model_has_them(paper_plans, gait):
    """Joint angles + base pose of the trajectory reproduce BipedModel.points in MuJoCo (x-z plane)."""
    plan = paper_plans[gait]
    ref = from_plan(plan, 1, 100.0)
    plant = Plant(SimConfig())
    smp = plan.sample(ref.t)  # SSP labelling, leg a = left (first support leg)
    for i in range(0, ref.t.size, 7):  # SSP and DSP samples
        _pose(plant, ref, i)
        for kind, table in (("body", BODY_POINTS), ("site", SITE_POINTS)):
            for name, point in table.items():
                expected = smp.points[:, POINT_NAMES.index(point), i]
                assert np.allclose(_point(plant, kind, name), expected, atol=1e-9), (gait, ref.t[i], name)


@pytest.mark.parametrize("joint, moved, pivot, axis, sign", [
    (0, ("body", "left_tibia"), ("body", "torso"), 0, -1),  # hip +: extension, knee behind the hip
    (1, ("body", "left_foot"), ("body", "left_tibia"), 0, -1),  # knee +: flexion, ankle behind the knee
    (2, ("site", "left_toe"), ("site", "left_heel"), 1, -1),  # ankle +: plantarflexion, toe below heel
    (None, ("site", "torso_top"), ("body", "torso"), 0, 1),  # base pitch +: torso leans forward
])
def test_hinge_signs_follow_the_urdf_convention(joint, moved, pivot, axis, sign):
    """A positive angle about +y turns +x towards -z: the URDF's hip extension, knee flexion, plantarflexion."""
    plant = Plant(SimConfig())
    joints = np.zeros(6)
    if joint is not None:
        joints[joint] = 0.3
    plant.set_state(np.array([0.0, 0.7]), 0.0 if joint is not None else 0.3, joints, np.zeros(3), np.zeros(6))
    offset = _point(plant, *moved) - _point(plant, *pivot)
    assert sign * offset[axis] > 0.01


def test_initial_base_velocity_holds_the_support_foot_and_matches_the_plan(two_phase):
    """The base rates that keep the flat support foot still equal the plan's hip velocity and torso rate."""
    ref = from_plan(two_phase, 1, 100.0)
    plant = Plant(SimConfig())
    _pose(plant, ref, 0)
    base = plant.base_velocity_holding("left")
    smp = two_phase.sample([0.0])
    hip_v = np.asarray(two_phase.model.point_velocities(smp.link_angles[:, 0], smp.link_rates[:, 0]))
    assert np.allclose(base[:2], hip_v[:, POINT_NAMES.index("hip")], atol=1e-9)
    assert np.isclose(base[2], -smp.link_rates[3, 0], atol=1e-9)  # pitch = pi/2 - torso angle


def test_mujoco_inverse_dynamics_gives_the_planned_efforts(two_phase):
    """mj_inverse of the planned motion, minus the planned contact forces, is the planned joint torque."""
    m = two_phase.model
    hip = m.point_expr("hip")
    jac = ca.jacobian(hip, m.q)
    hip_state = ca.Function("hip", [m.q, m.qd, m.qdd],
                            [hip, jac @ m.qd, jac @ m.qdd + ca.jacobian(jac @ m.qd, m.q) @ m.qd])
    plant = Plant(SimConfig())
    model, data = plant.model, plant.data
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT  # no contacts, no joint-limit forces
    ssp = two_phase.phases[0]  # collocation points of the SSP, labelling a = support = left
    worst, peak = 0.0, 0.0
    for k in range(1, ssp.q.shape[1] - 1, 5):
        q, qd, qdd = ssp.q[:, k], ssp.qd[:, k], ssp.qdd[:, k]
        pos, vel, acc = (np.asarray(x).ravel() for x in hip_state(q, qd, qdd))
        joints = JOINT_MATRIX @ q + np.array([-np.pi / 2, 0, 0, 0, 0, -np.pi / 2])
        data.qpos[:] = np.r_[pos, np.pi / 2 - q[3], joints[LEG_ORDER]]
        data.qvel[:] = np.r_[vel, -qd[3], (JOINT_MATRIX @ qd)[LEG_ORDER]]
        data.qacc[:] = np.r_[acc, -qdd[3], (JOINT_MATRIX @ qdd)[LEG_ORDER]]
        mujoco.mj_inverse(model, data)
        applied = np.zeros(model.nv)
        force = dict(zip(ssp.phase.force_names, ssp.forces[:, k]))  # N, flat support foot
        for point, site in (("support_heel", plant.foot_sites[0, 0]), ("support_toe", plant.foot_sites[0, 1])):
            f = np.array([force.get(f"{point}_fx", 0.0), 0.0, force[f"{point}_fy"]])
            mujoco.mj_applyFT(model, data, f, np.zeros(3), data.site_xpos[site], int(model.site_bodyid[site]),
                              applied)
        generalized = data.qfrc_inverse - applied
        planned = np.r_[np.zeros(3), ssp.u[:, k][LEG_ORDER]]
        worst = max(worst, float(np.max(np.abs(generalized - planned))))
        peak = max(peak, float(np.max(np.abs(planned))))
    assert peak > 5.0  # real loads, not trivial zeros
    assert worst < 1e-4, worst


def test_two_step_walk_tracks_the_plan(two_phase, tmp_path):
    """A 2-step run walks both steps with small errors; its figure and metrics are written."""
    run = simulate(two_phase, SimConfig(kp_n_m_rad=800.0, num_steps=2))
    metrics = run_metrics(run)
    assert run.steps_walked == 2 and metrics["stop_reason"] == "completed"
    assert metrics["rms_joint_error_rad"] < 0.05
    assert abs(metrics["speed_achieved_m_s"] - two_phase.request.speed_m_s) < 0.15 * two_phase.request.speed_m_s
    assert 0.0 < metrics["pd_ff_torque_ratio"] < 1.0  # the feed-forward carries the motion
    assert metrics["max_support_foot_slip_m"] < 0.01
    # One slide figure per double support walked; the landing heel creeps (~5 mm measured), it does not skid.
    assert len(metrics["landing_heel_slide_m"]) == 2 and max(metrics["landing_heel_slide_m"]) < 0.01
    # Simulated CoP stays within the planned support polygon (2 cm tolerance) while the robot is loaded.
    ref = run.reference
    lo, hi = (np.interp(run.t, ref.t, a) for a in (ref.support_min_x, ref.support_max_x))
    loaded = np.isfinite(run.cop_x)
    assert loaded.mean() > 0.99
    assert np.mean((run.cop_x[loaded] > lo[loaded] - 0.02) & (run.cop_x[loaded] < hi[loaded] + 0.02)) > 0.95
    # Ground reaction carries the robot's weight on average.
    weight = two_phase.model.body_weight_n
    assert abs(run.foot_force[:, :, 1].sum(axis=1).mean() - weight) < 0.05 * weight
    from biped_planner.sim.figures import plot_run

    assert plot_run(run, tmp_path / "run.png", "two steps").stat().st_size > 10_000


def test_feed_forward_alone_falls_and_the_detector_says_so(two_phase):
    """Without feedback the robot falls within a step or two: the stop is detected and explained."""
    run = simulate(two_phase, SimConfig(kp_n_m_rad=0.0, num_steps=3))
    assert run.fell and run.steps_walked < 3 and run.t_stop_s < 2.0
    assert walk_steps(two_phase, 2, 800.0) == 2


def test_torso_mass_error_is_in_the_simulated_model(robot):
    """torso_mass_scale changes the simulated total mass by that share of the torso."""
    nominal = mujoco.mj_getTotalmass(Plant(SimConfig()).model)
    heavier = mujoco.mj_getTotalmass(Plant(SimConfig(torso_mass_scale=1.05)).model)
    assert np.isclose(nominal, robot.total_mass_kg)
    assert np.isclose(heavier - nominal, 0.05 * robot.torso.mass_kg)


def test_simulate_command_prints_json(planner, monkeypatch, capsys):
    """`biped-planner simulate --json` plans, simulates two steps and prints the metrics."""
    from biped_planner import cli

    monkeypatch.setattr("biped_planner.core.planner.Planner", lambda: planner)
    code = cli.main(["simulate", "--gait", "two_phase", "--steps", "2", "--kp", "800", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["steps_walked"] == 2 and out["gait"] == "two_phase"


def test_return_map_finds_the_flip_at_kp_400_and_a_contraction_at_kp_1600(two_phase):
    """The linearised step-to-step map of docs/robustness.md: at Kp 400 errors come back with the opposite sign
    and larger (the alternating touchdown errors), at Kp 1600 they die out; half the perturbation agrees."""
    from biped_planner.sim.returnmap import COORDINATES, format_return_map, plan_return_map

    flip = plan_return_map(two_phase, SimConfig(kp_n_m_rad=400.0))
    assert flip.jacobian.shape == (12, 12) and len(COORDINATES) == 6
    assert abs(flip.eigenvalues[0].imag) < 1e-9 and flip.eigenvalues[0].real < -1.0
    half = plan_return_map(two_phase, SimConfig(kp_n_m_rad=400.0), perturbation_scale=0.5)
    assert abs(half.eigenvalues[0] - flip.eigenvalues[0]) < 0.1 * abs(flip.eigenvalues[0])
    # The mode is the support leg swaying: its three joints err with one sign, the swing leg's barely.
    support_rates, swing_rates = flip.dominant_mode[6:9], flip.dominant_mode[9:]
    assert np.all(support_rates > 0) or np.all(support_rates < 0)
    assert np.abs(swing_rates).max() < np.abs(support_rates).max()
    assert plan_return_map(two_phase, SimConfig(kp_n_m_rad=1600.0)).spectral_radius < 1.0
    assert "errors grow" in format_return_map(flip)


def test_study_writes_walking_transition_and_multiplier_tables(tmp_path):
    """simulate-study on one robust plan, one gain and two dampings: the steps table, the per-profile summary,
    the transitions, the multipliers, single support under joint PD, the JSON."""
    from biped_planner.sim.study import StudySpec, run_study

    spec = StudySpec(gains=(1600.0,), num_steps=2, requests=((0.5119, 0.4095),), mass_scales=(1.0,),
                     gaits=("two_phase",), profiles=("robust",), kd_inertias_kg_m2=(0.1, 2.0))
    row, damped = run_study(spec, SimConfig(), tmp_path)
    assert row.error is None and row.runs[(1.0, 1600.0)]["steps_walked"] == 2
    assert row.planned_from.startswith("library (")  # as the node plans it: from the shipped library's nearest entry
    assert damped.planned_from == row.planned_from  # one plan, tracked with each damping
    assert row.runs[(1.0, 1600.0)]["kd_n_m_s_rad"] == pytest.approx(2.0 * np.sqrt(0.1 * 1600.0))
    assert damped.runs[(1.0, 1600.0)]["kd_n_m_s_rad"] == pytest.approx(2.0 * np.sqrt(2.0 * 1600.0))
    assert abs(row.multipliers[1600.0]) < 1.0  # Kp 1600 contracts (docs/robustness.md)
    text = (tmp_path / "simulation.md").read_text()
    assert "## Contact transitions" in text and "## Step-to-step multipliers" in text
    assert "| robust, kd I 0.1 | 1 | 1 |" in text  # the summary: 1 plan, walking at kp 1600
    assert "| robust, kd I 2 | 1 |" in text
    label = "| robust, kd I 0.1 | two_phase | 0.5119 | 0.4095 |"
    assert f"{label} {row.planned_from} | " in text
    line = next(s for s in text.splitlines() if s.startswith(f"{label} **"))
    assert f"{row.multipliers[1600.0].real:+.2f}" in line
    rates = []
    for setting in ("0.1", "2"):
        statics = next(s for s in text.splitlines()
                       if s.startswith(f"| robust, kd I {setting} | two_phase | 0.5119 | 0.4095 | 0.600 |"))
        floor, rate = statics.split("|")[6:8]
        assert float(floor) > 200.0 and float(rate) < 0.0
        rates.append(float(rate))
    assert rates[1] < rates[0]  # the larger damping makes the frozen-posture sway decay faster
    saved = json.loads((tmp_path / "figures" / "simulation" / "simulation.json").read_text())
    assert saved[0]["multipliers"]["1600"][0] == row.multipliers[1600.0].real
    assert [r["kd_inertia_kg_m2"] for r in saved] == [0.1, 2.0]


def test_study_refuses_a_fixed_kd_with_several_dampings(tmp_path, capsys):
    """--kd fixes kd for every run, so comparing --kd-inertia values would give identical rows: refused."""
    from biped_planner import cli

    code = cli.main(["simulate-study", "--out", str(tmp_path), "--kd", "10", "--kd-inertia", "0.1", "2"])
    assert code == 2 and "--kd fixes kd" in capsys.readouterr().err
    assert not (tmp_path / "simulation.md").exists()
