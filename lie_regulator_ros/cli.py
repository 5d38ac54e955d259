"""
The ``lie-regulator`` command: simulator, experiments, ROS demo and bag tools.

Subcommands::

    lie-regulator simulate CONFIG.yaml [--duration S] [--dt S] [--mode continuous|sampled]
                           [--out DIR] [--record-every K]
    lie-regulator compare CONFIG.yaml [--duration S] [--dt S] [--mode M] [--out DIR]
    lie-regulator montecarlo CONFIG.yaml --n N [--duration S] [--seed K] [--out DIR]
                             [--threshold E] [--weights W1,W2,...] [--no-equilibria]
    lie-regulator campaign CAMPAIGN.yaml [--out DIR] [--scheduler ADDRESS | --workers N |
                           --in-process] [--chunk N] [--fresh] [--map X,Y ...]
    lie-regulator demo [CONFIG.yaml] ...        (ROS 2 nodes; needs rclpy)
    lie-regulator bag-info | bag-recover BAG    (bag storage; no ROS)
    lie-regulator replay BAG ...                 (republish a bag; needs rclpy)
    lie-regulator plot BAG [--out DIR]           (the paper's figures from a bag)
    lie-regulator replay-regulator BAG [--params-file CONFIG] [-p NAME=VALUE] [--out BAG2]

simulate, compare, montecarlo, campaign, bag-info and bag-recover need no ROS: rclpy (with the
nodes and the tools on top of them, :mod:`lie_regulator_ros.tools`) is imported only when a
subcommand that needs it runs, matplotlib only when a figure is drawn and dask.distributed
only when a campaign runs on a cluster.  Exit codes: 0
success, 1 runtime failure, 2 bad arguments or a bad scenario file (the message names the
offending key, no traceback).  A progress bar (tqdm) is drawn on stderr for runs longer
than a couple of seconds when stderr is a terminal (never when CI is set).
"""

import argparse
import datetime
import logging
import os
from pathlib import Path
import sys
from typing import Any, Callable, Optional, Sequence

from lie_regulator_ros.argtypes import positive_float, positive_int
from lie_regulator_ros.config import load_scenario
from lie_regulator_ros.config import scenario_with
from lie_regulator_ros.scenario_files import DEFAULT_DEMO_CONFIG
from lie_regulator_ros.scenario_files import default_demo_config
from lie_regulator_ros.sim import campaign as campaigns
from lie_regulator_ros.sim.closed_loop import simulate
from lie_regulator_ros.sim.experiments import compare
from lie_regulator_ros.sim.experiments import equilibrium_escape
from lie_regulator_ros.sim.experiments import montecarlo
from lie_regulator_ros.sim.report import assumption_reports
from lie_regulator_ros.sim.report import format_checkpoints
from lie_regulator_ros.sim.report import format_table
from lie_regulator_ros.sim.report import summary
from lie_regulator_ros.sim.report import write_json
from lie_regulator_ros.sim.report import write_trajectory
from lie_regulator_ros.tools import bag_cli
from tqdm import tqdm

PROG = 'lie-regulator'
#: Subcommands whose handler is imported only when they run.
_LAZY_HELP = {'demo': 'run the ROS 2 demo: exosystem, plant and regulator nodes (needs rclpy)'}


class UsageError(Exception):
    """A bad argument or scenario: printed as one line, exit code 2."""


# --------------------------------------------------------------------------- helpers


def _weights(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(',') if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'{text!r}: expected comma-separated numbers, e.g. 1,0.5') from None
    if not values or any(not v > 0 for v in values):
        raise argparse.ArgumentTypeError(f'{text!r}: weights must be > 0')
    return values


