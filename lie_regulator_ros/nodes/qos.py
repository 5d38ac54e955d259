"""QoS profiles of the loop's topics: lockstep (reliable, nothing lost) and real time."""

from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import qos_profile_sensor_data
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy

from .timing import LOCKSTEP


def lockstep_qos() -> QoSProfile:
    """Return reliable, keep_last 10, volatile: no step is lost once matched."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def sensor_qos(timing: str) -> QoSProfile:
    """Return the measurement/reference QoS: lockstep reliable, real-time sensor data."""
    return lockstep_qos() if timing == LOCKSTEP else qos_profile_sensor_data


def command_qos(timing: str) -> QoSProfile:
    """Return the command QoS: lockstep reliable depth 10, real-time reliable depth 1."""
    if timing == LOCKSTEP:
        return lockstep_qos()
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def monitor_qos() -> QoSProfile:
    """Return the monitoring QoS (internal model, metrics, diagnostics): reliable, 10."""
    return lockstep_qos()
