"""
Robustness campaigns: the file's validation, reproducibility, Dask, resuming, the CLI.

The campaign's promise is that its table depends on the campaign file only: not on the
chunk size, not on the process or cluster that ran a chunk, not on a crash in between.
Each test compares whole tables bit for bit (float columns as bytes: NaN == NaN).
"""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy.spatial.transform import Rotation
import yaml

from lie_regulator_ros import cli
from lie_regulator_ros.config import load_scenario, scenario_with
from lie_regulator_ros.sim import campaign as C
from lie_regulator_ros.sim.closed_loop import simulate

CONFIG = Path(__file__).resolve().parents[2] / 'config'
SCENARIO = CONFIG / 'paper_so3_backstepping.yaml'
VEHICLE = CONFIG / 'paper_so3_vehicle.yaml'

#: A small campaign: 2 random inertia draws x 2 gains = 4 points x 5 attitudes, 4 s.
SMALL = {
    'scenario': str(SCENARIO), 'mode': 'sampled', 'duration': 4.0, 'attitudes': 5,
    'random_points': 2, 'seed': 7, 'chunk': 2,
    'metrics': {'threshold': 0.5, 'window': 1.0, 'record_period': 0.1},
    'parameters': {'plant.inertia[0]': {'scale': True, 'uniform': [0.9, 1.1]},
                   'regulator.k_i': {'grid': [0.2, 0.4]}},
}


def write(tmp_path: Path, data: dict, name: str = 'camp.yaml') -> Path:
    """Write a campaign file (YAML) and return its path."""
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def with_(base: dict, **changes) -> dict:
    """Return a copy of a campaign dict with top-level keys changed (None removes one)."""
    out = json.loads(json.dumps(base))
    for k, v in changes.items():
        if v is None:
            out.pop(k, None)
        else:
            out[k] = v
    return out


def columns_bytes(path: Path) -> dict[str, bytes]:
    """Return {column: its values' bytes} of a Parquet table (bit-for-bit comparison)."""
    table = pq.read_table(path)
    return {c: table[c].to_numpy(zero_copy_only=False).tobytes() for c in table.column_names}


@pytest.fixture(scope='module')
def small(tmp_path_factory) -> tuple[C.Campaign, Path]:
    """Run the small campaign once in process (chunk 2): the reference table."""
    tmp = tmp_path_factory.mktemp('reference')
    camp = C.load_campaign(write(tmp, SMALL))
    out = tmp / 'out'
    stats = C.run_campaign(camp, out)
    assert stats.tasks_run == 4 * 3 and stats.trajectories_run == 20
    return camp, out / 'trajectories.parquet'


# --------------------------------------------------------------------------- the file
def test_shipped_example_is_the_issue_campaign():
    camp = C.load_campaign(CONFIG / 'campaign_inertia_gains.yaml')
    assert camp.scenario.name == 'paper_so3_backstepping' and camp.mode == 'sampled'
    assert camp.attitudes == 200 and len(camp.points) == 50
    assert camp.columns == ['plant.inertia[0]/nominal', 'plant.inertia[1]/nominal',
                            'plant.inertia[2]/nominal', 'regulator.k_i']
    values = np.array([[p.values[c] for c in camp.columns] for p in camp.points])
    assert np.all((values[:, :3] >= 0.7) & (values[:, :3] <= 1.3))
    assert sorted(set(values[:, 3])) == [0.1, 0.2, 0.4, 0.8, 1.6]
    # each inertia draw is crossed with every gain; the controller keeps the nominal J
    assert len({tuple(v) for v in values[:, :3]}) == 10
    for p in (0, 17, 49):
        v = camp.point_values[p]
        J = np.array(v['plant']['inertia']) / np.array([2.0, 1.5, 1.0])
        assert J.tolist() == pytest.approx(values[p, :3].tolist(), rel=1e-15)
        assert v['regulator']['inertia'] == [2.0, 1.5, 1.0]
        assert v['regulator']['k_i'] == values[p, 3]


def _error(tmp_path: Path, data: dict) -> str:
    with pytest.raises(C.CampaignError) as info:
        C.load_campaign(write(tmp_path, data))
    return str(info.value)


def _params(**entries) -> dict:
    return with_(SMALL, parameters=entries, random_points=1)