def progress_enabled(stream: Any = None) -> bool:
    """
    Return True when a progress bar may be drawn on `stream` (default stderr).

    Off when the environment variable CI is set to anything but '', 0, false or no, and
    when the stream is not a terminal (a log file, a pipe, captured test output).
    """
    ci = os.environ.get('CI', '').strip().lower()
    if ci not in ('', '0', 'false', 'no'):
        return False
    stream = sys.stderr if stream is None else stream
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def _terminal_size(stream: Any) -> tuple[int, int]:
    """Return (columns, lines) of the terminal `stream` is; 80 x 24 where it reports none."""
    try:
        size = os.get_terminal_size(stream.fileno())
    except (AttributeError, ValueError, OSError):
        return 80, 24
    return size.columns or 80, size.lines or 24


class ProgressBar:
    """
    A tqdm progress bar on stderr, shown only after `delay` seconds and only on a terminal.

    Call the object with the fraction done (0..1); :meth:`close` (or the end of a ``with``
    block) ends the line. `enabled` defaults to :func:`progress_enabled` of the stream.
    """

    #: The fraction is counted in steps of 1 / STEPS.
    STEPS = 1000
    FORMAT = '{desc} [{bar:30}] {percentage:5.1f}%  {elapsed}  eta {remaining}'

    def __init__(self, label: str, delay: float = 2.0, enabled: Optional[bool] = None,
                 stream: Any = None) -> None:
        """Start the clock (nothing is drawn before `delay` seconds)."""
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.enabled = progress_enabled(self.stream) if enabled is None else bool(enabled)
        self._count = 0
        # The size is given: tqdm draws nothing on a terminal that reports 0 lines or columns.
        columns, lines = _terminal_size(self.stream)
        self._bar = tqdm(total=self.STEPS, desc=label, delay=delay, file=self.stream,
                         disable=not self.enabled, mininterval=0.1, leave=True, ascii=' #',
                         bar_format=self.FORMAT, ncols=columns, nrows=lines)

    def __call__(self, fraction: float) -> None:
        """Advance the bar to `fraction` done (tqdm throttles the redraws to 10 Hz)."""
        count = int(round(min(max(fraction, 0.0), 1.0) * self.STEPS))
        if count > self._count:
            self._bar.update(count - self._count)
            self._count = count

    def close(self) -> None:
        """End the line (if anything was drawn)."""
        self._bar.close()

    def __enter__(self) -> 'ProgressBar':
        """Return the bar itself."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close the bar, also when the run failed or was interrupted."""
        self.close()


def _load(path: str, weights: Optional[list[float]] = None):
    """Load a scenario; a bad file or override becomes a UsageError naming the key."""
    try:
        scenario = load_scenario(path)
        if weights is not None:
            scenario = scenario_with(scenario, 'regulator', direction_weights=weights)
    except ValueError as err:
        raise UsageError(str(err)) from None
    return scenario


def _check_horizon(duration: float, dt: float) -> None:
    if duration < dt:
        raise UsageError(f'--duration: {duration:g} s is shorter than one step of {dt:g} s')


def _check_assumptions(scenario) -> list:
    """Print failed assumption checks to stderr once; Assumption 1 failing is an error."""
    reports = assumption_reports(scenario)
    for r in reports:
        if r.ok:
            continue
        if r.name == 'assumption1':
            raise UsageError(f'{scenario.name}: {r.message}')
        print(f'{PROG}: warning: {scenario.name}: {r.message}', file=sys.stderr)
    return reports


def _out_dir(out: Optional[str], name: str, kind: str = '') -> Path:
    if out:
        path = Path(out)
    else:
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime('%Y%m%dT%H%M%SZ')
        path = Path('runs') / f'{name}{kind}-{stamp}'
    path.mkdir(parents=True, exist_ok=True)
    return path


def _attitude_label(scenario) -> Optional[str]:
    return None if scenario.group.name == 'SO3' else r'$|\log E_r|$'


