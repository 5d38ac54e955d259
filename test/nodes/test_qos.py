"""
The loop's QoS: an observer's reader history is what it may fall behind by.

Two nodes of one process; the publisher has the loop's reliable keep_last 10 (the plant's,
the exosystem's and the regulator's), the burst is published before any callback runs (a
starved observer).  The observer's history (:func:`observer_qos`) keeps the last
:data:`OBSERVER_DEPTH` messages of it, a reader with the loop's own depth 10 only the last
ten: the reader's depth, not the publisher's, bounds what is lost.
"""

import time

from lie_regulator_ros.nodes.process import spin_until
from lie_regulator_ros.nodes.qos import lockstep_qos
from lie_regulator_ros.nodes.qos import OBSERVER_DEPTH
from lie_regulator_ros.nodes.qos import observer_qos
from rclpy.node import Node
from std_msgs.msg import Float64

EXTRA = 500


def test_a_starved_observer_keeps_a_burst_up_to_its_depth(ros_context, executor):
    publisher_node = Node('burst', context=ros_context, start_parameter_services=False)
    observer = Node('observer', context=ros_context, start_parameter_services=False)
    deep, shallow = [], []
    observer.create_subscription(Float64, 'burst', lambda m: deep.append(m.data),
                                 observer_qos())
    observer.create_subscription(Float64, 'burst', lambda m: shallow.append(m.data),
                                 lockstep_qos())
    publisher = publisher_node.create_publisher(Float64, 'burst', lockstep_qos())
    try:
        deadline = time.monotonic() + 30.0
        while publisher.get_subscription_count() < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert publisher.get_subscription_count() == 2
        for k in range(OBSERVER_DEPTH + EXTRA):      # nothing spins: no callback runs
            publisher.publish(Float64(data=float(k)))
        executor.add_node(observer)
        assert spin_until(executor, lambda: len(deep) >= OBSERVER_DEPTH and len(shallow) >= 10,
                          timeout=60.0)
        spin_until(executor, lambda: False, timeout=0.5)     # anything still to come
    finally:
        executor.remove_node(observer)
        observer.destroy_node()
        publisher_node.destroy_node()
    last = [float(k) for k in range(OBSERVER_DEPTH + EXTRA)]
    assert deep == last[-OBSERVER_DEPTH:]
    assert shallow == last[-10:]
