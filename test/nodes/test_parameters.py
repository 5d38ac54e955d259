"""
Node parameters: declared from config.PARAMETERS with descriptors, validated at start.

A bad parameter makes the constructor raise NodeConfigError naming 'section.name' and the
allowed values, and makes the executable exit with code 2 and that message (no traceback).
"""

import subprocess
import sys

from lie_regulator_ros import config
from lie_regulator_ros.nodes.exosystem_node import ExosystemNode
from lie_regulator_ros.nodes.parameters import NodeConfigError
from lie_regulator_ros.nodes.plant_node import PlantNode
from lie_regulator_ros.nodes.regulator_node import RegulatorNode
import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter

from .conftest import BACKSTEPPING, REPO

BAD = [
    (ExosystemNode, 'harmonic_amplitudes', [1.0], r'exosystem\.harmonic_amplitudes: .*9'),
    (ExosystemNode, 'group', 'SE2', r'exosystem\.group: .*SO3'),
    (PlantNode, 'integrator_substeps', 0, r'plant\.integrator_substeps: must be >= 1'),
    (PlantNode, 'model', 'boat', r'plant\.model: must be one of auto, rigid_body, kinematic'),
    (RegulatorNode, 'k_p', -1.0, r'regulator\.k_p: must be > 0 and <= 1e\+06, got -1\.0'),
    (RegulatorNode, 'mode', 'general', r'regulator\.mode: .*backstepping.*kinematic'),
    (RegulatorNode, 'timing', 'fast', r'regulator\.timing: must be one of lockstep, realtime'),
    (RegulatorNode, 'reference_directions', [1.0, 0.0, 0.0],
     r'reference_directions: Assumption 1 fails'),
]


@pytest.mark.parametrize('cls, name, value, match', BAD,
                         ids=[f'{c.SECTION}.{n}' for c, n, _, _ in BAD])
def test_constructor_refuses_a_bad_parameter(ros_context, cls, name, value, match):
    with pytest.raises(NodeConfigError, match=match):
        cls(context=ros_context, parameter_overrides=[Parameter(name, value=value)])
    assert ros_context.ok()


BAD_EXE = [('exosystem_node', 'harmonic_frequencies:=[-1.0]',
            'exosystem.harmonic_frequencies[0]: must be > 0'),
           ('plant_node', 'watchdog_period:=0.0', 'plant.watchdog_period: must be >= 0.01'),
           ('regulator_node', 'diagnostics_period:=0.0',
            'regulator.diagnostics_period: must be > 0 and <= 3600, got 0.0'),
           # The composed process: the node made last refuses, after two were made.
           ('closed_loop_node', 'diagnostics_period:=0.0',
            'regulator.diagnostics_period: must be > 0 and <= 3600, got 0.0')]


def test_executables_exit_2_naming_the_parameter(ros_env):
    # (-p gives '/**' values: a node section of the params file would take precedence.)
    procs = [(exe, expected, subprocess.Popen(
        [sys.executable, '-m', f'lie_regulator_ros.nodes.{exe}', '--ros-args', '--params-file',
         str(BACKSTEPPING), '-p', param], env=ros_env, cwd=REPO, stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        for exe, param, expected in BAD_EXE]
    for exe, expected, proc in procs:
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 2, (exe, out, err)
        assert f'{exe}: error: {expected}' in err, err
        assert 'Traceback' not in err, err


@pytest.mark.parametrize('exe', ['exosystem_node', 'plant_node', 'regulator_node',
                                 'closed_loop_node'])
def test_help_does_not_start_ros(exe):
    out = subprocess.run([sys.executable, '-m', f'lie_regulator_ros.nodes.{exe}', '--help'],
                         capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith('usage: ' + exe)
    assert 'k_p' in out.stdout or 'harmonic_amplitudes' in out.stdout or 'inertia' in out.stdout
    assert '[INFO]' not in out.stdout + out.stderr


def test_every_table_parameter_is_declared_with_a_descriptor(ros_context):
    node = RegulatorNode(context=ros_context,
                         cli_args=['--ros-args', '--params-file', str(BACKSTEPPING)])
    try:
        for item in config.node_parameters('regulator'):
            desc = node.describe_parameter(item.name)
            assert item.description in desc.description, item.name
            assert item.range_text() in desc.description
        k_p = node.describe_parameter('k_p')
        # run time: the range in the constraints text only (the callback checks it)
        assert not k_p.read_only and not k_p.floating_point_range
        assert k_p.additional_constraints == '> 0 and <= 1e+06'
        start = node.describe_parameter('start_time')      # read-only: a range too
        assert start.read_only and start.floating_point_range[0].to_value == 1e9
        mode = node.describe_parameter('mode')
        assert mode.read_only and 'backstepping, kinematic, general' in mode.description
        assert list(node.get_parameter('inertia').value) == [2.0, 1.5, 1.0]
        # Lockstep nodes take time from the stamps; use_sim_time is not forced (cost).
        assert node.get_parameter('use_sim_time').value is False
    finally:
        node.destroy_node()


def test_integer_for_a_double_is_accepted_as_in_the_simulator(ros_context):
    node = RegulatorNode(context=ros_context, parameter_overrides=[Parameter('k_p', value=3)])
    try:
        assert node.values['k_p'] == 3.0
        param = node.get_parameter('k_p')
        assert param.type_ == Parameter.Type.DOUBLE and param.value == 3.0
        assert node.describe_parameter('k_p').type == ParameterType.PARAMETER_DOUBLE
    finally:
        node.destroy_node()


def test_runtime_gain_changes_are_validated(ros_context):
    node = RegulatorNode(context=ros_context)
    try:
        bad = node.set_parameters([Parameter('k_p', value=-2.0)])[0]
        assert not bad.successful and 'k_p' in bad.reason
        bad = node.set_parameters([Parameter('k_i', value='high')])[0]
        assert not bad.successful and 'regulator.k_i: expected a number' in bad.reason
        frozen = node.set_parameters([Parameter('mode', value='kinematic')])[0]
        assert not frozen.successful and 'read-only' in frozen.reason
        ok = node.set_parameters([Parameter('k_p', value=4.0)])[0]
        assert ok.successful, ok.reason
        assert node.regulator.config.gains.k_p == 4.0
    finally:
        node.destroy_node()


def test_plant_refuses_another_group(ros_context):
    with pytest.raises(NodeConfigError, match=r"plant\.group: .*SO3 only, got 'SE2'"):
        PlantNode(context=ros_context, cli_args=[
            '--ros-args', '--params-file', str(REPO / 'config' / 'se2_two_robots.yaml')])
