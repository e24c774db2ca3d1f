"""The core's Python log records (e.g. compiling the NLP's derivatives) reach the node's ROS log."""

from __future__ import annotations

import logging

import pytest

from tests.ros_helpers import isolated_ros_env

pytestmark = pytest.mark.ros
rclpy = pytest.importorskip("rclpy")


def test_core_log_records_reach_the_node_log_until_the_node_is_destroyed(tmp_path):
    from rclpy.parameter import Parameter

    from biped_planner.ros.node import PlannerNode

    isolated_ros_env()
    context = rclpy.Context()
    rclpy.init(context=context)
    heard: list[tuple[str, str]] = []

    class Recorder:
        def info(self, text: str) -> None:
            heard.append(("info", text))

        def warning(self, text: str) -> None:
            heard.append(("warning", text))

        def error(self, text: str) -> None:
            heard.append(("error", text))

    package_logger = logging.getLogger("biped_planner")
    level_before = package_logger.level
    try:
        node = PlannerNode(context=context, parameter_overrides=[
            Parameter("warm_up", value=False), Parameter("record_bags", value=False),
            Parameter("library_dir", value="none"), Parameter("unique_name_check_s", value=0.0),
            Parameter("bag_dir", value=str(tmp_path))])
        assert package_logger.level == level_before  # a node in someone's process leaves their logging alone
        package_logger.setLevel(logging.INFO)  # what biped_planner_node's main() does for its own process
        node.core_log.ros_logger = Recorder()
        core = logging.getLogger("biped_planner.core.derivatives")
        core.info("compiling %s", "point_ssp")
        core.warning("not compiled")
        assert heard == [("info", "compiling point_ssp"), ("warning", "not compiled")]
        node.destroy_node()
        core.info("after")
        assert heard[-1] == ("warning", "not compiled")
        assert node.core_log not in logging.getLogger("biped_planner").handlers
    finally:
        package_logger.setLevel(level_before)
        rclpy.shutdown(context=context)
