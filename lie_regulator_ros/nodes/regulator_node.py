"""Placeholder until issue 4/5: `regulator_node` entry point that only parses --help."""

import argparse
import sys


def main(argv=None):
    """Parse the command line; the real regulator_node replaces this module."""
    parser = argparse.ArgumentParser(
        prog='regulator_node',
        description='regulator_node of lie_regulator_ros (placeholder until issue 4/5).')
    parser.add_argument('ros_args', nargs='*', help='arguments for ROS (ignored)')
    parser.parse_args(argv)
    print('regulator_node: placeholder, not implemented yet (issue 4/5)', file=sys.stderr)
    return 1


if __name__ == '__main__':
    sys.exit(main())
