"""Fixtures of the node tests: a fresh rclpy context per test on the test's own domain."""

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BACKSTEPPING = REPO / 'config' / 'paper_so3_backstepping.yaml'
KINEMATIC = REPO / 'config' / 'paper_so3_kinematic.yaml'


@pytest.fixture
def ros_context(ros_domain_id):
    """Yield an initialised rclpy Context on the test's own domain; shut down after."""
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    yield context
    rclpy.try_shutdown(context=context)


@pytest.fixture
def executor(ros_context):
    """Yield an EventsExecutor of the test context (the nodes' default); shut down after."""
    from lie_regulator_ros.nodes.process import make_executor
    ex = make_executor(ros_context, 'events')
    yield ex
    ex.shutdown(timeout_sec=1.0)