# --------------------------------------------------------------------------- simulate
def cmd_simulate(args: argparse.Namespace) -> int:
    """Run one scenario; write summary.json, trajectory.npz, metrics.csv and PNG plots."""
    # matplotlib: imported only by the commands that draw figures
    from .sim.plots import plot_errors
    scenario = _load(args.config)
    _check_assumptions(scenario)
    mode = args.mode or scenario.sim_mode
    duration = args.duration or scenario.duration
    _check_horizon(duration, args.dt or (scenario.sim_dt if mode == 'continuous'
                                         else scenario.control_period))
    with ProgressBar(f'{scenario.name} ({mode})') as bar:
        traj = simulate(scenario, duration=duration, dt=args.dt, mode=mode,
                        record_every=args.record_every, progress=bar)
        bar(1.0)
    out = _out_dir(args.out, scenario.name)
    info = summary(scenario, traj, duration, config=str(args.config))
    files = write_trajectory(out, traj)
    if not args.no_plots:
        files += plot_errors(traj.t, traj.metrics, out, scenario.name,
                             title=f'{scenario.name}: {mode}, dt = {traj.dt:g} s',
                             attitude_label=_attitude_label(scenario))
    info['files'] = [p.name for p in files] + ['summary.json']
    write_json(out / 'summary.json', info)
    print(f'{scenario.name}: {mode}, {duration:g} s at dt = {traj.dt:g} s, '
          f'wall time {traj.wall_time_s:.2f} s (+ {traj.compile_time_s:.2f} s compiling or '
          f'loading kernels)')
    print(format_checkpoints(info['checkpoints'],
                             extra={'max last 50 s': info['max_last_50s']},
                             attitude_header=('tr(I-R_e)' if scenario.group.name == 'SO3'
                                              else '|log E_r|')))
    print(f'wrote {out}/summary.json and {", ".join(p.name for p in files)}')
    return 0


# --------------------------------------------------------------------------- compare
def cmd_compare(args: argparse.Namespace) -> int:
    """Compare the three internal models on one scenario: table, JSON and a plot."""
    # matplotlib: imported only by the commands that draw figures
    from .sim.plots import plot_compare
    scenario = _load(args.config)
    _check_assumptions(scenario)
    if args.duration is not None and args.window >= args.duration:
        raise UsageError(f'--window: {args.window:g} s must be shorter than the run '
                         f'({args.duration:g} s)')
    with ProgressBar(f'compare {scenario.name}') as bar:
        result = compare(scenario, duration=args.duration, dt=args.dt, mode=args.mode,
                         progress=bar, window=args.window)
        bar(1.0)
    out = _out_dir(args.out, scenario.name, '-compare')
    curves = result.pop('curves')
    steady = {r['label']: r['steady_attitude_error'] for r in result['rows']}
    png = plot_compare(curves, steady, out / 'compare.png',
                       f'{scenario.name}: internal models compared ({result["mode"]}, '
                       f'{result["duration"]:g} s)', window=result['window_s'])
    w = f'{result["window_s"]:g}'
    err = 'tr(I-R_e)' if scenario.group.name == 'SO3' else '|log E_r|'
    table = format_table(result['rows'], [
        ('steady_attitude_error', f'max {err} last {w} s'),
        ('steady_rate_error', f'max |Omega~| last {w} s'),
        ('final_attitude_error', f'final {err}')], ('label', 'regulator'))
    result['table'] = table
    result['files'] = ['compare.json', png.name]
    write_json(out / 'compare.json', result)
    print(f'{scenario.name}: {result["mode"]}, {result["duration"]:g} s at dt = '
          f'{result["dt"]:g} s')
    print(table)
    print(f'smallest steady-state attitude error: {result["best"]}')
    print(f'wrote {out}/compare.json and {png.name}')
    return 0


