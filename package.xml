<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>lie_regulator_ros</name>
  <version>0.1.0</version>
  <description>
    Output regulation for systems on matrix Lie groups, after S. de Marco, L. Marconi,
    T. Hamel and R. Mahony, "Output Regulation for Systems on Matrix Lie-group":
    an exosystem, a plant and an internal-model regulator as rclpy nodes (attitude
    tracking on SO(3) with the backstepping torque law), a recorder writing MCAP bags,
    and an offline simulator CLI sharing the same step function.
  </description>

  <maintainer email="maintainers@users.noreply.lieregulatorros.example">lie_regulator_ros maintainers</maintainer>

  <license>Apache-2.0</license>

  <!-- ROS 2 Jazzy packages -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <!-- Python libraries (rosdep keys from rosdistro rosdep/python.yaml) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- numba compiles the numeric kernels (rosdep key python3-numba). -->
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- Robustness campaigns (lie-regulator campaign, ROS-free and optional for the nodes):
       dask.distributed runs them and pyarrow writes their Parquet tables; both come from
       PyPI, pinned in requirements.txt (no rosdep key is declared for them here). -->
  <!-- The MCAP writer needs the `mcap` Python library (with zstandard and lz4).
       rosdistro has no python3-mcap / python3-zstandard key; the pip key
       mcap-ros2-support installs mcap (and with it zstandard and lz4) from PyPI.
       requirements.txt pins the exact versions used by `make test`. -->
  <exec_depend>mcap-ros2-support</exec_depend>

  <!-- Tests: linters and property-based tests. rosbags (python3-rosbags-pip, a pip
       key) reads the recorded bags back in the tests; pinned in requirements.txt. -->
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-rosbags-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
