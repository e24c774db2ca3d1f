"""The second physics engine (sim/bullet.py, PyBullet): the robot behaves physically, so a broken adapter fails.

Standing straight under the joint PD (no feed-forward is needed: every link's centre of mass is above or below its
joint), the ground carries the robot's weight; a horizontal push is held by friction; dropped, it falls as g says
and lands on its feet; limp, it collapses. The same checks hold the MuJoCo plant to the same figures."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from biped_planner.core.config import load_robot  # noqa: E402
from biped_planner.sim.runner import SimConfig, _fall, make_plant  # noqa: E402

ROBOT = load_robot()
MASS_KG = ROBOT.torso.mass_kg + 2 * (ROBOT.femur.mass_kg + ROBOT.tibia.mass_kg + ROBOT.foot.mass_kg)
HIP_Z = ROBOT.femur.length_m + ROBOT.tibia.length_m + ROBOT.foot.ankle_height_m  # standing straight, feet flat
WEIGHT_N = MASS_KG * ROBOT.gravity_m_s2


def _stand(engine: str, kp: float = 800.0, z0: float = HIP_Z, seconds: float = 1.0, push_n: float = 0.0,
           mass_scale: float = 1.0):
    """Hold the straight posture with the PD from hip height z0 for `seconds`; per control step: base (x, z, pitch),
    total ground force (fx, fz), body contact."""
    config = SimConfig(kp_n_m_rad=kp, engine=engine, torso_mass_scale=mass_scale)
    plant = make_plant(config)
    plant.set_state(np.array([0.0, z0]), 0.0, np.zeros(6), np.zeros(3), np.zeros(6))
    base, force, body = [], [], []
    for _ in range(int(round(seconds / config.timestep_s))):
        plant.set_push(push_n)
        plant.step(np.zeros(6))  # ctrl = kp q_ref + kd qd_ref + ff: all zero
        f, _, touch = plant.contact_forces()
        base.append(plant.qpos[:3].copy())
        force.append(f.sum(axis=0))
        body.append(touch)
    return np.array(base), np.array(force), np.array(body), plant


@pytest.mark.parametrize("engine", ["pybullet", "mujoco"])
def test_standing_under_the_pd_the_ground_carries_the_weight(engine):
    base, force, body, plant = _stand(engine)
    late = slice(len(force) // 2, None)
    assert force[late, 1].mean() == pytest.approx(WEIGHT_N, rel=0.02), engine
    assert abs(force[late, 0].mean()) < 0.01 * WEIGHT_N
    assert not body.any()
    assert np.ptp(base[late], axis=0).max() < 1e-3  # at rest
    feet = plant.foot_points()
    assert np.abs(feet[..., 1]).max() < 3e-3  # heels and toes on the ground (MuJoCo's spheres sink ~1 mm)
    assert abs(base[-1, 1] - HIP_Z) < 3e-3


def test_pybullet_plant_has_the_robots_mass_and_a_heavier_torso_weighs_more():
    _, force, _, plant = _stand("pybullet", seconds=0.5, mass_scale=1.1)
    assert plant.total_mass() == pytest.approx(1.1 * MASS_KG - 0.1 * 2 * (ROBOT.femur.mass_kg + ROBOT.tibia.mass_kg
                                                                          + ROBOT.foot.mass_kg), rel=1e-3)
    assert force[-200:, 1].mean() == pytest.approx(plant.total_mass() * ROBOT.gravity_m_s2, rel=0.02)


def test_pybullet_friction_holds_a_push_and_opposes_it():
    push = 10.0  # N at the torso's centre of mass: 9 N m, inside what the feet hold (weight x half a foot, 26 N m)
    base, force, body, _ = _stand("pybullet", seconds=1.5, push_n=push)
    # Newton over the run: the mean ground force is -push + m v_com(end) / 1.5 s, the sway's v_com ~ mm/s
    assert force[:, 0].mean() == pytest.approx(-push, rel=0.03)
    assert force[100:, 0].max() < 0.0  # friction against the push all along (after the first 50 ms)
    assert abs(base[-1, 0]) < 0.01 and not body.any()


def test_pybullet_dropped_robot_falls_freely_then_lands_on_its_feet():
    drop = 0.05
    base, force, body, _ = _stand("pybullet", z0=HIP_Z + drop, seconds=0.8)
    t = 0.05  # s: in flight (the soles reach the ground after sqrt(2 drop / g) = 0.10 s)
    k = int(round(t / SimConfig().timestep_s)) - 1
    assert base[k, 1] == pytest.approx(HIP_Z + drop - 0.5 * ROBOT.gravity_m_s2 * t**2, abs=5e-4)
    assert np.abs(force[:k]).max() == 0.0
    assert abs(base[-1, 1] - HIP_Z) < 5e-3 and not body.any()
    assert force[-100:, 1].mean() == pytest.approx(WEIGHT_N, rel=0.05)


def test_pybullet_limp_robot_collapses_and_the_fall_check_says_so():
    config = SimConfig(kp_n_m_rad=0.0, kd_n_m_s_rad=1.0, engine="pybullet")
    plant = make_plant(config)
    plant.set_state(np.array([0.0, HIP_Z]), 0.02, np.zeros(6), np.zeros(3), np.zeros(6))  # a slight forward lean
    reason = "completed"
    for _ in range(int(2.0 / config.timestep_s)):
        plant.step(np.zeros(6))
        reason = _fall(plant.qpos, np.array([0.0, HIP_Z]), 0.0, 0.8 * HIP_Z, plant.body_contact(), config)
        if reason != "completed":
            break
    assert reason != "completed"


def test_simulate_takes_the_engine_and_refuses_what_only_mujoco_does(capsys):
    from biped_planner.cli import build_parser

    args = build_parser().parse_args(["simulate", "--engine", "pybullet", "--return-map", "2"])
    assert args.engine == "pybullet"
    assert args.func(args) == 2 and "--return-map" in capsys.readouterr().err
    with pytest.raises(ValueError, match="elliptic"):
        make_plant(SimConfig(engine="pybullet")).set_cone("elliptic")
    with pytest.raises(ValueError, match="engine"):
        make_plant(SimConfig(engine="drake"))