# --------------------------------------------------------------------------- montecarlo
def cmd_montecarlo(args: argparse.Namespace) -> int:
    """Monte Carlo over uniform initial attitudes, plus the escape from the equilibria."""
    # matplotlib: imported only by the commands that draw figures
    from .sim.plots import plot_equilibria, plot_settling_histogram
    scenario = _load(args.config, args.weights)
    reports = _check_assumptions(scenario)
    duration = args.duration or scenario.duration
    if scenario.sim_mode != 'continuous':
        print(f'{PROG}: note: montecarlo runs batched in continuous mode (the scenario '
              f'file says {scenario.sim_mode})', file=sys.stderr)
    out = _out_dir(args.out, scenario.name, '-montecarlo')
    with ProgressBar(f'montecarlo N={args.n}') as bar:
        mc = montecarlo(scenario, args.n, duration, seed=args.seed, threshold=args.threshold,
                        dt=args.dt, progress=bar)
        bar(1.0)
    report: dict[str, Any] = {'montecarlo': mc.report,
                              'assumptions': {r.name: r.message for r in reports}}
    files = [plot_settling_histogram(
        mc.settling, out / 'settling_histogram.png',
        f'{scenario.name}: settling times, N = {args.n}, seed {args.seed}',
        args.threshold, duration, t=mc.t, attitude_error=mc.attitude_error)]
    r = mc.report
    print(f'{scenario.name}: N = {r["n"]} uniform initial attitudes (seed {r["seed"]}), '
          f'{duration:g} s at dt = {r["dt"]:g} s, one batched run, wall time '
          f'{r["wall_time_s"]:.1f} s')
    s = r['settling_time_s']
    print(f'converged (tr(I-R_e) < {args.threshold:g} at the end): {r["n_converged"]}/{r["n"]}'
          f' = {100 * r["fraction_converged"]:.1f} %')
    if s['median'] is not None:
        print(f'settling time: min {s["min"]:.1f} s, median {s["median"]:.1f} s, '
              f'90 % {s["p90"]:.1f} s, max {s["max"]:.1f} s')
    if not args.no_equilibria and scenario.group.name == 'SO3':
        with ProgressBar('equilibria') as bar:
            eq = equilibrium_escape(scenario, duration, perturbation=args.perturbation,
                                    per_equilibrium=args.per_equilibrium, seed=args.seed,
                                    threshold=args.threshold, dt=args.dt, progress=bar)
            bar(1.0)
        report['equilibria'] = eq.report
        files.append(plot_equilibria(
            eq.t, eq.distance, eq.attitude_error, eq.labels, out / 'equilibria.png',
            f'{scenario.name}: starts {args.perturbation:g} rad from the unstable equilibria',
            eq.report['leave_angle_rad']))
        print(f'equilibria of Proposition 2 (Y eigenvalues '
              f'{[round(v, 6) for v in eq.report["Y_eigenvalues"]]}), '
              f'{args.perturbation:g} rad away, {eq.report["initial_state"]}:')
        for e in eq.report['equilibria']:
            tl, fe = e['time_to_leave_s'], e['final_attitude_error']
            left = (f'left after {tl["min"]:.1f}-{tl["max"]:.1f} s' if tl['min'] is not None
                    else 'did not leave')
            print(f'  {e["equilibrium"]}: '
                  f'{e["n_left"]}/{e["n"]} {left}; final tr(I-R_e) '
                  f'{fe["min"]:.2e}..{fe["max"]:.2e}, {e["n_converged"]} converged')
        if 'note' in eq.report:
            print(f'  note: {eq.report["note"]}')
    report['files'] = ['montecarlo.json'] + [p.name for p in files]
    write_json(out / 'montecarlo.json', report)
    print(f'wrote {out}/montecarlo.json and {", ".join(p.name for p in files)}')
    return 0


# --------------------------------------------------------------------------- campaign
def _map_pair(text: str) -> tuple[str, str]:
    parts = [v.strip() for v in text.split(',')]
    if len(parts) != 2 or not all(parts):
        raise argparse.ArgumentTypeError(f'{text!r}: expected two swept parameters X,Y, e.g. '
                                         f'plant.inertia[0],regulator.k_i')
    return parts[0], parts[1]


