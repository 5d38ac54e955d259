"""Shared pytest fixtures: every ROS process runs on loopback in a test-unique domain."""

import itertools
import os

import pytest

# Set before any rclpy import so every context created by the tests inherits it.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)

# Domain ids 1..100 are safe port ranges for Fast DDS; spread parallel runs by pid.
_DOMAIN_BASE = (os.getpid() * 37) % 100
_domain_counter = itertools.count()


def next_domain_id() -> int:
    """Return a ROS domain id not used by any earlier test of this pytest run."""
    return 1 + (_DOMAIN_BASE + next(_domain_counter)) % 100


@pytest.fixture
def ros_domain_id() -> int:
    """Test-unique ROS_DOMAIN_ID (also exported to the environment for subprocesses)."""
    domain = next_domain_id()
    old = os.environ.get('ROS_DOMAIN_ID')
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    yield domain
    if old is None:
        os.environ.pop('ROS_DOMAIN_ID', None)
    else:
        os.environ['ROS_DOMAIN_ID'] = old


@pytest.fixture
def ros_env(ros_domain_id: int) -> dict:
    """Environment for a ROS subprocess: loopback discovery and the test's own domain."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(ros_domain_id)
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env
