"""The URDF matches robot.yaml and the planner's joint convention (forward kinematics agree)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from biped_planner.core.model import JOINT_MATRIX, JOINT_OFFSET, POINT_NAMES
from biped_planner.core.urdf import DEFAULT_JOINT_NAMES, make_urdf

ROOT = Path(__file__).resolve().parents[1]


def test_committed_urdf_is_the_generated_one(robot):
    assert (ROOT / "urdf" / "biped_planner.urdf").read_text() == make_urdf(robot)


def _urdf_chain(root: ET.Element, first_joint: str) -> list[tuple[np.ndarray, float, float]]:
    """(origin xyz, lower, upper) for hip, knee, ankle of one leg."""
    joints = {j.get("name"): j for j in root.iter("joint")}
    out = []
    for name in (first_joint, first_joint.replace("hip", "knee"), first_joint.replace("hip", "ankle")):
        j = joints[name]
        assert j.find("axis").get("xyz") == "0 1 0"
        xyz = np.array([float(v) for v in j.find("origin").get("xyz").split()])
        lim = j.find("limit")
        out.append((xyz, float(lim.get("lower")), float(lim.get("upper"))))
    return out


def _rot_y(a: float, v: np.ndarray) -> np.ndarray:
    """Rotation about +y of an (x, z) vector."""
    c, s = np.cos(a), np.sin(a)
    return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1]])


def test_urdf_forward_kinematics_equals_the_model(robot, model):
    root = ET.fromstring(make_urdf(robot).split("\n", 1)[1])
    assert [j.get("name") for j in root.iter("joint") if j.get("type") == "revolute"] == list(DEFAULT_JOINT_NAMES)
    chain = _urdf_chain(root, "left_hip")
    rng = np.random.default_rng(3)
    f = robot.foot
    for _ in range(20):
        q = np.array([0.0, np.pi / 2, np.pi / 2, np.pi / 2, np.pi / 2, np.pi / 2, 0.0]) + rng.uniform(-0.5, 0.5, 7)
        joints = JOINT_MATRIX @ q + JOINT_OFFSET  # support ankle, knee, hip, swing hip, knee, ankle
        pts = np.asarray(model.points(q))
        hip = pts[:, POINT_NAMES.index("hip")]
        torso_pitch = -(q[3] - np.pi / 2)  # URDF pitch of base_link in the world
        for side, (a_hip, a_knee, a_ankle) in (("support", joints[[2, 1, 0]]), ("swing", joints[[3, 4, 5]])):
            angle = torso_pitch
            pos = np.zeros(2)
            frames = []
            for (xyz, _, _), a in zip(chain, (a_hip, a_knee, a_ankle)):
                pos = pos + _rot_y(angle, xyz[[0, 2]])
                angle += a
                frames.append((pos.copy(), angle))
            ankle, foot_angle = frames[2]
            for point, local in (("heel", (-f.heel_to_ankle_m, -f.ankle_height_m)),
                                 ("toe", (f.length_m - f.heel_to_ankle_m, -f.ankle_height_m))):
                urdf = ankle + _rot_y(foot_angle, np.array(local))
                expected = pts[:, POINT_NAMES.index(f"{side}_{point}")] - hip
                assert np.allclose(urdf, expected, atol=1e-12), (side, point)
            knee = frames[1][0]
            assert np.allclose(knee, pts[:, POINT_NAMES.index(f"{side}_knee")] - hip, atol=1e-12)
