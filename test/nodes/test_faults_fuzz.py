"""
Fuzz the regulator node's message handling (hypothesis), in-process, callbacks called directly.

Each example starts the node afresh (``reset_state``) and feeds it a random sequence of
direction, Imu and deadline / timer events: valid samples of a few steps in random order
mixed with NaN, +-Inf, 1e308, zero and tiny vectors, random stamps (on and off the step
grid, far past and future) and random frames.  The command publisher is wrapped to capture
what would go out.  Invariants: no callback raises (nor fails internally:
``callback_errors == 0``), and every command published is finite and within the per-axis
limit.
"""

import math

from geometry_msgs.msg import Vector3Stamped
from hypothesis import given, HealthCheck, settings
from hypothesis import strategies as st
import numpy as np
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu

from lie_regulator_ros.nodes.messages import vector3
from lie_regulator_ros.nodes.regulator_node import RegulatorNode
from lie_regulator_ros.nodes.timing import ns_to_stamp

from .conftest import BACKSTEPPING, KINEMATIC, REPO


NASTY = [0.0, -0.0, 1e308, -1e308, math.inf, -math.inf, math.nan, 1e-300, 5e-324, 1.0, 2.0]
FRAMES = st.one_of(st.just('base_link'), st.sampled_from(['', 'world', 'camera', 'BASE_LINK']),
                   st.text(max_size=4))
FLOAT = st.one_of(st.sampled_from(NASTY), st.floats(allow_nan=True, allow_infinity=True))
NASTY_VEC = st.tuples(FLOAT, FLOAT, FLOAT)

VEHICLE = REPO / 'config' / 'paper_so3_vehicle.yaml'
#: An estimator's orientation: unit quaternions (valid), nasty 4-tuples, or none (REP 145).
QUATERNION = st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1),
                       st.floats(-1, 1)).filter(
    lambda q: math.sqrt(sum(c * c for c in q)) > 0.1).map(
    lambda q: tuple(c / math.sqrt(sum(v * v for v in q)) for c in q))
ORIENTATION = st.one_of(st.tuples(QUATERNION, st.just(1e-6)),
                        st.tuples(QUATERNION, st.just(1e-6)),
                        st.tuples(st.tuples(FLOAT, FLOAT, FLOAT, FLOAT), st.just(1e-6)),
                        st.tuples(QUATERNION.map(lambda q: tuple(2.0 * c for c in q)),
                                  st.just(1e-6)),
                        st.tuples(QUATERNION, st.just(-1.0)))


def _unit(v):
    n = math.sqrt(sum(c * c for c in v))
    return tuple(c / n for c in v)


UNIT = st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
    lambda v: math.sqrt(sum(c * c for c in v)) > 0.1).map(_unit)
RATE = st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-20, 20))
RANDOM_STAMP = st.tuples(st.integers(0, 2**31 - 1), st.integers(0, 10**9 - 1))
KINDS = st.sampled_from(['dir0', 'dir1', 'imu'])


def _valid_set(step: int, order: list, y0: tuple, y1: tuple, rate: tuple) -> list:
    vectors = {'dir0': y0, 'dir1': y1, 'imu': rate}
    return [(kind, vectors[kind], step, 'base_link') for kind in order]


