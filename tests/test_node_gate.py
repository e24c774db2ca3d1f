"""The gate refusing through the node (issue 38): a request inside the region whose plan misses the gate is answered
VERIFICATION_FAILED with the failing figures named, and nothing is published or recorded; the node keeps serving."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.ros_helpers import call, isolated_ros_env, spin_until, start_node, stop_node

pytestmark = [pytest.mark.ros, pytest.mark.slow]
rclpy = pytest.importorskip("rclpy")
from biped_planner_interfaces.msg import PlanningErrorCode  # noqa: E402
from biped_planner_interfaces.srv import PlanGait  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def coarse_gated_planner_yaml(folder: Path) -> Path:
    """planner.yaml with a 4-interval first mesh and no refinement, the gate as shipped: its plans miss the gate."""
    import yaml

    from biped_planner.core.config import default_config_dir

    d = yaml.safe_load((default_config_dir() / "planner.yaml").read_text())
    d["transcription"]["intervals_per_phase"] = 4
    d.setdefault("mesh_refinement", {})["max_rounds"] = 0
    path = Path(folder) / "planner_coarse_gated.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def test_a_plan_the_gate_refuses_is_answered_verification_failed_with_nothing_published(tmp_path):
    bag_dir = tmp_path / "bags"
    proc = start_node(bag_dir, tmp_path / "node.log", f"planner_yaml:={coarse_gated_planner_yaml(tmp_path)}")
    isolated_ros_env()
    rclpy.init()
    node = rclpy.create_node("test_gate_client")
    try:
        client = node.create_client(PlanGait, "/biped_planner/plan_gait")
        assert client.wait_for_service(timeout_sec=30), (tmp_path / "node.log").read_text()
        published = []
        node.create_subscription(JointTrajectory, "/biped_planner/joint_trajectory", published.append, LATCHED)
        for _ in range(2):  # refused, and refused again: the node keeps serving
            r = call(node, client, PlanGait.Request(gait_type="two_phase", speed=0.5119, step_length=0.4095))
            assert not r.success and r.error_code.val == PlanningErrorCode.VERIFICATION_FAILED, r.message
            assert "verification gate" in r.message and " > " in r.message, r.message  # the failing figures
            assert r.bag_path == "" and len(r.trajectory.points) == 0
        assert not spin_until(node, lambda: bool(published), 3.0), "a refused plan was published"
        assert not bag_dir.exists() or not any(bag_dir.iterdir()), list(bag_dir.iterdir())
    finally:
        node.destroy_node()
        rclpy.shutdown()
        stop_node(proc)
