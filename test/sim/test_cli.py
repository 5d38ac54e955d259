"""The ``lie-regulator`` command: simulate, compare, montecarlo, demo wiring, errors."""

import json
from pathlib import Path
import subprocess
import sys
import types

import numpy as np
import pytest
import yaml

from lie_regulator_ros import cli
from lie_regulator_ros.sim import closed_loop

CONFIG = Path(__file__).resolve().parents[2] / 'config'
PAPER = str(CONFIG / 'paper_so3_backstepping.yaml')
METRICS = {'t', 'attitude_error', 'rate_error', 'internal_model_error'}


@pytest.fixture(autouse=True)
def _no_ci(monkeypatch):
    monkeypatch.delenv('CI', raising=False)


def test_help_works_without_ros():
    """--help lists the subcommands and needs neither rclpy nor the nodes nor the ROS tools."""
    code = ('import sys; from lie_regulator_ros.cli import main\n'
            'try:\n    main(["--help"])\nexcept SystemExit:\n    pass\n'
            'print("ROS", "rclpy" in sys.modules, "lie_regulator_ros.nodes.demo" in sys.modules,\n'
            '      any(m.startswith("lie_regulator_ros.tools.") and m != '
            '"lie_regulator_ros.tools.bag_cli" for m in sys.modules))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, timeout=60).stdout
    for name in ('simulate', 'compare', 'montecarlo', 'demo', 'bag-info', 'replay',
                 'bag-recover', 'plot', 'replay-regulator'):
        assert name in out
    assert 'ROS False False False' in out
    assert cli.main(['--help']) == 0


def test_simulate_writes_summary_trajectory_and_plots(tmp_path, capsys):
    """Short run: summary.json keys, checkpoints within the duration, npz, csv, PNGs."""
    out = tmp_path / 'run'
    assert cli.main(['simulate', PAPER, '--duration', '12', '--out', str(out),
                     '--record-every', '10']) == 0
    captured = capsys.readouterr()
    # the Assumption 3 warning of the paper's directions, once; no progress noise
    assert captured.err.count('Assumption 3 fails') == 1
    assert '\r' not in captured.err
    assert 'tr(I-R_e)' in captured.out
    summary = json.loads((out / 'summary.json').read_text())
    for key in ('scenario', 'mode', 'duration', 'dt', 'wall_time_s', 'checkpoints',
                'max_last_50s', 'assumptions'):
        assert key in summary
    assert summary['scenario'] == 'paper_so3_backstepping'
    assert summary['mode'] == 'continuous' and summary['duration'] == 12.0
    assert summary['dt'] == 0.01
    assert [c['t'] for c in summary['checkpoints']] == [0.0, 10.0]
    assert all(set(c) == METRICS for c in summary['checkpoints'])
    assert set(summary['max_last_50s']) == METRICS - {'t'}
    assert summary['checkpoints'][0]['attitude_error'] == pytest.approx(3.9142, abs=1e-4)
    assert summary['assumptions']['assumption1']['ok'] is True
    assert summary['assumptions']['assumption3']['ok'] is False
    data = np.load(out / 'trajectory.npz')
    assert data['t'][-1] == pytest.approx(12.0)
    assert data['state_X'].shape == (len(data['t']), 3, 3)
    assert data['metric_attitude_error'].shape == data['t'].shape
    header = (out / 'metrics.csv').read_text().splitlines()[0]
    assert header == 't,attitude_error,rate_error,internal_model_error'
    pngs = sorted(p.name for p in out.glob('*.png'))
    assert pngs == ['paper_so3_backstepping_errors.png']      # no zoom: 12 s < 260 s


def test_simulate_mode_override_and_kinematic_nulls(tmp_path):
    """--mode sampled overrides the file; the kinematic plant has a null rate error."""
    out = tmp_path / 'k'
    assert cli.main(['simulate', str(CONFIG / 'paper_so3_kinematic.yaml'), '--duration',
                     '1', '--mode', 'sampled', '--out', str(out), '--no-plots']) == 0
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['mode'] == 'sampled'
    assert summary['checkpoints'][0]['rate_error'] is None
    assert summary['max_last_50s']['rate_error'] is None
    assert not list(out.glob('*.png'))


def test_simulate_default_out_dir(tmp_path, monkeypatch):
    """Without --out the run goes to runs/<scenario>-<UTC timestamp>."""
    monkeypatch.chdir(tmp_path)
    assert cli.main(['simulate', PAPER, '--duration', '0.5', '--no-plots']) == 0
    dirs = list((tmp_path / 'runs').iterdir())
    assert len(dirs) == 1 and dirs[0].name.startswith('paper_so3_backstepping-20')
    assert dirs[0].name.endswith('Z')


def _bad_file(tmp_path, edit):
    raw = yaml.safe_load(Path(PAPER).read_text())
    data = {key if key == '/**' else key.split('/')[-1]: body for key, body in raw.items()}
    edit(data)
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.parametrize('command', ['simulate', 'compare', 'montecarlo'])
def test_bad_scenario_exit_code_2_names_the_key(tmp_path, capsys, command):
    """A bad value: exit 2, one line naming section.key, no traceback."""
    path = _bad_file(tmp_path, lambda d: d['regulator']['ros__parameters'].update(k_i=-1))
    argv = [command, path, '--out', str(tmp_path / 'o')]
    if command == 'montecarlo':
        argv += ['--n', '2']
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert 'regulator.k_i: must be >= 0' in err
    assert 'Traceback' not in err


def test_bad_scenario_in_a_subprocess_has_no_traceback(tmp_path):
    """The console entry point itself: unknown key, missing file, bad arguments."""
    path = _bad_file(tmp_path, lambda d: d['plant']['ros__parameters'].update(inertai=[1]))
    run = subprocess.run([sys.executable, '-m', 'lie_regulator_ros.cli', 'simulate', path],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert 'plant.inertai: unknown parameter' in run.stderr
    assert 'Traceback' not in run.stderr
    assert cli.main(['simulate', str(tmp_path / 'missing.yaml')]) == 2
    assert cli.main(['simulate', PAPER, '--duration', '-1']) == 2
    assert cli.main(['montecarlo', PAPER]) == 2                        # --n is required
    assert cli.main(['compare', PAPER, '--duration', '10', '--window', '20']) == 2


def test_assumption1_violation_is_an_error(tmp_path, capsys):
    """One reference direction cannot observe SO(3): exit 2 with the Assumption 1 text."""
    def one_direction(d):
        d['/**']['ros__parameters']['reference_directions'] = [1.0, 0.0, 0.0]
        d['regulator']['ros__parameters']['direction_weights'] = [1.0]
    assert cli.main(['simulate', _bad_file(tmp_path, one_direction), '--duration', '1',
                     '--out', str(tmp_path / 'o')]) == 2
    assert 'Assumption 1 fails' in capsys.readouterr().err


def test_compare_table_full_internal_model_is_best(tmp_path, capsys):
    """40 s sampled runs, last 20 s: the full internal model has the smallest error."""
    out = tmp_path / 'cmp'
    assert cli.main(['compare', PAPER, '--duration', '40', '--window', '20', '--mode',
                     'sampled', '--out', str(out)]) == 0
    stdout = capsys.readouterr().out
    assert 'smallest steady-state attitude error: full' in stdout
    assert 'full internal model' in stdout and 'constant-velocity PI' in stdout
    result = json.loads((out / 'compare.json').read_text())
    steady = {r['variant']: r['steady_attitude_error'] for r in result['rows']}
    assert steady['full'] == min(steady.values())
    assert result['best'] == 'full' and result['window_s'] == 20.0
    assert (out / 'compare.png').stat().st_size > 10000


def test_montecarlo_cli_is_reproducible_and_batched(tmp_path, monkeypatch, capsys):
    """Same seed, same JSON numbers; one batched simulate call for the N attitudes."""
    calls = []
    real = closed_loop.simulate

    def spy(*args, **kwargs):
        calls.append(np.shape(kwargs.get('initial_poses')))
        return real(*args, **kwargs)

    monkeypatch.setattr(closed_loop, 'simulate', spy)
    reports = []
    for name in ('a', 'b'):
        argv = ['montecarlo', PAPER, '--n', '5', '--duration', '3', '--seed', '4',
                '--threshold', '0.5', '--per-equilibrium', '1', '--out', str(tmp_path / name)]
        assert cli.main(argv) == 0
        reports.append(json.loads((tmp_path / name / 'montecarlo.json').read_text()))
    assert calls == [(5, 3, 3), (3, 3, 3)] * 2        # Monte Carlo, then the 3 equilibria
    a, b = reports
    for key in ('settling_times_s', 'final_attitude_error', 'n_converged',
                'fraction_converged'):
        assert a['montecarlo'][key] == b['montecarlo'][key]
    assert a['montecarlo']['n'] == 5 and a['montecarlo']['seed'] == 4
    assert 'Assumption 3 fails' in a['equilibria']['note']
    assert len(a['equilibria']['equilibria']) == 3
    out = capsys.readouterr().out
    assert 'converged' in out and 'one batched run' in out
    assert (tmp_path / 'a' / 'settling_histogram.png').exists()
    assert (tmp_path / 'a' / 'equilibria.png').exists()


def test_montecarlo_weights_option(tmp_path):
    """--weights 1,0.5 makes Y's eigenvalues distinct (no note in the report)."""
    out = tmp_path / 'w'
    assert cli.main(['montecarlo', PAPER, '--n', '2', '--duration', '0.5', '--weights',
                     '1,0.5', '--per-equilibrium', '1', '--out', str(out)]) == 0
    report = json.loads((out / 'montecarlo.json').read_text())
    assert report['equilibria']['assumption3_ok'] is True
    assert report['equilibria']['direction_weights'] == [1.0, 0.5]
    assert cli.main(['montecarlo', PAPER, '--n', '2', '--weights', '1,-1']) == 2


def test_bag_storage_commands_run_from_the_top_level_command(tmp_path, capsys):
    """bag-info and bag-recover are lie-regulator subcommands (exit 1: no such bag)."""
    assert cli.main(['bag-info', str(tmp_path / 'missing')]) == 1
    assert cli.main(['bag-recover', str(tmp_path / 'missing')]) == 1
    err = capsys.readouterr().err
    assert 'lie-regulator bag-info: error:' in err and 'lie-regulator bag-recover: error:' in err


def test_demo_is_wired_lazily(monkeypatch):
    """`demo [CONFIG]` goes to nodes.demo.add_arguments/run with the paper default."""
    seen = {}
    fake = types.ModuleType('lie_regulator_ros.nodes.demo')

    def add_arguments(parser):
        parser.add_argument('--speed', type=float, default=1.0)

    def run(args):
        seen['args'] = args
        return 0

    fake.add_arguments, fake.run = add_arguments, run
    monkeypatch.setitem(sys.modules, 'lie_regulator_ros.nodes.demo', fake)
    import lie_regulator_ros.nodes as nodes_pkg
    monkeypatch.setattr(nodes_pkg, 'demo', fake, raising=False)
    assert cli.main(['demo']) == 0
    assert Path(seen['args'].config).name == 'paper_so3_backstepping.yaml'
    assert Path(seen['args'].config).is_file()
    assert cli.main(['demo', 'other.yaml', '--speed', '2']) == 0
    assert seen['args'].config == 'other.yaml' and seen['args'].speed == 2.0
    assert cli.main(['demo', '--speed', 'fast']) == 2
    assert cli.main(['demo', '--help']) == 0


class _Stream:
    """A text stream that says whether it is a terminal."""

    def __init__(self, tty):
        self.text, self.tty = '', tty

    def write(self, s):
        self.text += s

    def flush(self):
        pass

    def isatty(self):
        return self.tty


def test_progress_bar_draws_with_tqdm_on_a_terminal(monkeypatch):
    """On a terminal the tqdm bar shows the label and the fraction, and ends its line."""
    tty = _Stream(True)
    monkeypatch.setattr(sys, 'stderr', tty)
    with cli.ProgressBar('run', delay=0.0) as bar:
        assert bar.enabled
        bar(0.25)
        bar(0.5)
        bar(0.4)                                  # never backwards
    assert 'run [' in tty.text and ' 50.0%' in tty.text and '\r' in tty.text
    assert tty.text.endswith('\n') and ' 40.0%' not in tty.text
    late = _Stream(True)
    with cli.ProgressBar('run', delay=3600.0, stream=late) as bar:
        bar(0.5)
    assert bar.enabled and late.text == ''     # nothing before the delay


@pytest.mark.parametrize('ci, tty, shown', [
    (None, True, True), ('', True, True), ('0', True, True), ('false', True, True),
    ('true', True, False), ('1', True, False), ('yes', True, False),
    (None, False, False), ('true', False, False)])
def test_progress_bar_is_off_in_ci_and_off_a_terminal(monkeypatch, ci, tty, shown):
    """CI set (to anything but '', 0, false, no) or stderr not a terminal: nothing drawn."""
    stream = _Stream(tty)
    monkeypatch.setattr(sys, 'stderr', stream)
    if ci is not None:
        monkeypatch.setenv('CI', ci)
    assert cli.progress_enabled() is shown
    with cli.ProgressBar('run', delay=0.0) as bar:
        bar(0.5)
    assert bar.enabled is shown
    assert (' 50.0%' in stream.text) is shown and (stream.text == '') is not shown


def test_progress_bar_draws_on_a_terminal_that_reports_no_size(monkeypatch):
    """A pseudo-terminal may report 0 x 0 (tqdm alone would draw nothing there)."""
    class Pty(_Stream):
        def fileno(self):
            return 99

    monkeypatch.setattr(cli.os, 'get_terminal_size', lambda fd: cli.os.terminal_size((0, 0)))
    pty = Pty(True)
    with cli.ProgressBar('run', delay=0.0, stream=pty) as bar:
        bar(0.5)
    assert ' 50.0%' in pty.text


def test_progress_bar_off_on_a_stream_without_isatty():
    assert cli.progress_enabled(object()) is False


def test_plot_errors_zoom_and_undefined_metrics(tmp_path):
    """Whole-run and zoomed PNGs; None metrics are skipped, zeros survive the log axis."""
    from lie_regulator_ros.sim.plots import plot_errors
    t = np.linspace(0.0, 300.0, 3001)
    metrics = {'attitude_error': 4.0 * np.exp(-t / 20.0), 'rate_error': None,
               'internal_model_error': np.where(t > 100.0, 0.0, 1.0)}
    paths = plot_errors(t, metrics, tmp_path / 'p', 'demo', zoom_after=260.0)
    assert [p.name for p in paths] == ['demo_errors.png', 'demo_errors_zoom.png']
    assert all(p.stat().st_size > 10000 for p in paths)
    only = plot_errors(t[:100], {'attitude_error': metrics['attitude_error'][:100],
                                 'internal_model_error': None}, tmp_path, 'short')
    assert [p.name for p in only] == ['short_errors.png']
