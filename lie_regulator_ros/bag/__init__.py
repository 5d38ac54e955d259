"""
MCAP recording storage, compatible with rosbag2 Jazzy bags; imports without ROS.

:mod:`.msgdefs` (complete ``.msg`` definitions), :mod:`.qos` (QoS profiles in rosbag2's
form), :mod:`.yamlfmt` (rosbag2's YAML), :mod:`.metadata` (``metadata.yaml``),
:mod:`.writer` (:class:`~.writer.BagWriter`), :mod:`.reader` (:class:`~.reader.BagReader`,
:func:`~.reader.read_messages`), :mod:`.info` (:func:`~.info.bag_info`), :mod:`.recover`
(:func:`~.recover.recover_bag`), :mod:`.rostypes` (message classes by name, type hashes),
:mod:`.loopbag` (the scenario a bag of the loop stores, its topics) and :mod:`.cli` (the
``bag-info`` and ``bag-recover`` subcommands). Two functions convert to rclpy objects and
import rclpy when called: :func:`.qos.profile_to_rclpy` and :func:`.loopbag.decode`.

The tools that need ROS are in :mod:`lie_regulator_ros.tools` (replay, plot, open-loop
regulator replay); the recorder node is :mod:`lie_regulator_ros.nodes.recorder_node`.
See docs/bags.md and docs/architecture.md.
"""
