"""The launch file (launch/launch_ros are not installable here): parse it and check names."""

import ast

from .conftest import REPO

LAUNCH = REPO / 'launch' / 'lie_regulator.launch.py'


def console_scripts():
    """Return the executable names of CONSOLE_SCRIPTS in setup.py (not executed)."""
    tree = ast.parse((REPO / 'setup.py').read_text(), 'setup.py')
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == 'CONSOLE_SCRIPTS' for t in node.targets):
            return {entry.split('=', 1)[0].strip() for entry in ast.literal_eval(node.value)}
    raise AssertionError('setup.py defines no CONSOLE_SCRIPTS')


def _strings(tree):
    return {node.value for node in ast.walk(tree)
            if isinstance(node, ast.Constant) and isinstance(node.value, str)}


def _constants(tree):
    names = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 \
                and isinstance(node.targets[0], ast.Name):
            try:
                names[node.targets[0].id] = ast.literal_eval(node.value)
            except ValueError:
                pass
    return names


def test_launch_file_names_existing_executables_and_params_files():
    tree = ast.parse(LAUNCH.read_text(), str(LAUNCH))
    names = _constants(tree)
    assert names['PACKAGE'] == 'lie_regulator_ros'
    scripts = console_scripts()
    executables = names['EXECUTABLES']
    assert set(executables) == {'exosystem_node', 'plant_node', 'regulator_node'}
    for exe in executables:
        assert exe in scripts, exe
    assert (REPO / 'config' / names['DEFAULT_SCENARIO']).is_file()
    for text in _strings(tree):
        if text.endswith('.yaml'):
            assert (REPO / 'config' / text).is_file(), text
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in functions
    imported = {alias.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                for alias in n.names}
    assert {'Node', 'LaunchDescription', 'DeclareLaunchArgument',
            'get_package_share_directory'} <= imported
    assert 'scenario' in _strings(tree)


VEHICLE_LAUNCH = REPO / 'launch' / 'vehicle_estimator.launch.py'


def test_vehicle_estimator_launch_file():
    """Exosystem, direction sensor, regulator; plant_node only if simulate (no directions)."""
    tree = ast.parse(VEHICLE_LAUNCH.read_text(), str(VEHICLE_LAUNCH))
    names = _constants(tree)
    assert names['PACKAGE'] == 'lie_regulator_ros'
    assert names['EXECUTABLES'] == ('exosystem_node', 'direction_sensor_node',
                                    'regulator_node')
    assert names['SIMULATED'] == 'plant_node'
    scripts = console_scripts()
    for exe in names['EXECUTABLES'] + (names['SIMULATED'],):
        assert exe in scripts, exe
    assert names['DEFAULT_SCENARIO'] == 'paper_so3_vehicle.yaml'
    assert (REPO / 'config' / names['DEFAULT_SCENARIO']).is_file()
    # The override is a plant parameter of the table.
    from lie_regulator_ros.config import PARAMETERS
    assert names['PLANT_OVERRIDES'] == {'publish_directions': False}
    assert 'publish_directions' in {p.name for p in PARAMETERS['plant']}
    strings = _strings(tree)
    assert {'scenario', 'simulate', 'namespace', 'true'} <= strings
    imported = {alias.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                for alias in n.names}
    assert {'Node', 'LaunchDescription', 'DeclareLaunchArgument', 'IfCondition',
            'get_package_share_directory'} <= imported
    # plant_node is the one Node with a condition, IfCondition of the simulate argument.
    conditioned = [call for call in ast.walk(tree) if isinstance(call, ast.Call)
                   and any(k.arg == 'condition' for k in call.keywords)]
    assert len(conditioned) == 1
    call = conditioned[0]
    assert isinstance(call.func, ast.Name) and call.func.id == 'Node'
    keywords = {k.arg: k.value for k in call.keywords}
    assert ast.unparse(keywords['executable']) == 'SIMULATED'
    assert ast.unparse(keywords['condition']) == "IfCondition(LaunchConfiguration('simulate'))"
    assert ast.unparse(keywords['parameters']) == '[params_file, PLANT_OVERRIDES]'
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in functions