BAD = [
    (with_(SMALL, attitude=3), 'attitude: unknown key (known: scenario, mode, duration, '
                               'attitudes'),
    (with_(SMALL, attitudes=None), 'attitudes: missing'),
    (with_(SMALL, attitudes=0), 'attitudes: must be >= 1 and <= 1e+07, got 0.0'),
    (with_(SMALL, attitudes=2.5), 'attitudes: expected an integer'),
    (with_(SMALL, mode='hybrid'), "mode: must be one of continuous, sampled, got 'hybrid'"),
    (with_(SMALL, duration=-1.0), 'duration: must be > 0 and <= 1e+06, got -1.0'),
    (with_(SMALL, seed=-3), 'seed: must be >= 0 and <= 4.29497e+09, got -3.0'),
    (with_(SMALL, metrics={'threshold': 0.0}), 'metrics.threshold: must be > 0 and <= 4'),
    (with_(SMALL, metrics={'windw': 1.0}), 'metrics.windw: unknown key (known: threshold, '
                                           'window, record_period)'),
    (with_(SMALL, metrics={'window': 9.0}), 'metrics.window: 9 s must be shorter than the '
                                            'duration (4 s)'),
    (with_(SMALL, scenario='missing.yaml'), 'scenario:'),
    (with_(SMALL, parameters=None), 'parameters: missing'),
    (_params(**{'regulator.kk': {'grid': [1.0]}}), 'parameters.regulator.kk: unknown '
                                                   'parameter regulator.kk (known:'),
    (_params(**{'regulator.k_i': {'grid': [0.2, -1.0]}}),
     'parameters.regulator.k_i.grid[1]: regulator.k_i: must be >= 0 and <= 1e+06, got -1.0'),
    (_params(**{'regulator.k_p': {'uniform': [0.5, 0.1]}}),
     'parameters.regulator.k_p.uniform: low must be < high'),
    (_params(**{'regulator.k_p': {'uniform': [0.0, 1.0]}}),
     'parameters.regulator.k_p.uniform[0]: regulator.k_p: must be > 0 and <= 1e+06, got 0.0'),
    (_params(**{'regulator.k_p': {'grid': [1.0], 'uniform': [1.0, 2.0]}}),
     'parameters.regulator.k_p: give exactly one of grid, uniform, loguniform'),
    (_params(**{'regulator.k_p': {'gird': [1.0]}}),
     'parameters.regulator.k_p.gird: unknown key (known: grid, uniform, loguniform, scale)'),
    (_params(**{'plant.inertia[3]': {'grid': [1.0]}}),
     'parameters.plant.inertia[3]: index 3 out of range (plant.inertia has 3 values'),
    (_params(**{'plant.inertia': {'grid': [1.0]}}),
     'parameters.plant.inertia: plant.inertia is an array: sweep one element'),
    (_params(**{'plant.inertia[1]': {'scale': True, 'grid': [0.0, 1.0]}}),
     'point 0 (plant.inertia[1]/nominal = 0): plant.inertia: must be positive definite'),
    (_params(**{'plant.integrator_substeps': {'uniform': [1, 4]}}),
     'parameters.plant.integrator_substeps: plant.integrator_substeps is an integer: give a '
     'grid of integers'),
    (_params(**{'plant.noise_seed': {'grid': [1]}}),
     "parameters.plant.noise_seed: cannot be swept (the campaign derives each trajectory's "
     "noise seed)"),
    (_params(**{'plant.watchdog_period': {'grid': [1.0]}}),
     'parameters.plant.watchdog_period: a ROS node parameter'),
    (_params(**{'regulator.law': {'grid': ['printed']}}),
     'parameters.regulator.law: only numbers can be swept'),
    (_params(**{'/**.control_period': {'grid': [0.01, 0.2]}}),
     'point 1 (/**.control_period = 0.2): regulator.input_timeout: must be >= control_period'),
    (_params(**{'/**.control_period': {'grid': [0.01, 2.0]}}),
     'parameters./**.control_period.grid[1]: /**.control_period: must be >= 1e-05 and <= 1, '
     'got 2.0'),
    (with_(SMALL, parameters={'regulator.k_i': {'grid': [0.2]}}),
     'random_points: 2 draws, but no parameter has a random distribution'),
    (with_(SMALL, maps=[['regulator.k_i', 'regulator.k_p']]),
     "maps[0]: 'regulator.k_p' is not a swept parameter"),
    (with_(SMALL, mode='continuous', scenario=str(VEHICLE)),
     "plant.gyro_bias: the vehicle's sensors, estimator and disturbance run in mode sampled"),
]


