"""Message helpers of the loop nodes: frames, topic names, Vector3 <-> arrays, callbacks."""

import inspect
from typing import Any, Callable

import numpy as np

WORLD_FRAME = 'world'
BODY_FRAME = 'base_link'


def direction_topic(prefix: str, i: int) -> str:
    """Return the relative topic name of direction i, e.g. 'measurements/direction_0'."""
    return f'{prefix}/direction_{i}'


def vector3(msg: Any) -> np.ndarray:
    """Return a geometry_msgs/Vector3 as a (3,) float array."""
    return np.array((msg.x, msg.y, msg.z))


def set_vector3(msg: Any, v: Any) -> None:
    """Write a (3,) array or 3 floats into a geometry_msgs/Vector3 (float64: no rounding)."""
    msg.x, msg.y, msg.z = float(v[0]), float(v[1]), float(v[2])


class MessageInfoCallback:
    """
    A ``(msg, info)`` subscription callback that also accepts one ``(msg, info)`` tuple.

    rclpy picks the with-message-info call form from the callback's two-parameter signature;
    the SingleThreadedExecutor then calls ``callback(msg, info)`` while rclpy 7.1's
    EventsExecutor calls ``callback((msg, info))``. Both work with this wrapper.
    """

    def __init__(self, callback: Callable[[Any, Any], None]) -> None:
        """Wrap `callback(msg, info)`."""
        self.callback = callback
        self.__signature__ = inspect.signature(lambda msg, info: None)

    def __call__(self, *args: Any) -> None:
        """Call the wrapped callback with (msg, info)."""
        if len(args) == 1:
            args = tuple(args[0])
        self.callback(*args)
