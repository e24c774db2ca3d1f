"""Measured states (core.state): conversion to the planner's coordinates and back, agreement with MuJoCo's model,
and a typed refusal of every kind of bad state (no solve here; tests/test_replan.py plans from them)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from biped_planner.core.errors import InvalidRequestError, UnreachableRequestError
from biped_planner.core.state import (
    InconsistentStateError,
    InvalidStateError,
    MeasuredState,
    StaleStateError,
    UnreachableStateError,
    measured_from_model,
    points,
    to_model_state,
)


def toe_off_posture(robot, toe_height_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A toe-off-like state: support foot flat, the swing leg behind with its toe at toe_height_m, moving."""
    q = np.array([0.0, math.pi / 2 - 0.25, math.pi / 2 - 0.05, math.pi / 2 - 0.03, math.pi / 2 + 0.45,
                  math.pi / 2 + 0.2, 0.6])
    for _ in range(30):  # the swing foot's angle that puts its toe at the wanted height
        h = points(robot, q)["swing_toe"][1] - toe_height_m
        dq = q.copy()
        dq[6] += 1e-7
        q[6] -= h / ((points(robot, dq)["swing_toe"][1] - toe_height_m - h) / 1e-7)
    qd = np.array([0.0, 1.2, 1.0, 0.3, 1.5, 2.5, 3.0])  # swing toe leaving upward (checked below)
    return q, qd


@pytest.fixture
def state(robot):
    q, qd = toe_off_posture(robot)
    return q, qd, measured_from_model(q, qd, "left", robot, (0.7, 0.0))


@pytest.mark.parametrize("leg", ["left", "right"])
def test_a_perfect_measurement_converts_back_to_the_model_state(robot, leg):
    q, qd = toe_off_posture(robot)
    m = measured_from_model(q, qd, leg, robot, (1.3, 0.0))
    s = to_model_state(m, robot)
    assert s.support_leg == leg
    assert np.allclose(s.q, q, atol=1e-12) and np.allclose(s.qd, qd, atol=1e-12)
    assert np.allclose(s.heel_world_m, (1.3, 0.0), atol=1e-12)
    assert s.adjusted == {}
    pos, vel = s.joints_left_right()
    assert np.allclose(pos, m.position, atol=1e-12) and np.allclose(vel, m.velocity, atol=1e-12)
    assert s.residuals["right_toe_vz_m_s" if leg == "left" else "left_toe_vz_m_s"] > 0  # leaving upward


def test_joint_order_is_by_name(robot, state):
    _, _, m = state
    order = [5, 2, 0, 4, 1, 3]
    shuffled = replace(m, joint_names=tuple(m.joint_names[i] for i in order),
                       position=tuple(m.position[i] for i in order), velocity=tuple(m.velocity[i] for i in order))
    a, b = to_model_state(m, robot), to_model_state(shuffled, robot)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.qd, b.qd)


@pytest.mark.parametrize("leg", ["left", "right"])
def test_the_conversion_agrees_with_mujoco(robot, leg):
    """The state set in MuJoCo (base pose and twist, joints) puts the stance foot flat at rest on the ground where the
    conversion says its heel is, and the swing toe where the model has it."""
    mujoco = pytest.importorskip("mujoco")
    from biped_planner.sim.runner import Plant, SimConfig

    q, qd = toe_off_posture(robot, 0.01)
    m = measured_from_model(q, qd, leg, robot, (0.4, 0.0))
    plant = Plant(SimConfig(), robot)
    b = m.base
    plant.set_state(np.array([b.x, b.z]), b.pitch, np.array(m.position), np.array([b.vx, b.vz, b.pitch_rate]),
                    np.array(m.velocity))
    i = 0 if leg == "left" else 1
    heel, toe = plant.data.site_xpos[plant.foot_sites[i]][:, [0, 2]]
    assert np.allclose(heel, (0.4, 0.0), atol=1e-9) and np.allclose(toe, (0.4 + robot.foot.length_m, 0.0), atol=1e-9)
    swing_toe = plant.data.site_xpos[plant.foot_sites[1 - i, 1]][[0, 2]]
    assert np.allclose(swing_toe, np.array([0.4, 0.0]) + points(robot, q)["swing_toe"], atol=1e-9)
    jacp = np.zeros((3, plant.model.nv))
    mujoco.mj_jacSite(plant.model, plant.data, jacp, None, int(plant.foot_sites[i, 0]))
    assert np.allclose(jacp[[0, 2]] @ plant.data.qvel, 0.0, atol=1e-9)  # the stance heel at rest


