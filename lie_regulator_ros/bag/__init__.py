"""
MCAP recording and replay, compatible with rosbag2 Jazzy bags.

ROS-free modules (pure Python + ``mcap``): :mod:`.msgdefs` (complete ``.msg`` definitions),
:mod:`.qos` (QoS profiles in rosbag2's form), :mod:`.metadata` (``metadata.yaml``),
:mod:`.writer` (:class:`~.writer.BagWriter`), :mod:`.reader` (:class:`~.reader.BagReader`,
:func:`~.reader.read_messages`), :mod:`.info` (:func:`~.info.bag_info`), :mod:`.recover`
(:func:`~.recover.recover_bag`). ROS modules (import rclpy when used): :mod:`.replay`
(:class:`~.replay.BagPlayer`, :func:`~.replay.replay`), :mod:`.loopbag` (the scenario a
bag of the loop stores, its topics), :mod:`.plot` (the paper's figures from a bag),
:mod:`.open_loop` (feed a bag's measurements to a fresh regulator), :mod:`.cli` (the
``lie-regulator`` subcommands ``bag-info``, ``replay``, ``bag-recover``, ``plot`` and
``replay-regulator``). The recorder node is :mod:`lie_regulator_ros.nodes.recorder_node`.
See docs/bags.md.
"""
