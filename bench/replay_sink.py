"""
The replay benchmark's subscriber in its own process (bench/bench_replay.py starts it).

``replay_sink.py BAG``: one raw subscription (reliable, keep_all) per topic of the bag but
/clock, on an EventsExecutor, counting what arrives.  It prints ``ready`` once its
subscriptions exist, then reads commands on stdin: ``expect N`` waits until N messages
arrived since the last report (at most 10 s, or 1 s without a new one), prints ``received
M`` and counts anew; ``quit`` exits.  ROS runs on ``$ROS_DOMAIN_ID`` with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
"""

import os
import sys
import threading
import time

QUIET_S = 1.0


def main(argv: list) -> int:
    """Run the sink for the bag argv[0] until 'quit' on stdin."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    from lie_regulator_ros.bag.recording import configure_fastdds_reader_limits
    configure_fastdds_reader_limits()         # a keep_all history may hold a whole run
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from lie_regulator_ros.bag.reader import BagReader
    from lie_regulator_ros.bag.rostypes import import_message_type
    from lie_regulator_ros.nodes.process import make_executor
    from lie_regulator_ros.tools.replay import CLOCK_TOPIC

    topics = BagReader(argv[0]).topics
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_replay_sink', context=context)
    executor = make_executor(context, 'events')
    executor.add_node(node)
    received = [0]
    lock = threading.Lock()

    def count(_data: bytes) -> None:
        with lock:
            received[0] += 1

    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    for name, info in sorted(topics.items()):
        if name != CLOCK_TOPIC:
            node.create_subscription(import_message_type(info.type), name, count, qos,
                                     raw=True)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.01)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    print('ready', flush=True)
    try:
        for line in sys.stdin:
            words = line.split()
            if words[:1] == ['expect']:
                expected = int(words[1])
                # Until all came, or nothing new for QUIET_S (the rest is lost), <= 10 s.
                deadline = time.monotonic() + 10.0
                last, last_change = received[0], time.monotonic()
                while received[0] < expected and time.monotonic() < deadline:
                    time.sleep(0.005)
                    if received[0] != last:
                        last, last_change = received[0], time.monotonic()
                    elif time.monotonic() - last_change > QUIET_S:
                        break
                with lock:
                    got, received[0] = received[0], 0
                print(f'received {got}', flush=True)
            elif words[:1] == ['quit']:
                break
    finally:
        stop.set()
        thread.join(timeout=2.0)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