def test_state_json_round_trip(tmp_path, robot, state):
    _, _, m = state
    m = replace(m, stamp_s=12.5)
    path = tmp_path / "state.json"
    import json

    path.write_text(json.dumps(m.to_dict()))
    assert MeasuredState.load(path) == m
    with pytest.raises(InvalidStateError, match="base.pitch_rate"):
        d = m.to_dict()
        del d["base"]["pitch_rate"]
        MeasuredState.from_dict(d)
    with pytest.raises(InvalidStateError, match="state"):
        path.write_text("{not json")
        MeasuredState.load(path)


def _bad(m, field, value):
    if field in ("position", "velocity"):
        values = list(getattr(m, field))
        values[1] = value
        return replace(m, **{field: tuple(values)})
    return replace(m, base=replace(m.base, **{field: value}))


@pytest.mark.parametrize(("change", "error", "kind", "field"), [
    (lambda m: _bad(m, "position", math.nan), InvalidStateError, "non_finite", "position[left_knee]"),
    (lambda m: _bad(m, "velocity", math.inf), InvalidStateError, "non_finite", "velocity[left_knee]"),
    (lambda m: _bad(m, "pitch", math.nan), InvalidStateError, "non_finite", "base.pitch"),
    (lambda m: _bad(m, "position", -0.3), InvalidStateError, "joint_limit", "position[left_knee]"),
    (lambda m: _bad(m, "velocity", 25.0), InvalidStateError, "joint_limit", "velocity[left_knee]"),
    (lambda m: replace(m, joint_names=m.joint_names[:5] + ("neck",)), InvalidStateError, "malformed", "joint_names"),
    (lambda m: replace(m, position=m.position[:5]), InvalidStateError, "malformed", "position"),
    (lambda m: replace(m, stance="flying"), InvalidStateError, "malformed", "stance"),
    (lambda m: replace(m, stamp_s=1.0), StaleStateError, "stale", "stamp_s"),  # now = 2 s
    (lambda m: replace(m, stamp_s=2.5), StaleStateError, "stale", "stamp_s"),  # from the future
    (lambda m: _bad(m, "z", m.base.z + 0.02), InconsistentStateError, "inconsistent", "stance"),  # heel 2 cm up
    (lambda m: _bad(m, "pitch", m.base.pitch + 0.1), InconsistentStateError, "inconsistent", "stance"),  # foot tilted
    (lambda m: _bad(m, "vx", m.base.vx + 0.5), InconsistentStateError, "inconsistent", "stance"),  # foot sliding
    (lambda m: _bad(m, "pitch_rate", m.base.pitch_rate + 2.0), InconsistentStateError, "inconsistent", "stance"),
    (lambda m: replace(m, stance="right"), InconsistentStateError, "inconsistent", "stance"),  # the lifted foot
])
def test_bad_states_are_refused_with_a_typed_error(robot, state, change, error, kind, field):
    _, _, m = state
    with pytest.raises(error) as info:
        to_model_state(change(replace(m, stamp_s=2.0)), robot, now_s=2.0)
    assert type(info.value) is error and isinstance(info.value, InvalidRequestError)
    assert info.value.kind == kind and info.value.field.startswith(field), (info.value.kind, info.value.field)
    assert info.value.code == "invalid_request"


