"""The ``hexcal`` command line, one module per group of commands.

Every user error (a bad file, an unreachable request, a solver that did not
converge) is printed as one message per problem naming the input, without a
traceback, and the command exits 1; anything else is an internal error (exit 3,
``--debug`` for the traceback).

May import the calibration core only; :mod:`calib.cli.virtual`, the
virtual-commands entry, imports ``testbed`` inside its commands.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Callable, Sequence

import numpy as np

from ..errors import HexcalError
from ..hardware import HardwareError
from . import commission, design, identify, machine, virtual
from .common import EXIT_INTERNAL_ERROR, EXIT_OK, EXIT_USER_ERROR, json_mode

__all__ = ["EXIT_INTERNAL_ERROR", "EXIT_OK", "EXIT_USER_ERROR", "build_parser", "main"]


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("hexcal")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hexcal",
        description="Kinematic calibration of hexapod machine tools with a surface plate and indicators.",
    )
    parser.add_argument("--version", action="version", version=f"hexcal {_version()}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress and details")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    machine.add_parsers(commands)
    design.add_parsers(commands)
    commission.add_parsers(commands)
    identify.add_parsers(commands)
    virtual.add_parsers(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    np.set_printoptions(suppress=True)
    handler: Callable[[argparse.Namespace], int] = args.handler
    try:
        with json_mode(bool(getattr(args, "json", False))):
            return handler(args)
    except KeyboardInterrupt:
        print("hexcal: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (e.g. `| head`): stop quietly, as other Unix tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except (HexcalError, OSError, HardwareError) as error:
        for line in str(error).splitlines() or [type(error).__name__]:
            print(f"hexcal: error: {line}", file=sys.stderr)
        return EXIT_USER_ERROR
    except Exception as error:
        if args.debug:
            raise
        print(
            f"hexcal: internal error: {type(error).__name__}: {error} (run with --debug for the traceback)",
            file=sys.stderr,
        )
        return EXIT_INTERNAL_ERROR


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