@pytest.mark.parametrize('data, message', BAD, ids=[m.split(':')[0] for _, m in BAD])
def test_bad_campaign_files_are_refused_naming_the_key(tmp_path, data, message):
    assert message in _error(tmp_path, data)


def test_unreadable_files_are_refused(tmp_path):
    with pytest.raises(C.CampaignError, match='campaign file not found'):
        C.load_campaign(tmp_path / 'none.yaml')
    (tmp_path / 'bad.yaml').write_text('scenario: [unclosed\n')
    with pytest.raises(C.CampaignError, match='not valid YAML'):
        C.load_campaign(tmp_path / 'bad.yaml')
    (tmp_path / 'list.yaml').write_text('- 1\n- 2\n')
    with pytest.raises(C.CampaignError, match='expected a mapping of campaign keys'):
        C.load_campaign(tmp_path / 'list.yaml')


# --------------------------------------------------------------------------- reproducible
def test_draws_depend_on_indices_only():
    q = C.initial_attitudes(3, 0, 10)
    assert np.array_equal(q, np.vstack([C.initial_attitudes(3, 0, 4),
                                        C.initial_attitudes(3, 4, 10)]))
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert not np.array_equal(q, C.initial_attitudes(4, 0, 10))
    assert C.noise_seed(3, 1, 2) == C.noise_seed(3, 1, 2) != C.noise_seed(3, 2, 1)


def test_a_trajectory_is_what_simulate_computes(small):
    """Row (point, j) equals lie-regulator simulate of the point's scenario from R(0)_j."""
    camp, path = small
    table = pq.read_table(path).to_pylist()
    row = table[3 * camp.attitudes + 4]                       # point 3, trajectory 4
    q = [row[k] for k in ('q_x', 'q_y', 'q_z', 'q_w')]
    R0 = Rotation.from_quat(q).as_matrix()
    p = camp.points[3].values
    sc = load_scenario(SCENARIO)
    sc = scenario_with(sc, 'plant', inertia=[2.0 * p['plant.inertia[0]/nominal'], 1.5, 1.0])
    sc = scenario_with(sc, 'regulator', k_i=p['regulator.k_i'])
    sc = scenario_with(sc, '/**', vehicle_initial_attitude_ypr_deg=[],
                       vehicle_initial_pose=R0.ravel().tolist())
    traj = simulate(sc, 4.0, mode='sampled', record_every=10)
    err = traj.metrics['attitude_error']
    assert row['final_attitude_error'] == err[-1]
    assert row['initial_attitude_error'] == err[0]
    assert row['max_attitude_error_window'] == err[traj.t >= 3.0 - 1e-9].max()
    assert row['final_internal_model_error'] == traj.metrics['internal_model_error'][-1]
    assert row['steps'] == 400


def test_chunking_does_not_change_the_table(small, tmp_path):
    camp, reference = small
    C.run_campaign(camp, tmp_path / 'c5', chunk=5)
    C.run_campaign(camp, tmp_path / 'c1', chunk=1, threads=1)
    assert columns_bytes(tmp_path / 'c5' / 'trajectories.parquet') == columns_bytes(reference)
    assert columns_bytes(tmp_path / 'c1' / 'trajectories.parquet') == columns_bytes(reference)


def test_continuous_mode_batches_and_matches_chunking(tmp_path):
    data = with_(SMALL, mode='continuous', random_points=1, attitudes=6,
                 parameters={'regulator.k_p': {'grid': [1.0, 2.0]}})
    camp = C.load_campaign(write(tmp_path, data))
    C.run_campaign(camp, tmp_path / 'a', chunk=6)
    C.run_campaign(camp, tmp_path / 'b', chunk=4)
    a = tmp_path / 'a' / 'trajectories.parquet'
    assert columns_bytes(a) == columns_bytes(tmp_path / 'b' / 'trajectories.parquet')
    points = pq.read_table(tmp_path / 'a' / 'points.parquet').to_pylist()
    assert [p['regulator.k_p'] for p in points] == [1.0, 2.0]
    assert all(p['n'] == 6 for p in points)


@pytest.mark.slow
def test_two_worker_local_cluster_equals_in_process(small):
    """A 2-worker LocalCluster (processes, 127.0.0.1) gives the in-process table bit for bit."""
    from distributed import Client
    camp, reference = small
    out = reference.parent.parent / 'dask'
    with C.local_cluster(2) as cluster, Client(cluster) as client:
        assert cluster.scheduler_address.startswith('tcp://127.0.0.1:')
        stats = C.run_campaign(camp, out, client, chunk=3)
        assert len(client.scheduler_info()['workers']) == 2
    assert stats.executor == 'dask' and stats.trajectories_run == 20
    assert columns_bytes(out / 'trajectories.parquet') == columns_bytes(reference)


