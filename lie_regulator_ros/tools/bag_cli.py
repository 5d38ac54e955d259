"""
``lie-regulator`` subcommands for bags and recorded runs.

``bag-info`` and ``bag-recover`` (:mod:`lie_regulator_ros.bag.cli`, ROS-free), ``replay``
(:mod:`.replay`), ``plot`` (:mod:`.bag_plot`) and ``replay-regulator`` (:mod:`.open_loop`).

The ``lie-regulator`` command registers them with :func:`add_subcommands` and dispatches::

    sub = parser.add_subparsers(dest='command')
    add_subcommands(sub)
    args = parser.parse_args(argv)
    return args.handler(args)        # an int exit code

Each handler takes the parsed ``argparse.Namespace`` and returns an exit code (0 success,
1 runtime failure such as an unreadable bag, 2 bad arguments). :func:`main` runs them
standalone (``python -m lie_regulator_ros.tools.bag_cli replay BAG``).

This module itself imports no ROS: the tools that need rclpy are imported by their handler,
so that the parser (and ``lie-regulator simulate``) works without a ROS installation.
"""

import argparse
import sys
from typing import Any, Optional, Sequence

from lie_regulator_ros.argtypes import non_negative_float, positive_float, positive_int
from lie_regulator_ros.argtypes import run_subcommands
from lie_regulator_ros.bag import cli as storage_cli
from lie_regulator_ros.bag.reader import BagError
import yaml


def cmd_replay(args: argparse.Namespace) -> int:
    """Replay ``args.bag`` on the ROS graph (``ROS_DOMAIN_ID`` of the environment)."""
    # rclpy: imported when a ROS subcommand runs, never for the parser
    from lie_regulator_ros.tools.replay import replay
    try:
        count = replay(args.bag, rate=args.rate, topics=args.topics, loop=args.loop,
                       publish_clock=not args.no_clock, clock_frequency=args.clock_frequency,
                       wait_for_subscribers=args.wait, timeout=args.duration)
    except (BagError, OSError, ValueError) as err:
        print(f'lie-regulator replay: error: {err}', file=sys.stderr)
        return 1
    print(f'replayed {count} messages')
    return 0


def _parameter(text: str) -> tuple:
    name, sep, value = text.partition('=')
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f'{text!r}: expected NAME=VALUE, e.g. k_p=3.0')
    try:
        parsed = yaml.safe_load(value)
    except yaml.YAMLError:
        parsed = value
    return name.strip(), parsed


def cmd_plot(args: argparse.Namespace) -> int:
    """Draw the paper's error figures from a bag of the loop."""
    # rclpy (to deserialise) and matplotlib: imported when the subcommand runs
    from lie_regulator_ros.tools.bag_plot import plot_bag
    try:
        paths, data = plot_bag(args.bag, args.out, config_path=args.config,
                               namespace=args.namespace, zoom_after=args.zoom_after)
    except (BagError, OSError) as err:
        print(f'lie-regulator plot: error: {err}', file=sys.stderr)
        return 1
    except ValueError as err:
        print(f'lie-regulator plot: error: {err}', file=sys.stderr)
        return 2
    m = data.metrics
    print(f'{args.bag}: {len(data.t)} steps, t = {data.t[0]:g} .. {data.t[-1]:g} s; '
          f'scenario: {data.scenario_source}')
    final = [f'tr(I - R_e) = {m["attitude_error"][-1]:.3e}']
    if m['rate_error'] is not None:
        final.append(f'|Omega~| = {m["rate_error"][-1]:.3e} rad/s')
    if m['internal_model_error'] is not None:
        final.append(f'|w - delta| = {m["internal_model_error"][-1]:.3e}')
    print('  final ' + ', '.join(final))
    for note in data.notes:
        print(f'  note: {note}')
    for path in paths:
        print(f'  wrote {path}')
    return 0


def cmd_replay_regulator(args: argparse.Namespace) -> int:
    """Feed a bag's measurements to a fresh regulator; compare (or write) its commands."""
    # rclpy and the regulator node: imported when the subcommand runs
    from lie_regulator_ros.tools.open_loop import replay_regulator
    try:
        report = replay_regulator(
            args.bag, args.params_file, dict(args.param or []), namespace=args.namespace,
            out=args.out, domain_id=args.domain_id, isolated=not args.visible,
            executor_kind=args.executor, max_steps=args.max_steps,
            progress=None if args.quiet else lambda line: print(line, flush=True))
    except (BagError, OSError) as err:
        print(f'lie-regulator replay-regulator: error: {err}', file=sys.stderr)
        return 1
    except (ValueError, FileExistsError) as err:
        print(f'lie-regulator replay-regulator: error: {err}', file=sys.stderr)
        return 2
    print(report.summary())
    if report.interrupted:
        return 130
    return 1 if args.check and not report.identical else 0