def _events(step_range: int, tick: str) -> st.SearchStrategy:
    """
    Return a strategy of event lists: (kind, vector, stamp spec, frame) or (tick,).

    Mixed: complete valid sets of a step in random order, single valid samples, nasty
    samples (any float, any stamp, any frame), and ticks (lockstep deadline or timer).
    """
    valid = st.tuples(KINDS, st.one_of(UNIT, RATE), st.integers(0, step_range),
                      st.just('base_link')).map(lambda e: [e])
    nasty = st.tuples(KINDS, NASTY_VEC, st.one_of(st.integers(-3, step_range + 3),
                                                  RANDOM_STAMP), FRAMES).map(lambda e: [e])
    bad_value = st.tuples(KINDS, NASTY_VEC, st.integers(0, step_range),
                          st.just('base_link')).map(lambda e: [e])
    full = st.builds(_valid_set, st.integers(0, step_range),
                     st.permutations(['dir0', 'dir1', 'imu']), UNIT, UNIT, RATE)
    spoilt = st.builds(_valid_set, st.integers(0, step_range),
                       st.permutations(['dir0', 'dir1', 'imu']), st.one_of(UNIT, NASTY_VEC),
                       st.one_of(UNIT, NASTY_VEC), st.one_of(RATE, NASTY_VEC))
    one = st.one_of(full, full, spoilt, valid, nasty, bad_value, st.just([(tick,)]))
    return st.lists(one, min_size=1, max_size=16).map(lambda xs: [e for x in xs for e in x])


def _message(kind, vector, frame, stamp, orientation=None):
    msg = Imu() if kind == 'imu' else Vector3Stamped()
    target = msg.angular_velocity if kind == 'imu' else msg.vector
    target.x, target.y, target.z = (float(c) for c in vector)
    msg.header.frame_id = frame
    msg.header.stamp = stamp
    if kind == 'imu' and orientation is not None:
        q, cov0 = orientation
        o = msg.orientation
        o.x, o.y, o.z, o.w = (float(c) for c in q)
        msg.orientation_covariance[0] = cov0
    return msg


def _feed(node, event, stamp_of, orientation=None):
    if len(event) == 1:
        (node.on_deadline if event[0] == 'deadline' else node.on_timer)()
        return
    kind, vector, when, frame = event
    msg = _message(kind, vector, frame, stamp_of(when), orientation)
    if kind == 'imu':
        node.on_imu(msg)
    else:
        node.on_direction(int(kind[-1]), msg)


def _fuzz_settings(examples: int):
    """Return the fuzz tests' hypothesis settings: derandomized, no database, no deadline."""
    return settings(max_examples=examples, deadline=None, database=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow, HealthCheck.filter_too_much])


def _lockstep_stamps(node):
    """Return when -> stamp: a step index (< 0: off the grid) or a random (sec, nanosec)."""
    def stamp_of(when):
        if isinstance(when, tuple):
            return type(node.steps.stamp(0))(sec=when[0], nanosec=when[1])
        return node.steps.stamp(max(when, 0)) if when >= 0 else ns_to_stamp(
            node.steps.ns(0) + when * 1234567)
    return stamp_of


def _capture(node):
    published = []
    # The node publishes serialised messages: keep them as message objects.
    node._pub_cmd.publish = lambda data: published.append(
        deserialize_message(data, node._pub_cmd.msg_type))
    return published


def _check(node, published, limit, field):
    assert node.callback_errors == 0, node.last_error
    for msg in published:
        c = vector3(getattr(getattr(msg, field[0]), field[1]))
        assert np.all(np.isfinite(c)), c
        assert np.all(np.abs(c) <= limit), (c, limit)


def test_fuzz_lockstep_message_handling(ros_context):
    limit = np.array([0.7, 0.5, 0.3])
    node = RegulatorNode(context=ros_context,
                         cli_args=['--ros-args', '--params-file', str(BACKSTEPPING)],
                         parameter_overrides=[Parameter('torque_limit', value=limit.tolist())])
    published = _capture(node)
    examples = []
    stats = {'commands': 0, 'holds': 0, 'steps': 0, 'saturated': 0}

    stamp_of = _lockstep_stamps(node)

    @_fuzz_settings(1000)
    @given(events=_events(6, 'deadline'))
    def run(events):
        node.reset_state()
        published.clear()
        steps0, holds0 = node.steps_done, node.holds
        for event in events:
            _feed(node, event, stamp_of)
        _check(node, published, limit, ('wrench', 'torque'))
        examples.append(len(events))
        stats['commands'] += len(published)
        stats['steps'] += node.steps_done - steps0
        stats['holds'] += node.holds - holds0

    try:
        run()
    finally:
        node.destroy_node()
    print(f'lockstep fuzz: {len(examples)} examples, {sum(examples)} events, '
          f'{stats["steps"]} steps ({stats["holds"]} safe holds, {node.saturated} saturated), '
          f'{stats["commands"]} commands checked; rejected by reason {node.gate.counts}')
    assert len(examples) >= 1000
    assert stats['steps'] > stats['holds'] > 0      # both paths were exercised
    assert node.saturated > 0