def _campaign_client(args: argparse.Namespace) -> tuple[Any, Any, str]:
    """Return (client, cluster, description) for --in-process, --scheduler or a LocalCluster."""
    if args.in_process:
        return None, None, f'in process ({os.cpu_count()} cores)'
    # dask.distributed: imported only when a campaign runs on a cluster (a heavy import)
    from distributed import Client
    if args.scheduler:
        try:
            client = Client(args.scheduler, timeout=args.connect_timeout)
        except (OSError, TimeoutError) as err:
            raise UsageError(f'--scheduler: cannot connect to {args.scheduler}: {err}') from None
        workers = len(client.scheduler_info().get('workers', {}))
        return client, None, f'scheduler {args.scheduler} ({workers} workers)'
    # the scheduler runs in this process: its INFO lines would bury the progress bar
    logging.getLogger('distributed').setLevel(logging.WARNING)
    cluster = campaigns.local_cluster(args.workers)
    client = Client(cluster)
    return client, cluster, (f'LocalCluster on 127.0.0.1, {len(cluster.workers)} worker '
                             f'processes x 1 thread')


def cmd_campaign(args: argparse.Namespace) -> int:
    """Run a robustness campaign (resumable), then write its tables and robustness maps."""
    # matplotlib: imported only by the commands that draw figures
    from .sim.campaign_plots import map_file_name, plot_robustness_map
    try:
        camp = campaigns.load_campaign(args.campaign)
        maps = camp.maps if not args.map else campaigns.map_pairs(camp, args.map)
    except ValueError as err:
        raise UsageError(str(err)) from None
    out = Path(args.out) if args.out else Path('runs') / f'{camp.name}-campaign'
    n = len(camp.points) * camp.attitudes
    print(f'{camp.name}: {len(camp.points)} points x {camp.attitudes} initial attitudes = {n} '
          f'trajectories of {camp.duration:g} s ({camp.mode}), '
          f'{camp.total_steps() / 1e6:.1f} M trajectory-steps, seed {camp.seed}')
    try:
        done = campaigns.prepare_output(camp, out, fresh=args.fresh)
    except campaigns.CampaignError as err:
        raise UsageError(str(err)) from None
    already = sum(b - a for ranges in done.values() for a, b in ranges)
    if already:
        print(f'resuming in {out}: {already} of {n} trajectories already done')
    client, cluster, where = _campaign_client(args)
    try:
        print(f'running on {where}')
        with ProgressBar(f'campaign {camp.name}', delay=0.5) as bar:
            stats = campaigns.run_campaign(camp, out, client, progress=bar, chunk=args.chunk)
            bar(1.0)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    table = campaigns.finish(camp, out)
    if table is None:
        raise RuntimeError(f'{out}: chunks are missing after the run')
    data = {c: table[c].to_numpy(zero_copy_only=False) for c in table.column_names}
    files = ['trajectories.parquet', 'points.parquet', 'points.csv']
    for x, y in maps:
        others = [c for c in camp.columns if c not in (x, y)]
        png = plot_robustness_map(
            data, x, y, others, out / map_file_name(x, y),
            f'{camp.name}: {n} trajectories, {camp.duration:g} s {camp.mode}, converged: max '
            f'tr(I - R_e) over the last {camp.window:g} s < {camp.threshold:g}', camp.threshold,
            grid=[s.column for s in camp.sweeps if not s.random])
        files.append(png.name)
    result = campaigns.write_report(camp, out, stats, files)
    o = result['overall']
    print(f'ran {stats.trajectories_run} trajectories in {stats.wall_s:.1f} s '
          f'({stats.steps_per_s / 1e6:.2f} M trajectory-steps/s), '
          f'{already} skipped as done')
    print(f'converged: {o["n_converged"]}/{n} = {100 * o["converged_fraction"]:.1f} %; '
          f'points with every trajectory converged: {o["points_all_converged"]}/'
          f'{len(camp.points)}')
    for label in ('best_point', 'worst_point'):
        p = o[label]
        params = ', '.join(f'{k} = {v:.4g}' for k, v in p['parameters'].items())
        err = p['max_attitude_error_window_median']
        print(f'{label.replace("_", " ")}: {params}: converged '
              f'{100 * p["converged_fraction"]:.0f} %, median max tr(I-R_e) {err:.3g}')
    print(f'wrote {out}/campaign.json and {", ".join(files)}')
    return 0


