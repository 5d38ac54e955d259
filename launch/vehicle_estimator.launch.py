"""
Launch the loop on a vehicle that has an attitude estimator instead of a direction sensor.

exosystem_node publishes the inertial reference directions, direction_sensor_node turns
them into body directions with the estimator's attitude (y_i = R^T X_d y°_i), and
regulator_node regulates.  With ``simulate:=true`` (the default) plant_node stands in for
the vehicle and its estimator: it publishes ``imu`` and, with ``publish_directions``
false (set here), no direction of its own, so the regulator sees only the sensor's.  On a
vehicle (``simulate:=false``) the vehicle's own estimator publishes ``imu`` (or
``attitude`` / ``odom``, see direction_sensor.attitude_topic_type).

Usage (on a full ROS 2 Jazzy install)::

    ros2 launch lie_regulator_ros vehicle_estimator.launch.py
    ros2 launch lie_regulator_ros vehicle_estimator.launch.py simulate:=false

``scenario`` is a params file name in the package's ``config/`` share directory (or an
absolute path); ``namespace`` puts all nodes (and their relative topics) under it.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.actions import Shutdown
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch.substitutions import PathJoinSubstitution
from launch_ros.actions import Node

PACKAGE = 'lie_regulator_ros'
DEFAULT_SCENARIO = 'paper_so3_vehicle.yaml'
EXECUTABLES = ('exosystem_node', 'direction_sensor_node', 'regulator_node')
#: Started only with simulate:=true, in place of the vehicle.
SIMULATED = 'plant_node'
#: The simulated plant must not publish its own (true) directions next to the sensor's.
PLANT_OVERRIDES = {'publish_directions': False}


def generate_launch_description():
    """Return the launch description: scenario, simulate and namespace arguments, nodes."""
    config_dir = os.path.join(get_package_share_directory(PACKAGE), 'config')
    scenario = LaunchConfiguration('scenario')
    namespace = LaunchConfiguration('namespace')
    params_file = PathJoinSubstitution([config_dir, scenario])
    nodes = [
        Node(package=PACKAGE, executable=executable, name=executable[:-len('_node')],
             namespace=namespace, parameters=[params_file], output='screen',
             emulate_tty=True)
        for executable in EXECUTABLES
    ]
    plant = Node(package=PACKAGE, executable=SIMULATED, name=SIMULATED[:-len('_node')],
                 namespace=namespace, parameters=[params_file, PLANT_OVERRIDES],
                 output='screen', emulate_tty=True,
                 condition=IfCondition(LaunchConfiguration('simulate')),
                 # The simulated plant ends at its duration (exit 0): so does the launch.
                 on_exit=Shutdown(reason='the plant ended'))
    return LaunchDescription([
        DeclareLaunchArgument(
            'scenario', default_value=DEFAULT_SCENARIO,
            description='params file in share/lie_regulator_ros/config (or an absolute path)'),
        DeclareLaunchArgument(
            'simulate', default_value='true',
            description="true: plant_node stands in for the vehicle and its estimator; "
                        "false: the vehicle's estimator publishes the attitude"),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the nodes and their topics'),
        *nodes,
        plant,
    ])