def test_fuzz_realtime_message_handling(ros_context):
    limit = np.array([1.5, 1.0, 2.0])
    node = RegulatorNode(context=ros_context,
                         cli_args=['--ros-args', '--params-file', str(KINEMATIC)],
                         parameter_overrides=[Parameter('timing', value='realtime'),
                                              Parameter('rate_limit', value=limit.tolist())])
    node.destroy_timer(node._timer)             # ticks are driven by the test
    published = _capture(node)
    examples = []
    stats = {'steps': 0, 'holds': 0}

    def stamp_of(when):
        if isinstance(when, tuple):
            return type(node.steps.stamp(0))(sec=when[0], nanosec=when[1])
        now = node.get_clock().now().nanoseconds
        return ns_to_stamp(now + (when - 3) * 10_000_000)

    @_fuzz_settings(300)
    @given(events=_events(6, 'timer'))
    def run(events):
        node.reset_state()
        published.clear()
        steps0, holds0 = node.steps_done, node.holds
        for event in events:
            _feed(node, event, stamp_of)
        _check(node, published, limit, ('twist', 'angular'))
        examples.append(len(events))
        stats['steps'] += node.steps_done - steps0
        stats['holds'] += node.holds - holds0

    try:
        run()
    finally:
        node.destroy_node()
    print(f'realtime fuzz: {len(examples)} examples, {sum(examples)} events, '
          f'{stats["steps"]} steps ({stats["holds"]} safe holds); rejected by reason '
          f'{node.gate.counts}')
    assert len(examples) >= 300
    # Both paths were exercised.  Their ratio is not asserted: the stamps are relative to
    # the wall clock, so a loaded machine turns more inputs stale (holds).
    assert stats['steps'] > 0 and stats['holds'] > 0


def test_fuzz_vehicle_estimator_message_handling(ros_context):
    """The vehicle file (estimator attitude from the Imu, d_hat): garbage estimates too."""
    limit = np.array([0.7, 0.5, 0.3])
    node = RegulatorNode(context=ros_context,
                         cli_args=['--ros-args', '--params-file', str(VEHICLE)],
                         parameter_overrides=[Parameter('torque_limit', value=limit.tolist())])
    assert node.estimator
    published = _capture(node)
    examples = []
    stats = {'steps': 0, 'holds': 0}

    stamp_of = _lockstep_stamps(node)

    @_fuzz_settings(500)
    @given(events=_events(6, 'deadline'),
           orientations=st.lists(ORIENTATION, min_size=16, max_size=16))
    def run(events, orientations):
        node.reset_state()
        published.clear()
        steps0, holds0 = node.steps_done, node.holds
        for j, event in enumerate(events):
            _feed(node, event, stamp_of, orientations[j % 16])
        _check(node, published, limit, ('wrench', 'torque'))
        assert np.all(np.isfinite(node.state.disturbance))
        examples.append(len(events))
        stats['steps'] += node.steps_done - steps0
        stats['holds'] += node.holds - holds0

    try:
        run()
    finally:
        node.destroy_node()
    counts = node.gate.counts
    print(f'vehicle fuzz: {len(examples)} examples, {sum(examples)} events, '
          f'{stats["steps"]} steps ({stats["holds"]} safe holds); rejected by reason {counts}')
    assert len(examples) >= 500
    assert stats['steps'] > stats['holds'] > 0
    assert counts['no_orientation'] > 0 and counts['bad_norm'] > 0 and counts['nonfinite'] > 0