def add_replay(subparsers: Any) -> None:
    """Register ``replay`` on an argparse subparsers object."""
    play = subparsers.add_parser(
        'replay', help='republish a bag with its timing and /clock',
        description='Republish the recorded messages (raw) with their original relative '
                    'timing scaled by --rate, publishing /clock from the log times.')
    play.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')
    play.add_argument('--rate', type=positive_float, default=1.0,
                      help='playback speed factor (> 0, default 1)')
    play.add_argument('--topics', nargs='+', metavar='TOPIC', help='only these topics')
    play.add_argument('--loop', action='store_true', help='start over at the end')
    play.add_argument('--no-clock', action='store_true', help='do not publish /clock')
    play.add_argument('--clock-frequency', type=non_negative_float, default=100.0,
                      help='Hz of /clock updates between messages (default 100)')
    play.add_argument('--wait', type=non_negative_float, default=1.0,
                      help='seconds to wait for subscribers before playing (default 1)')
    play.add_argument('--duration', type=positive_float, default=None,
                      help='stop after this many wall seconds')
    play.set_defaults(handler=cmd_replay, func=cmd_replay)


def add_plot(subparsers: Any) -> None:
    """Register ``plot`` on an argparse subparsers object."""
    plot = subparsers.add_parser(
        'plot', help="draw the paper's error figures from a bag of the loop",
        description='Compute tr(I - R_e) (ground_truth/attitude, reference/attitude), '
                    '|Omega~| (regulator/metrics) and |w - delta| (regulator/internal_model '
                    'and the exosystem) per step from a bag and draw them as the simulator '
                    'does: <scenario>_bag_errors.png and <scenario>_bag_errors_zoom.png.')
    plot.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')
    plot.add_argument('--out', metavar='DIR',
                      help='output directory (default: the directory holding the bag)')
    plot.add_argument('--config', metavar='CONFIG.yaml',
                      help='scenario file (default: the one stored in the bag by '
                           'lie-regulator demo; without any: X_r = I, time from the first '
                           'stamp, no |w - delta|)')
    plot.add_argument('--namespace', metavar='NS',
                      help='the loop namespace, if the bag holds several')
    plot.add_argument('--zoom-after', type=non_negative_float, default=260.0, metavar='S',
                      help='start of the zoomed figure in s (default 260, as the paper)')
    plot.set_defaults(handler=cmd_plot, func=cmd_plot)


def add_replay_regulator(subparsers: Any) -> None:
    """Register ``replay-regulator`` on an argparse subparsers object."""
    rr = subparsers.add_parser(
        'replay-regulator', help='open loop: feed the measurements of a bag to a fresh regulator',
        description='Feed the recorded measurements (directions, Imu) of a bag, step by '
                    'step in lockstep, to a fresh regulator node and compare what it '
                    'publishes with the recorded commands, internal model, metrics and '
                    'diagnostics, byte for byte. With the parameters of the run they are '
                    'identical; with other gains (-p k_p=3) the tool reports how much the '
                    'command changes. The replay runs with ROS discovery off unless '
                    '--visible, so it never commands a live loop.')
    rr.add_argument('bag', metavar='BAG', help='bag directory or .mcap file (from step 0)')
    rr.add_argument('--params-file', metavar='CONFIG.yaml',
                    help='regulator params file (default: the scenario stored in the bag)')
    rr.add_argument('-p', '--param', action='append', type=_parameter, metavar='NAME=VALUE',
                    help='regulator parameter override (repeatable), e.g. -p k_p=3.0')
    rr.add_argument('--out', metavar='BAG2',
                    help='write the fed inputs and the regenerated outputs to this new bag')
    rr.add_argument('--check', action='store_true',
                    help='exit with code 1 unless every output is byte-identical')
    rr.add_argument('--namespace', metavar='NS',
                    help='the loop namespace, if the bag holds several')
    rr.add_argument('--domain-id', type=int, default=None,
                    help='ROS domain of the replay (default $ROS_DOMAIN_ID)')
    rr.add_argument('--visible', action='store_true',
                    help='join the ROS graph (default: discovery off, invisible to others)')
    rr.add_argument('--executor', choices=('events', 'single'), default='events',
                    help='rclpy executor (default events)')
    rr.add_argument('--max-steps', type=positive_int, default=None, metavar='N',
                    help='feed at most N steps')
    rr.add_argument('--quiet', action='store_true', help='no progress lines')
    rr.set_defaults(handler=cmd_replay_regulator, func=cmd_replay_regulator)


def add_subcommands(subparsers: Any) -> None:
    """
    Register the bag subcommands on an argparse subparsers object.

    ``bag-info``, ``replay``, ``bag-recover``, ``plot`` and ``replay-regulator``.

    Each subparser gets ``handler`` (and ``func``) defaults set to its handler.
    """
    storage_cli.add_bag_info(subparsers)
    add_replay(subparsers)
    storage_cli.add_bag_recover(subparsers)
    add_plot(subparsers)
    add_replay_regulator(subparsers)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run one bag subcommand standalone; ``argv`` excludes the program name."""
    return run_subcommands('Bag tools.', add_subcommands, argv)


if __name__ == '__main__':
    sys.exit(main())
