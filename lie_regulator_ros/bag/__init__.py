"""
MCAP recording and replay, compatible with rosbag2 Jazzy bags.

ROS-free modules (pure Python + ``mcap``): :mod:`.msgdefs` (complete ``.msg`` definitions),
:mod:`.qos` (QoS profiles in rosbag2's form), :mod:`.metadata` (``metadata.yaml``),
:mod:`.writer` (:class:`~.writer.BagWriter`), :mod:`.reader` (:class:`~.reader.BagReader`,
:func:`~.reader.read_messages`), :mod:`.info` (:func:`~.info.bag_info`), :mod:`.recover`
(:func:`~.recover.recover_bag`). ROS modules (import rclpy when used): :mod:`.replay`
(:class:`~.replay.BagPlayer`, :func:`~.replay.replay`), :mod:`.cli` (the ``lie-regulator``
subcommands ``bag-info``, ``replay`` and ``bag-recover``). The recorder node is
:mod:`lie_regulator_ros.nodes.recorder_node`.
"""
