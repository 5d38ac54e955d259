"""Build the package with colcon (as on a ROS 2 Jazzy install) and check the install tree."""

import ast
import os
from pathlib import Path
import shutil
import subprocess
import sys
import sysconfig

import pytest

PACKAGE = 'lie_regulator_ros'
REPO = Path(__file__).resolve().parents[1]
# Not copied into the build workspace: outputs, caches and the venv.
# Compiled leftovers (*.so, *.pyd) too: the install must not depend on them.
IGNORED = ('.git', '.venv', 'build', 'install', 'log', 'runs', '__pycache__',
           '.pytest_cache', '.hypothesis', '*.egg-info', '*.so', '*.pyd')


def console_scripts():
    """Return {name: 'module:function'} from CONSOLE_SCRIPTS in setup.py (not executed)."""
    tree = ast.parse((REPO / 'setup.py').read_text(), 'setup.py')
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == 'CONSOLE_SCRIPTS' for t in node.targets):
            entries = ast.literal_eval(node.value)
            return dict(tuple(part.strip() for part in e.split('=', 1)) for e in entries)
    raise AssertionError('setup.py defines no CONSOLE_SCRIPTS list')


def _colcon():
    colcon = Path(sys.executable).parent / 'colcon'
    if not colcon.exists():
        found = shutil.which('colcon')
        if found is None:
            pytest.fail('colcon not found next to %s nor on PATH' % sys.executable)
        colcon = Path(found)
    return str(colcon)


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    """Copy the source tree to a temporary workspace, colcon build it, return install/."""
    ws = tmp_path_factory.mktemp('colcon_ws')
    src = ws / 'src' / PACKAGE
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(*IGNORED))
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('COLCON_HOME', None)
    env['COLCON_HOME'] = str(ws / 'colcon_home')  # no user defaults / mixins
    # --merge-install: one prefix (install/share, install/lib), as the checks below expect.
    cmd = [_colcon(), '--log-base', str(ws / 'log'), 'build', '--merge-install',
           '--base-paths', str(ws / 'src'),
           '--build-base', str(ws / 'build'),
           '--install-base', str(ws / 'install'),
           '--event-handlers', 'console_direct-', 'console_cohesion+']
    proc = subprocess.run(cmd, cwd=ws, env=env, stdin=subprocess.DEVNULL,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, 'colcon build failed:\n%s\n%s' % (proc.stdout, proc.stderr)
    return ws / 'install'


def _site_packages(install):
    rel = sysconfig.get_path('purelib', vars={'base': '.', 'platbase': '.'})
    return install / Path(rel).relative_to('.')


def _ros_env(install, domain_id):
    """Environment as after `source install/setup.bash`, loopback-only, own domain."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        [str(_site_packages(install))] + [p for p in [env.get('PYTHONPATH')] if p])
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(
        [str(install)] + [p for p in [env.get('AMENT_PREFIX_PATH')] if p])
    env['PATH'] = os.pathsep.join([str(install / 'bin'), env.get('PATH', '')])
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env.pop('ROS_STATIC_PEERS', None)
    env['PYTHONUNBUFFERED'] = '1'
    return env


def test_ament_index_and_package_xml(colcon_install):
    marker = colcon_install / 'share/ament_index/resource_index/packages' / PACKAGE
    assert marker.is_file()
    assert (colcon_install / 'share' / PACKAGE / 'package.xml').is_file()


@pytest.mark.parametrize('pattern', ['config/*.yaml', 'launch/*.py'])
def test_data_files_installed(colcon_install, pattern):
    sources = sorted(REPO.glob(pattern))
    if not sources:
        pytest.skip('no %s in the source tree yet' % pattern)
    for source in sources:
        rel = source.relative_to(REPO)
        assert (colcon_install / 'share' / PACKAGE / rel).is_file(), str(rel)


def test_all_modules_installed(colcon_install):
    """Every module of the source package is installed (no directory lacks __init__.py)."""
    site = _site_packages(colcon_install)
    missing = [str(p.relative_to(REPO)) for p in sorted((REPO / PACKAGE).rglob('*.py'))
               if '__pycache__' not in p.parts
               and not (site / p.relative_to(REPO)).is_file()]
    assert not missing, 'not installed by colcon (missing __init__.py?): %s' % missing


def test_python_package_installed(colcon_install, ros_domain_id):
    """The install's copy of the package is the one imported after sourcing setup.bash."""
    env = _ros_env(colcon_install, ros_domain_id)
    out = subprocess.run(
        [sys.executable, '-c', 'import %s as m; print(m.__file__)' % PACKAGE],
        env=env, cwd=colcon_install, stdin=subprocess.DEVNULL,
        capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    imported = Path(out.stdout.strip().splitlines()[-1]).resolve()
    assert imported.is_relative_to(_site_packages(colcon_install).resolve()), imported


def test_setup_bash_sets_pythonpath(colcon_install):
    """`source install/setup.bash` puts the install's site-packages on PYTHONPATH."""
    setup_bash = colcon_install / 'setup.bash'
    assert setup_bash.is_file()
    env = {k: v for k, v in os.environ.items() if k not in ('PYTHONPATH', 'AMENT_PREFIX_PATH')}
    out = subprocess.run(
        ['bash', '-c', 'source "$1" && printf "%s\\n" "$PYTHONPATH"', 'bash', str(setup_bash)],
        env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    paths = [Path(p).resolve() for p in out.stdout.strip().split(os.pathsep) if p]
    assert _site_packages(colcon_install).resolve() in paths, out.stdout


@pytest.mark.parametrize('name', sorted(console_scripts()))
def test_executable_installed_and_starts(colcon_install, ros_domain_id, name):
    exe = colcon_install / 'lib' / PACKAGE / name
    assert exe.is_file(), 'missing %s' % exe
    assert os.access(exe, os.X_OK), '%s is not executable' % exe
    out = subprocess.run(
        [str(exe), '--help'], env=_ros_env(colcon_install, ros_domain_id),
        cwd=colcon_install, stdin=subprocess.DEVNULL, capture_output=True, text=True,
        timeout=120)
    assert out.returncode == 0, '%s --help exited %d:\n%s\n%s' % (
        name, out.returncode, out.stdout, out.stderr)
    assert 'usage' in (out.stdout + out.stderr).lower(), out.stdout + out.stderr


def test_entry_points_match_setup_py(colcon_install):
    """The installed egg-info lists exactly the console scripts of setup.py."""
    found = list(_site_packages(colcon_install).glob(PACKAGE + '-*-info/entry_points.txt'))
    assert len(found) == 1, found
    text = found[0].read_text()
    section = text.split('[console_scripts]', 1)[1].split('\n[', 1)[0]
    installed = dict(
        tuple(part.strip() for part in line.split('=', 1))
        for line in section.splitlines() if line.strip())
    assert installed == console_scripts()
