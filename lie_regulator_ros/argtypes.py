"""Argparse value types and the standalone runner shared by the command-line tools."""

import argparse
import math
from typing import Any, Callable, Optional, Sequence


def positive_float(text: str) -> float:
    """Parse a finite number > 0."""
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f'{text!r} must be a finite number > 0')
    return value


def non_negative_float(text: str) -> float:
    """Parse a finite number >= 0."""
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f'{text!r} must be a finite number >= 0')
    return value


def positive_int(text: str) -> int:
    """Parse an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not an integer') from None
    if value < 1:
        raise argparse.ArgumentTypeError(f'{text!r} must be >= 1')
    return value


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'{text!r} must be finite')
    return value


def run_subcommands(description: str, register: Callable[[Any], None],
                    argv: Optional[Sequence[str]] = None) -> int:
    """
    Run one subcommand standalone: `register(subparsers)` adds them, `argv` picks one.

    Each subcommand's parser has a ``handler`` default (its function of the parsed
    arguments, returning the exit code), as ``lie-regulator`` registers them.
    """
    parser = argparse.ArgumentParser(prog='lie-regulator', description=description)
    register(parser.add_subparsers(dest='command', required=True))
    args = parser.parse_args(argv)
    return args.handler(args)
