"""
Compiled kernels are cached on disk, also when the package is installed read-only.

A read-only copy of the package (a bind mount remounted read-only, as a colcon install in a
system prefix is) is imported by two fresh interpreters with their own XDG_CACHE_HOME: the
first compiles the regulator's kernels and numba writes them to the per-user cache folder,
the second loads them from there (numba's dispatcher statistics: cache hits, no misses).
Nothing is written into the read-only tree.  Judged by the cache statistics, never by time.
"""

import json
import os
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROBE = '''
import json, sys
from lie_regulator_ros.config import load_scenario
from lie_regulator_ros.control import kernels
from lie_regulator_ros.control.regulator import SampledRegulator
import lie_regulator_ros
reg = SampledRegulator(load_scenario(sys.argv[1]).regulator)
reg.warm_up(0.01)
stats = kernels.node_step.stats
print(json.dumps({"package": lie_regulator_ros.__file__, "hits": sum(stats.cache_hits.values()),
                  "misses": sum(stats.cache_misses.values()), "cache": stats.cache_path}))
'''


@pytest.fixture
def read_only_package(tmp_path):
    """Yield a read-only mount of a copy of the package (skip where mounting is refused)."""
    src, mnt = tmp_path / 'src', tmp_path / 'ro'
    shutil.copytree(ROOT / 'lie_regulator_ros', src / 'lie_regulator_ros',
                    ignore=shutil.ignore_patterns('__pycache__', '*.so'))
    mnt.mkdir()
    if subprocess.run(['mount', '--bind', str(src), str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip('bind mounts are not permitted here')
    try:
        subprocess.run(['mount', '-o', 'remount,ro,bind', str(mnt)], check=True,
                       capture_output=True)
        yield mnt
    finally:
        subprocess.run(['umount', str(mnt)], check=True)


@pytest.mark.slow
def test_read_only_install_caches_in_the_user_folder(read_only_package, tmp_path):
    """First process compiles into XDG_CACHE_HOME/numba, the second loads from there."""
    cache_home = tmp_path / 'cache'
    env = dict(os.environ, PYTHONPATH=str(read_only_package), XDG_CACHE_HOME=str(cache_home))
    env.pop('NUMBA_CACHE_DIR', None)
    env.pop('NUMBA_DISABLE_JIT', None)
    config = str(ROOT / 'config' / 'paper_so3_backstepping.yaml')
    runs = []
    for _ in range(2):
        out = subprocess.run([sys.executable, '-c', PROBE, config], env=env, cwd=tmp_path,
                             capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, out.stderr[-3000:]
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    first, second = runs
    assert Path(first['package']).is_relative_to(read_only_package)
    assert Path(first['cache']).is_relative_to(cache_home / 'numba'), first
    assert first['misses'] >= 1 and first['hits'] == 0, first
    assert second['hits'] >= 1 and second['misses'] == 0, second
    assert not list(read_only_package.rglob('*.nb[ic]'))
