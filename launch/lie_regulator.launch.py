"""
Launch the lie_regulator_ros closed loop: exosystem, plant and regulator nodes (lockstep).

Usage (on a full ROS 2 Jazzy install)::

    ros2 launch lie_regulator_ros lie_regulator.launch.py
    ros2 launch lie_regulator_ros lie_regulator.launch.py scenario:=paper_so3_kinematic.yaml

``scenario`` is a params file name in the package's ``config/`` share directory (or an
absolute path); ``namespace`` puts all three nodes (and their relative topics) under it.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.actions import Shutdown
from launch.substitutions import LaunchConfiguration
from launch.substitutions import PathJoinSubstitution
from launch_ros.actions import Node

PACKAGE = 'lie_regulator_ros'
DEFAULT_SCENARIO = 'paper_so3_backstepping.yaml'
EXECUTABLES = ('exosystem_node', 'plant_node', 'regulator_node')


def generate_launch_description():
    """Return the launch description: a scenario argument and the three loop nodes."""
    config_dir = os.path.join(get_package_share_directory(PACKAGE), 'config')
    scenario = LaunchConfiguration('scenario')
    namespace = LaunchConfiguration('namespace')
    params_file = PathJoinSubstitution([config_dir, scenario])
    nodes = [
        Node(package=PACKAGE, executable=executable, name=executable[:-len('_node')],
             namespace=namespace, parameters=[params_file], output='screen',
             emulate_tty=True,
             # The plant ends at its duration (exit 0): the launch then ends too.
             on_exit=Shutdown(reason='the plant ended') if executable == 'plant_node' else None)
        for executable in EXECUTABLES
    ]
    return LaunchDescription([
        DeclareLaunchArgument(
            'scenario', default_value=DEFAULT_SCENARIO,
            description='params file in share/lie_regulator_ros/config (or an absolute path)'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the three nodes and their topics'),
        *nodes,
    ])