def test_a_joint_just_past_its_limit_is_clamped_onto_it(robot, state):
    """Soft joint limits (MuJoCo's, a real knee's): a stance knee measured 10 mrad past straight starts the plan
    straight; the base follows from the clamped stance leg."""
    q, qd = toe_off_posture(robot)
    q[5], q[6] = q[4] - 0.9, 0.3  # the swing foot off the ground (swing knee bent 0.9 rad)
    q[2] = q[1] - 0.01  # the support knee 10 mrad hyper-extended
    m = measured_from_model(q, qd, "left", robot)
    s = to_model_state(m, robot)
    assert s.adjusted == {"position[left_knee]": pytest.approx(0.01)}
    pos, _ = s.joints_left_right()
    assert pos[1] == 0.0 and np.allclose(np.delete(pos, 1), np.delete(np.array(m.position), 1), atol=1e-12)


def test_double_support_and_a_swing_foot_below_the_ground(robot):
    q, qd = toe_off_posture(robot, -0.01)  # the swing toe 10 mm into the ground: no sensor reads that
    with pytest.raises(InconsistentStateError, match="below the ground"):
        to_model_state(measured_from_model(q, qd, "left", robot), robot)
    q, qd = toe_off_posture(robot, -0.001)  # 1 mm (contact penetration): lifted by the least swing-joint change
    s = to_model_state(measured_from_model(q, qd, "left", robot), robot)
    assert abs(points(robot, s.q)["swing_toe"][1]) < 1e-6
    assert set(s.adjusted) <= {"position[right_hip]", "position[right_knee]", "position[right_ankle]",
                               "velocity[right_hip]", "velocity[right_knee]", "velocity[right_ankle]"}
    assert 0 < max(abs(v) for v in s.adjusted.values()) < 0.02
    q, qd = toe_off_posture(robot, 0.0)
    qd[4:] = 0.0  # at rest: the swing toe does not leave; stance "both" is consistent, but no step starts there
    q[4:] = q[2]  # ... with the swing leg straight under the hip and its foot flat beside the stance foot
    q[5] = q[1]
    q[6] = 0.0
    m = measured_from_model(q, np.zeros(7), "left", robot)
    with pytest.raises(UnreachableStateError) as info:
        to_model_state(replace(m, stance="both"), robot)
    assert isinstance(info.value, UnreachableRequestError) and info.value.code == "unreachable"


def test_walk_from_state_refuses_an_inconsistent_state_in_one_line(tmp_path, robot, state):
    import json
    import subprocess

    from tests.ros_helpers import CLI_EXE

    _, _, m = state
    d = m.to_dict()
    d["base"]["z"] += 0.02  # the stance heel 2 cm above the ground
    path = tmp_path / "state.json"
    path.write_text(json.dumps(d))
    out = subprocess.run([CLI_EXE, "walk", "--gait", "two_phase", "--segment", "0.5119,0.4095,1", "--from-state",
                          str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr
    assert "invalid_request: stance: the left foot is said to be down but its heel height is +0.0200 m" in out.stderr



def test_the_stance_foot_rotation_can_go_to_its_ankle(robot, state):
    """stance_rate_to 'base': the links keep the absolute rates the base pitch rate gives them, the stance ankle's rate
    takes the foot's measured rotation (reported); 'joints' (default): the joints are kept, the base follows."""
    from biped_planner.core.state import StateTolerances

    _, qd, m = state
    turning = replace(m, base=replace(m.base, pitch_rate=m.base.pitch_rate + 0.3))  # the stance foot turns 0.3 rad/s
    loose = StateTolerances(stance_speed_m_s=0.5)  # the heel then moves at 0.19 m/s too (0.3 rad/s about the hip)
    kept = to_model_state(turning, robot, loose)
    assert kept.adjusted == {} and np.allclose(kept.joints_left_right()[1], m.velocity, atol=1e-12)
    absorbed = to_model_state(turning, robot, replace(loose, stance_rate_to="base"))
    assert absorbed.adjusted == {"velocity[left_ankle]": pytest.approx(-0.3)}
    assert np.allclose(absorbed.qd[1:], qd[1:] - 0.3, atol=1e-12) and absorbed.qd[0] == 0.0
