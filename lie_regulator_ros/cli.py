"""Placeholder until issue 4/5: the `lie-regulator` simulator command, --help only."""

import argparse
import sys


def main(argv=None):
    """Parse the command line; the real simulator CLI replaces this module."""
    parser = argparse.ArgumentParser(
        prog='lie-regulator',
        description='Simulator CLI of lie_regulator_ros (placeholder until issue 4/5).')
    parser.add_argument('command', nargs='?', help='subcommand, e.g. demo')
    parser.add_argument('args', nargs='*', help='arguments of the subcommand')
    parser.parse_args(argv)
    print('lie-regulator: placeholder, the simulator CLI is not implemented yet '
          '(issue 4/5)', file=sys.stderr)
    return 1


if __name__ == '__main__':
    sys.exit(main())
