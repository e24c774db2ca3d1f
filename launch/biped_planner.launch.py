"""Start biped_planner_node with its parameters file.

    ros2 launch biped_planner biped_planner.launch.py
    ros2 launch biped_planner biped_planner.launch.py params_file:=/path/to/my.params.yaml namespace:=robot2

The parameters file (config/biped_planner.params.yaml, installed to share/biped_planner/config) lists every node
parameter with its default and unit; copy it and edit the values. Installed by setup.py (colcon).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "biped_planner"
EXECUTABLE = "biped_planner_node"
PARAMS_FILE = "biped_planner.params.yaml"


def generate_launch_description() -> LaunchDescription:
    default_params = os.path.join(get_package_share_directory(PACKAGE), "config", PARAMS_FILE)
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="the node's parameters file (every parameter with its default)"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the node"),
        Node(
            package=PACKAGE,
            executable=EXECUTABLE,
            name="biped_planner",
            namespace=LaunchConfiguration("namespace"),
            parameters=[LaunchConfiguration("params_file")],
            output="screen",
            emulate_tty=True,
        ),
    ])