# --------------------------------------------------------------------------- demo
def run_demo(argv: Sequence[str]) -> int:
    """Parse the demo's own arguments and run it (imports the ROS demo lazily)."""
    try:
        # rclpy: only the demo needs ROS, the other commands run without it
        from .nodes import demo
    except ImportError as err:
        print(f'{PROG} demo: error: the ROS 2 demo is not available ({err}); it needs '
              f'rclpy (source a ROS 2 Jazzy setup or install the rclpy wheels)',
              file=sys.stderr)
        return 1
    parser = argparse.ArgumentParser(
        prog=f'{PROG} demo', description=_LAZY_HELP['demo'] + '.')
    demo.add_arguments(parser)
    if not any(a.dest == 'config' for a in parser._actions):
        parser.add_argument('config', nargs='?', default=default_demo_config(),
                            metavar='CONFIG',
                            help=f'scenario file (default {DEFAULT_DEMO_CONFIG})')
    try:
        args = parser.parse_args(list(argv))
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    return int(demo.run(args) or 0)


# --------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser (no ROS import: the ROS tools load when they run)."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description='Output regulation on matrix Lie groups (de Marco, Marconi, Hamel, '
                    'Mahony): simulator, experiments, ROS demo and bag tools.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)

    def scenario_args(p: argparse.ArgumentParser, out_help: str) -> None:
        p.add_argument('config', metavar='CONFIG.yaml', help='scenario file (params-file form)')
        p.add_argument('--duration', type=positive_float, metavar='S',
                       help='simulated time in s (default: the file\'s simulation.duration)')
        p.add_argument('--dt', type=positive_float, metavar='S',
                       help='step in s (default: simulation.dt, or control_period when '
                            'sampled)')
        p.add_argument('--out', metavar='DIR', help=out_help)

    p = sub.add_parser('simulate', help='run a scenario, write summary.json, data and plots',
                       description='Run a scenario and write DIR/summary.json, '
                                   'DIR/trajectory.npz, DIR/metrics.csv and PNG plots.')
    scenario_args(p, 'output directory (default runs/<scenario>-<UTC time>)')
    p.add_argument('--mode', choices=('continuous', 'sampled'),
                   help='override simulation.mode of the file')
    p.add_argument('--record-every', type=positive_int, default=1, metavar='K',
                   help='keep one sample every K steps (default 1)')
    p.add_argument('--no-plots', action='store_true', help='skip the PNG plots')
    p.set_defaults(handler=cmd_simulate)

    p = sub.add_parser('compare', help='no internal model vs constant-velocity PI vs full',
                       description='Run the scenario with internal_model none (k_I = 0), '
                                   'constant (S = 0, C = I, ACC15) and full; print a table of '
                                   'steady-state errors, write compare.json and compare.png.')
    scenario_args(p, 'output directory (default runs/<scenario>-compare-<UTC time>)')
    p.add_argument('--mode', choices=('continuous', 'sampled'),
                   help='override simulation.mode of the file')
    p.add_argument('--window', type=positive_float, default=50.0, metavar='S',
                   help='steady-state window: the last S seconds (default 50)')
    p.set_defaults(handler=cmd_compare)

    p = sub.add_parser('montecarlo', help='N uniform initial attitudes (batched) and the '
                                          'unstable equilibria',
                       description='Run N initial attitudes uniform on SO(3) in one batched '
                                   'continuous-mode simulation; report the converged fraction '
                                   'and settling times, then start next to the unstable '
                                   'equilibria of Proposition 2 and show that they leave.')
    scenario_args(p, 'output directory (default runs/<scenario>-montecarlo-<UTC time>)')
    p.add_argument('--n', type=positive_int, required=True, metavar='N',
                   help='number of initial attitudes')
    p.add_argument('--seed', type=int, default=0, metavar='K', help='random seed (default 0)')
    p.add_argument('--threshold', type=positive_float, default=1e-3, metavar='E',
                   help='converged when tr(I - R_e) < E at the end (default 1e-3)')
    p.add_argument('--weights', type=_weights, metavar='W1,W2',
                   help='override regulator.direction_weights (e.g. 1,0.5 satisfies '
                        'Assumption 3 for the paper directions)')
    p.add_argument('--no-equilibria', action='store_true',
                   help='skip the unstable-equilibria experiment')
    p.add_argument('--perturbation', type=positive_float, default=1e-3, metavar='RAD',
                   help='distance of the starts from each equilibrium (default 1e-3 rad)')
    p.add_argument('--per-equilibrium', type=positive_int, default=4, metavar='K',
                   help='random perturbation directions per equilibrium (default 4)')
    p.set_defaults(handler=cmd_montecarlo)

    p = sub.add_parser('campaign', help='robustness campaign: parameter sweeps x initial '
                                        'attitudes, on Dask',
                       description='Run every (parameter point, initial attitude) trajectory '
                                   'of a campaign file on a dask.distributed cluster (a '
                                   'LocalCluster over all cores by default), in chunks '
                                   'written to DIR/parts as they finish; a rerun resumes. '
                                   'Writes DIR/trajectories.parquet, points.parquet, '
                                   'points.csv, campaign.json and robustness maps.')
    p.add_argument('campaign', metavar='CAMPAIGN.yaml', help='campaign file')
    p.add_argument('--out', metavar='DIR',
                   help='output directory (default runs/<campaign>-campaign; a rerun into '
                        'the same directory skips the chunks done)')
    where = p.add_mutually_exclusive_group()
    where.add_argument('--scheduler', metavar='ADDRESS',
                       help='use an existing dask.distributed scheduler (e.g. '
                            'tcp://10.0.0.5:8786; workers: one process per core, '
                            '--nthreads 1, with this package installed)')
    where.add_argument('--workers', type=positive_int, metavar='N',
                       help='LocalCluster worker processes (default: every core)')
    where.add_argument('--in-process', action='store_true',
                       help='no Dask: run the chunks in this process, each parallel over '
                            'all cores')
    p.add_argument('--connect-timeout', type=positive_float, default=30.0, metavar='S',
                   help='--scheduler: seconds to wait for the connection (default 30)')
    p.add_argument('--chunk', type=positive_int, metavar='N',
                   help="trajectories per task (default: the file's chunk); the results "
                        'do not depend on it')
    p.add_argument('--fresh', action='store_true',
                   help='remove the parts of another campaign in DIR and start afresh')
    p.add_argument('--map', type=_map_pair, action='append', metavar='X,Y',
                   help="draw the robustness map over X and Y (repeatable; default: the "
                        "file's maps, else every pair)")
    p.set_defaults(handler=cmd_campaign)

    p = sub.add_parser('demo', help=_LAZY_HELP['demo'], add_help=False,
                       description=_LAZY_HELP['demo'] + '; see lie-regulator demo --help.')
    p.add_argument('demo_args', nargs=argparse.REMAINDER, help=argparse.SUPPRESS)

    bag_cli.add_subcommands(sub)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the command line `argv` (default sys.argv[1:]); return the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == 'demo':
        return run_demo(argv[1:])
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    handler: Callable[[argparse.Namespace], int] = args.handler
    try:
        return int(handler(args) or 0)
    except UsageError as err:
        print(f'{PROG} {args.command}: error: {err}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'\n{PROG} {args.command}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
