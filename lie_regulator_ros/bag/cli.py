"""
``lie-regulator`` subcommands for bags: ``bag-info``, ``replay``, ``bag-recover``.

The ``lie-regulator`` command registers them with :func:`add_subcommands` and dispatches::

    sub = parser.add_subparsers(dest='command')
    add_subcommands(sub)
    args = parser.parse_args(argv)
    return args.handler(args)        # an int exit code

Each handler takes the parsed ``argparse.Namespace`` and returns an exit code (0 success,
1 runtime failure such as an unreadable bag, 2 bad arguments). :func:`main` runs them
standalone (``python -m lie_regulator_ros.bag.cli bag-info BAG``).
"""

import argparse
import json
import sys
from typing import Any, Optional, Sequence

from lie_regulator_ros.bag.info import bag_info
from lie_regulator_ros.bag.info import format_bag_info
from lie_regulator_ros.bag.reader import BagError
from lie_regulator_ros.bag.writer import COMPRESSIONS


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f'{text!r} must be > 0')
    return value


def _non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if value < 0:
        raise argparse.ArgumentTypeError(f'{text!r} must be >= 0')
    return value


def cmd_bag_info(args: argparse.Namespace) -> int:
    """Print ``ros2 bag info``-style text (or JSON with ``--json``) for ``args.bag``."""
    try:
        info = bag_info(args.bag)
    except (BagError, OSError, ValueError) as err:
        print(f'lie-regulator bag-info: error: {err}', file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        sys.stdout.write(format_bag_info(info))
    return 0


def cmd_bag_recover(args: argparse.Namespace) -> int:
    """Rebuild the summary of unclosed MCAP files of ``args.bag`` and its metadata.yaml."""
    from lie_regulator_ros.bag.recover import recover_bag
    try:
        report = recover_bag(args.bag, compression=args.compression,
                             keep_backup=args.keep_backup)
    except (BagError, OSError, ValueError) as err:
        print(f'lie-regulator bag-recover: error: {err}', file=sys.stderr)
        return 1
    print(report.summary())
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Replay ``args.bag`` on the ROS graph (``ROS_DOMAIN_ID`` of the environment)."""
    from lie_regulator_ros.bag.replay import replay
    try:
        count = replay(args.bag, rate=args.rate, topics=args.topics, loop=args.loop,
                       publish_clock=not args.no_clock, clock_frequency=args.clock_frequency,
                       wait_for_subscribers=args.wait, timeout=args.duration)
    except (BagError, OSError, ValueError) as err:
        print(f'lie-regulator replay: error: {err}', file=sys.stderr)
        return 1
    print(f'replayed {count} messages')
    return 0


def add_subcommands(subparsers: Any) -> None:
    """
    Register ``bag-info``, ``replay`` and ``bag-recover`` on an argparse subparsers object.

    Each subparser gets ``handler`` (and ``func``) defaults set to its handler.
    """
    info = subparsers.add_parser(
        'bag-info', help='summarise a bag (like ros2 bag info)',
        description='Summarise a bag directory or a bare .mcap file (like ros2 bag info).')
    info.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')
    info.add_argument('--json', action='store_true', help='print the summary as JSON')
    info.set_defaults(handler=cmd_bag_info, func=cmd_bag_info)

    play = subparsers.add_parser(
        'replay', help='republish a bag with its timing and /clock',
        description='Republish the recorded messages (raw) with their original relative '
                    'timing scaled by --rate, publishing /clock from the log times.')
    play.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')
    play.add_argument('--rate', type=_positive_float, default=1.0,
                      help='playback speed factor (> 0, default 1)')
    play.add_argument('--topics', nargs='+', metavar='TOPIC', help='only these topics')
    play.add_argument('--loop', action='store_true', help='start over at the end')
    play.add_argument('--no-clock', action='store_true', help='do not publish /clock')
    play.add_argument('--clock-frequency', type=_non_negative_float, default=100.0,
                      help='Hz of /clock updates between messages (default 100)')
    play.add_argument('--wait', type=_non_negative_float, default=1.0,
                      help='seconds to wait for subscribers before playing (default 1)')
    play.add_argument('--duration', type=_positive_float, default=None,
                      help='stop after this many wall seconds')
    play.set_defaults(handler=cmd_replay, func=cmd_replay)

    recover = subparsers.add_parser(
        'bag-recover', help='repair a bag after a crash (summary, metadata.yaml)',
        description='Rebuild a valid MCAP (summary, indexes) from an unclosed or truncated '
                    'file, keeping every complete chunk, and regenerate metadata.yaml.')
    recover.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')
    recover.add_argument('--compression', choices=sorted(COMPRESSIONS), default='zstd',
                         help='chunk compression of rewritten files (default zstd)')
    recover.add_argument('--keep-backup', action='store_true',
                         help='keep each rewritten original as <file>.mcap.bak')
    recover.set_defaults(handler=cmd_bag_recover, func=cmd_bag_recover)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run one bag subcommand standalone; ``argv`` excludes the program name."""
    parser = argparse.ArgumentParser(prog='lie-regulator', description='Bag tools.')
    add_subcommands(parser.add_subparsers(dest='command', required=True))
    args = parser.parse_args(argv)
    return args.handler(args)


if __name__ == '__main__':
    sys.exit(main())