# --------------------------------------------------------------------------- resuming
class Interrupt(Exception):
    """Raised by the test's on_part hook to stop a run half-way."""


def test_interrupted_and_resumed_equals_uninterrupted(small, tmp_path):
    camp, reference = small
    out = tmp_path / 'out'
    written = []

    def stop(path: Path) -> None:
        written.append(path)
        if len(written) == 5:
            raise Interrupt

    with pytest.raises(Interrupt):
        C.run_campaign(camp, out, on_part=stop)
    assert not (out / 'trajectories.parquet').exists()
    # chunks of 2, 2, 1 trajectories per point: the first five parts hold 9
    assert sum(b - a for r in C.done_ranges(out).values() for a, b in r) == 9
    stats = C.run_campaign(camp, out, chunk=4)
    assert stats.trajectories_run == 11
    assert columns_bytes(out / 'trajectories.parquet') == columns_bytes(reference)
    again = C.run_campaign(camp, out)                      # all done: nothing runs
    assert again.tasks_run == 0


@pytest.mark.slow
def test_killed_and_resumed_equals_uninterrupted(small, tmp_path):
    """SIGKILL a campaign process after some parts; the rerun runs only the rest."""
    camp, reference = small
    out = tmp_path / 'killed'
    code = textwrap.dedent(f'''
        import time
        from lie_regulator_ros.sim import campaign as C
        camp = C.load_campaign({str(camp.path)!r})
        C.run_campaign(camp, {str(out)!r}, chunk=1, on_part=lambda p: time.sleep(0.3))
    ''')
    proc = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while sum(1 for _ in (out / 'parts').glob('p*.parquet')) < 3:
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline, 'no parts written'
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    done = sum(b - a for r in C.done_ranges(out).values() for a, b in r)
    assert 3 <= done < 20 and not (out / 'trajectories.parquet').exists()
    stats = C.run_campaign(camp, out)
    assert stats.trajectories_run == 20 - done
    assert columns_bytes(out / 'trajectories.parquet') == columns_bytes(reference)


def test_a_directory_of_another_campaign_is_refused(small, tmp_path):
    camp, _ = small
    C.prepare_output(camp, tmp_path)
    other = C.load_campaign(write(tmp_path, with_(SMALL, seed=8), 'other.yaml'))
    with pytest.raises(C.CampaignError, match='holds the results of another campaign'):
        C.prepare_output(other, tmp_path)
    C.prepare_output(other, tmp_path, fresh=True)


# --------------------------------------------------------------------------- the command
def test_cli_runs_in_process_and_draws_the_maps(small, tmp_path, capsys):
    camp, reference = small
    out = tmp_path / 'cli'
    assert cli.main(['campaign', str(camp.path), '--in-process', '--out', str(out),
                     '--map', 'plant.inertia[0],regulator.k_i']) == 0
    text = capsys.readouterr().out
    assert '4 points x 5 initial attitudes = 20 trajectories' in text
    assert 'converged:' in text and 'best point:' in text
    assert columns_bytes(out / 'trajectories.parquet') == columns_bytes(reference)
    report = json.loads((out / 'campaign.json').read_text())
    assert report['fingerprint'] == camp.fingerprint()
    assert 'map_plant.inertia_0__nominal__regulator.k_i.png' in report['files']
    assert (out / 'map_plant.inertia_0__nominal__regulator.k_i.png').stat().st_size > 10_000
    assert (out / 'points.csv').read_text().startswith('point,plant.inertia[0]/nominal,')
    # a rerun skips every chunk
    assert cli.main(['campaign', str(camp.path), '--in-process', '--out', str(out)]) == 0
    assert 'already done' in capsys.readouterr().out


def test_cli_refuses_a_bad_file_with_exit_2(tmp_path, capsys):
    path = write(tmp_path, with_(SMALL, attitudes=-1))
    assert cli.main(['campaign', str(path), '--in-process']) == 2
    err = capsys.readouterr().err
    assert 'campaign: error:' in err and 'attitudes: must be >= 1' in err
    assert cli.main(['campaign', str(SMALL['scenario']), '--in-process',
                     '--map', 'x']) == 2
