"""Fixtures of the bag tests: a fresh rclpy context per test, bounded spinning."""

import time
from typing import Callable

import pytest


@pytest.fixture
def ros_context(ros_domain_id):
    """Yield an initialised ``rclpy.Context`` on the test's own domain; shut down after."""
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    yield context
    rclpy.try_shutdown(context=context)


@pytest.fixture
def executor(ros_context):
    """Yield a SingleThreadedExecutor of the test context; shut down after."""
    from rclpy.executors import SingleThreadedExecutor
    ex = SingleThreadedExecutor(context=ros_context)
    yield ex
    ex.shutdown(timeout_sec=1.0)


@pytest.fixture
def spin_until():
    """Return a bounded spin_once loop helper (executor, predicate, timeout) -> bool."""

    def _spin_until(ex, predicate: Callable[[], bool], timeout: float = 5.0,
                    step: float = 0.02) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            ex.spin_once(timeout_sec=step)
        return predicate()

    return _spin_until
