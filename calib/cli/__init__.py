"""The ``hexcal`` command line, one module per group of commands.

Every user error (a bad file, an out-of-range number, an unreachable request)
is printed as one message per problem naming the input, without a traceback.
Exit statuses (:data:`~calib.cli.common.EXIT_STATUSES`, the README's table): 0
success, 1 bad input, 2 usage, 3 internal error (``--debug`` for the traceback),
4 refused (the data cannot support the calibration asked for; for ``validate --ballbar … --plan``, a
circle outside its band or not measured), 130 Ctrl-C, 143 SIGTERM.

- :mod:`~calib.cli.common` — shared options, settings and the exit statuses;
- :mod:`~calib.cli.ranges` — the one table of every numeric option's range;
- :mod:`~calib.cli.machine` — ``machine`` (show, check, tie, import, export): files and LinuxCNC;
- :mod:`~calib.cli.design` — ``design``, ``observe`` and ``setup``: configurations and set-ups;
- :mod:`~calib.cli.commission` — ``commission`` on a real machine (driver, manual) or a virtual one;
- :mod:`~calib.cli.run_settings` — a commission run's settings: options, a design or resumed run, the defaults;
- :mod:`~calib.cli.identify` — ``identify``, ``validate`` and ``report`` on the files a user keeps;
- :mod:`~calib.cli.virtual` — ``serve-virtual``, ``study``, ``replay``: the one module reaching ``testbed``.

Layer 8, the top: may import the calibration core only; :mod:`calib.cli.virtual`, the
virtual-commands entry, imports ``testbed`` inside its commands. Each command
module imports what a command does inside its handler, so building the parser
loads no scientific library beyond numpy (``tests/test_project.py`` checks it).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import logging
import os
import signal
import sys
import threading
from collections.abc import Iterator, Sequence

import numpy as np

from calib.acquisition.hardware import HardwareError
from calib.cli import commission, design, identify, machine, virtual
from calib.cli.common import (
    EXIT_INTERNAL_ERROR,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_STATUSES,
    EXIT_TERMINATED,
    EXIT_USAGE,
    EXIT_USER_ERROR,
    Parser,
    json_mode,
)
from calib.cli.ranges import check_ranges
from calib.errors import HexcalError
from calib.run.folder import Terminated

__all__ = [
    "EXIT_INTERNAL_ERROR",
    "EXIT_OK",
    "EXIT_REFUSED",
    "EXIT_STATUSES",
    "EXIT_USAGE",
    "EXIT_USER_ERROR",
    "build_parser",
    "main",
]


class _Version(argparse.Action):
    """``--version``, the installed package's, looked up only when asked (importlib.metadata is slow to import)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS, **kwargs) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        from importlib.metadata import PackageNotFoundError, version

        try:
            print(f"hexcal {version('hexcal')}")
        except PackageNotFoundError:  # run from a source tree that was never installed
            print("hexcal unknown (not installed)")
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="hexcal",
        description="Kinematic calibration of hexapod machine tools with a surface plate and indicators.",
        formatter_class=argparse.HelpFormatter,  # the commands' parsers show every default (Formatter)
    )
    parser.add_argument("--version", action=_Version, help="show program's version number and exit")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress and details")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in (machine, design, commission, identify, virtual):
        module.add_parsers(commands)
    return parser


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM raises :class:`~calib.run.folder.Terminated` where the process is, so that every ``finally`` and
    every run folder's exit runs (the default action would end the process with nothing cleaned up)."""
    if threading.current_thread() is not threading.main_thread():  # signals can only be set from the main thread
        yield
        return

    def terminate(number, frame) -> None:
        raise Terminated(f"signal {number}")

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (:data:`EXIT_STATUSES`).

    Without ``argv`` (the ``hexcal`` console script, whose process ends when this returns) the heap is frozen
    on the way out: the interpreter's last garbage collection would otherwise walk every object numba and LLVM
    made (≈ 0.3 s of a ``hexcal machine show``) to free memory the process is about to give back. A caller
    that passes ``argv`` (a test, a program) keeps its collector as it was.
    """
    debug = False
    try:
        with _sigterm_as_interrupt():
            parser = build_parser()
            args = parser.parse_args(argv)
            debug = args.debug
            logging.basicConfig(
                level=logging.INFO if args.verbose else logging.WARNING,
                format="%(levelname)s %(name)s: %(message)s",
            )
            np.set_printoptions(suppress=True)
            check_ranges(parser, args)
            with json_mode(bool(getattr(args, "json", False))):
                return args.handler(args)
    except SystemExit as exit_:  # argparse: --help (0) or a usage error (2)
        return exit_.code if isinstance(exit_.code, int) else EXIT_USAGE
    except Terminated:
        print("hexcal: terminated", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        print("hexcal: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # the reader went away (e.g. `| head`): stop quietly, as other Unix tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except (HexcalError, OSError, HardwareError) as error:
        for line in str(error).splitlines() or [type(error).__name__]:
            print(f"hexcal: error: {line}", file=sys.stderr)
        return EXIT_USER_ERROR
    except Exception as error:
        if debug:
            raise
        print(
            f"hexcal: internal error: {type(error).__name__}: {error} (run with --debug for the traceback)",
            file=sys.stderr,
        )
        return EXIT_INTERNAL_ERROR
    finally:
        if argv is None:
            gc.freeze()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
