"""QoS profiles of the loop's topics: lockstep (reliable, nothing lost) and real time."""

from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import qos_profile_sensor_data
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy

from .timing import LOCKSTEP


#: History depth of the loop's reliable publishers (lockstep topics, monitoring topics).
#: A reader in another process gets the samples through its transport's queue (the shared-
#: memory port holds 512 by default); what overflows while the reader is stalled comes back
#: only by retransmission from the publisher's history, so this depth is the number of
#: messages per topic a stalled reader may fall behind without losing one.  The loop itself
#: needs one: only one message per topic is ever in flight.
LOOP_DEPTH = 1000


def reliable_qos(depth: int) -> QoSProfile:
    """Return reliable, keep_last `depth`, volatile: the shape of every reliable profile here."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def lockstep_qos() -> QoSProfile:
    """Return reliable, keep_last :data:`LOOP_DEPTH`, volatile: nothing lost once matched."""
    return reliable_qos(LOOP_DEPTH)


def sensor_qos(timing: str) -> QoSProfile:
    """Return the measurement/reference QoS: lockstep reliable, real-time sensor data."""
    return lockstep_qos() if timing == LOCKSTEP else qos_profile_sensor_data


def command_qos(timing: str) -> QoSProfile:
    """Return the command QoS: lockstep as :func:`lockstep_qos`, real-time reliable depth 1."""
    if timing == LOCKSTEP:
        return lockstep_qos()
    return reliable_qos(1)


#: Reader history depth of an observer of the loop (LoopMonitor): how many messages per topic
#: it may fall behind without losing one.  A reliable sample is acknowledged once it is in
#: the reader's history, so for a reader whose callbacks starve while its DDS threads run
#: (a Python observer) that history, whatever the publishers' depth, is the bound: starved
#: under two busy loops, a monitor with depth 10 lost 400-700 of a 10 001-step run
#: (test_multiprocess), and none with a deep history (test_qos: a burst published before
#: any callback runs).  5000 is Fast DDS's default reader ``max_samples``, which caps a
#: deeper keep_last: a reader of depth 20 000 refused what came after its first 5000.
OBSERVER_DEPTH = 5000


def observer_qos() -> QoSProfile:
    """Return an observer's QoS: reliable, keep_last :data:`OBSERVER_DEPTH`, volatile."""
    return reliable_qos(OBSERVER_DEPTH)


def monitor_qos() -> QoSProfile:
    """Return the monitoring QoS (internal model, metrics, diagnostics): :func:`lockstep_qos`."""
    return lockstep_qos()
