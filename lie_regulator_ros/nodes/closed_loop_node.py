r"""
``closed_loop_node``: the exosystem, plant and regulator nodes in one process, one executor.

This is ROS 2 manual composition for rclpy: the three nodes of ``exosystem_node``,
``plant_node`` and ``regulator_node``, unchanged (same names, topics, parameters and
params-file sections), added to one executor in one process, in either timing.  Their
messages to each other stay in the process (Fast DDS delivers a publication to a reader of
the same participant without the loopback transport), so a control period costs one
process wake-up instead of three: at 1 kHz in real time this is the configuration that
keeps the Imu -> command latency's p99 under 1 ms on the 2-core benchmark machine
(bench/bench_ros_realtime.py, docs/nodes.md).  Other processes (a recorder, rviz, a
monitor) see the same topics as with three executables.

Run it like the others::

    closed_loop_node --ros-args --params-file config/paper_so3_backstepping.yaml \
        -p timing:=realtime -p control_period:=0.001
"""

from typing import Optional, Sequence

from rclpy.context import Context
from rclpy.node import Node

from .exosystem_node import ExosystemNode
from .plant_node import PlantNode
from .process import run_node
from .regulator_node import RegulatorNode

NODE_CLASSES = (ExosystemNode, PlantNode, RegulatorNode)


def make_nodes(context: Context) -> list[Node]:
    """
    Create the exosystem, plant and regulator nodes in `context` (in that order).

    A node that refuses its parameters raises NodeConfigError; the nodes made before it are
    destroyed first, so nothing is left in the context.
    """
    nodes: list[Node] = []
    try:
        for cls in NODE_CLASSES:
            nodes.append(cls(context=context))
    except BaseException:
        for node in reversed(nodes):
            node.destroy_node()
        raise
    return nodes


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run ``closed_loop_node`` (``--help`` for usage; exit 0 on SIGINT, 2 on a bad parameter)."""
    return run_node('closed_loop_node', 'The lie_regulator_ros loop in one process: the '
                    'exosystem, plant and regulator nodes on one executor (manual '
                    'composition), in lockstep or real time.',
                    [cls.SECTION for cls in NODE_CLASSES], make_nodes, args)


if __name__ == '__main__':
    import sys
    sys.exit(main())
