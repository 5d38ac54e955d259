"""
The ROS-free ``lie-regulator`` bag subcommands: ``bag-info`` and ``bag-recover``.

They read and repair bag files only, so they sit in the storage layer and run without a ROS
installation. The subcommands that need rclpy (``replay``, ``plot``, ``replay-regulator``)
are in :mod:`lie_regulator_ros.tools.bag_cli`, which registers these two as well, in the
order ``lie-regulator --help`` lists them.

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

from lie_regulator_ros.argtypes import run_subcommands
from lie_regulator_ros.bag.info import bag_info
from lie_regulator_ros.bag.info import format_bag_info
from lie_regulator_ros.bag.reader import BagError
from lie_regulator_ros.bag.recover import recover_bag
from lie_regulator_ros.bag.writer import COMPRESSIONS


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
    try:
        report = recover_bag(args.bag, compression=args.compression,
                             keep_backup=args.keep_backup)
    except (BagError, OSError, ValueError) as err:
        print(f'lie-regulator bag-recover: error: {err}', file=sys.stderr)
        return 1
    print(report.summary())
    return 0


def add_bag_info(subparsers: Any) -> None:
    """Register ``bag-info`` on an argparse subparsers object."""
    info = subparsers.add_parser(
        'bag-info', help='summarise a bag (like ros2 bag info)',
        description='Summarise a bag directory or a bare .mcap file (like ros2 bag info).')
    info.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')
    info.add_argument('--json', action='store_true', help='print the summary as JSON')
    info.set_defaults(handler=cmd_bag_info, func=cmd_bag_info)


def add_bag_recover(subparsers: Any) -> None:
    """Register ``bag-recover`` on an argparse subparsers object."""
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


def add_subcommands(subparsers: Any) -> None:
    """
    Register ``bag-info`` and ``bag-recover`` on an argparse subparsers object.

    Each subparser gets ``handler`` (and ``func``) defaults set to its handler.
    """
    add_bag_info(subparsers)
    add_bag_recover(subparsers)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run one of these subcommands standalone; ``argv`` excludes the program name."""
    return run_subcommands('Bag storage tools.', add_subcommands, argv)


if __name__ == '__main__':
    sys.exit(main())
