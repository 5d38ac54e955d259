"""Placeholder until issue 4/5: `plant_node` entry point that only parses --help."""

import argparse
import sys


def main(argv=None):
    """Parse the command line; the real plant_node replaces this module."""
    parser = argparse.ArgumentParser(
        prog='plant_node',
        description='plant_node of lie_regulator_ros (placeholder until issue 4/5).')
    parser.add_argument('ros_args', nargs='*', help='arguments for ROS (ignored)')
    parser.parse_args(argv)
    print('plant_node: placeholder, not implemented yet (issue 4/5)', file=sys.stderr)
    return 1


if __name__ == '__main__':
    sys.exit(main())
