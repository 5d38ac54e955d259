"""The plant node's start delay and command timeout, without ROS (sim.plant_timing)."""

import numpy as np

from lie_regulator_ros.sim.plant_timing import CommandTimeout, StartDelay


def test_start_needs_the_endpoints_matched_for_the_whole_delay():
    gate = StartDelay(0.5)
    assert not gate.ready(True, 10.0)           # matched from 10.0
    assert not gate.ready(True, 10.4)
    assert not gate.ready(False, 10.45)         # a break restarts the delay
    assert not gate.ready(True, 10.5)
    assert not gate.ready(True, 10.9)
    assert gate.ready(True, 11.0)


def test_a_stale_command_gives_zero_until_a_fresh_one_comes():
    hold = CommandTimeout(100, 3)
    assert hold.applied(0) == (hold.command, None) and not np.any(hold.command)
    hold.receive(np.array([0.1, -0.2, 0.3]), 1000)
    command, change = hold.applied(1050)
    assert command.tolist() == [0.1, -0.2, 0.3] and change is None
    command, change = hold.applied(1101)
    assert command.tolist() == [0.0, 0.0, 0.0] and change == 'timed_out'
    assert hold.applied(1200)[1] is None and hold.timed_out_periods == 2
    hold.receive([0.0, 0.5, 0.0], 1300)
    command, change = hold.applied(1301)
    assert command.tolist() == [0.0, 0.5, 0.0] and change == 'fresh'


def test_timeout_zero_holds_the_command_forever():
    hold = CommandTimeout(0, 3)
    hold.receive([1.0, 2.0, 3.0], 0)
    assert hold.applied(10**15)[0].tolist() == [1.0, 2.0, 3.0]
    assert hold.timed_out_periods == 0
