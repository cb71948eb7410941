"""What every command shares: exit statuses, progress, parsing of list options, the default sensing in µm."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TextIO

from calib import defaults
from calib.errors import HexcalError
from calib.files import json_text

EXIT_OK = 0
EXIT_USER_ERROR = 1
EXIT_USAGE = 2
EXIT_INTERNAL_ERROR = 3
EXIT_REFUSED = 4
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143
#: Every exit status of ``hexcal`` and what it means (the README's table; tests/test_exit_statuses.py holds each).
EXIT_STATUSES = {
    EXIT_OK: "success",
    EXIT_USER_ERROR: "bad input: a file, an option's value or a request that cannot be used (the message names it)",
    EXIT_USAGE: "usage: an unknown option or a missing argument (argparse's message)",
    EXIT_INTERNAL_ERROR: "internal error: a bug in hexcal (--debug shows the traceback)",
    EXIT_REFUSED: "refused: the calibration ran, but the data cannot support it (the verdict says why)",
    EXIT_INTERRUPTED: "interrupted (Ctrl-C); the message says what the run folder holds",
    EXIT_TERMINATED: "terminated (SIGTERM); the message says what the run folder holds",
}


#: Where ``--json`` output goes: the real standard output (text output is on standard error meanwhile).
_json_streams: list[TextIO] = []


def add_json_option(parser: argparse.ArgumentParser, what: str = "the result") -> None:
    """``--json``: print ``what`` as one JSON object on standard output, with the keys of the files written."""
    parser.add_argument(
        "--json", action="store_true", help=f"print {what} as a JSON object (text output goes to standard error)"
    )


@contextlib.contextmanager
def json_mode(enabled: bool) -> Iterator[None]:
    """With ``--json``: everything a command prints goes to standard error, except :func:`print_json`'s object."""
    if not enabled:
        yield
        return
    _json_streams.append(sys.stdout)
    try:
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        _json_streams.pop()


def print_json(data: object) -> None:
    """A command's result as one JSON object on standard output."""
    stream = _json_streams[-1] if _json_streams else sys.stdout
    stream.write(json_text(data))
    stream.flush()


def print_json_file(path: Path) -> None:
    """With ``--json``: a JSON file the command wrote (e.g. a run's ``summary.json``), as it is."""
    print_json(json.loads(Path(path).read_text(encoding="utf-8")))


def progress_printer(enabled: bool) -> Callable[[str], None]:
    """A progress callback: one indented line on standard error per step (or nothing)."""

    def show(line: str) -> None:
        if enabled:
            print(f"  {line}", file=sys.stderr, flush=True)

    return show


def print_next_steps(folder: Path, count: int = 2) -> None:
    """The first steps after a run (the report lists them all under "Next steps")."""
    from calib.run.advice import next_steps

    for step in next_steps(folder)[:count]:
        print(f"  next: {step}")


def warn(messages: Iterable[str]) -> None:
    """Print each message as ``hexcal: warning: …`` on standard error."""
    for message in messages:
        print(f"hexcal: warning: {message}", file=sys.stderr)


def csv_list(text: str) -> list[str]:
    return [item.strip() for item in text.split(",") if item.strip()]


def float_list(text: str) -> list[float]:
    try:
        return [float(item) for item in csv_list(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def port_number(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a TCP port number, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port from 0 to 65535 (0: any free port), got {port}")
    return port


def sensing_um(name: str) -> float:
    """A field of the default sensing (:mod:`calib.defaults`), in µm: the default of a µm option."""
    return getattr(defaults.sensing(), name) * 1e3


def workspace_spec(text: str) -> tuple[float, ...]:
    """``--workspace HX,HY,HZ[,TILT]`` (mm, rad) → its numbers, checked as a workspace."""
    from calib.machine.workspace import Workspace

    try:
        workspace = Workspace.parse(text)
    except HexcalError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return (*workspace.half_extent, workspace.tilt)


def add_accuracy_options(parser: argparse.ArgumentParser, accept: bool = True) -> None:
    """The options of an accuracy statement and its verdict: tolerance, declared lead, workspace (and --accept)."""
    parser.add_argument(
        "--tolerance-um",
        type=float,
        help=f"accuracy a calibration must reach over the workspace, µm (default {sensing_um('tolerance'):g})",
    )
    parser.add_argument(
        "--lead-ppm",
        type=float,
        help=f"declared lead accuracy of the legs' screws, ppm over 300 mm at 2σ (default "
        f"{defaults.sensing().lead_ppm:g}: ISO 3408-3 class P3)",
    )
    parser.add_argument(
        "--lead-periodic-um",
        type=float,
        help=f"declared travel tolerance of the screws within one revolution (v2πp), µm (default "
        f"{sensing_um('lead_periodic'):g}: class P3)",
    )
    parser.add_argument(
        "--workspace",
        type=workspace_spec,
        metavar="HX,HY,HZ[,TILT]",
        help="where accuracy is claimed: ± mm about the tool's home position, tilt in rad (default 150,150,100,0.1)",
    )
    if accept:  # the fit's options: a design has no fit
        parser.add_argument(
            "--drift-um-per-hour",
            type=float,
            help=f"declared thermal stability of each leg during the run, µm/h: a drift within it is no model "
            f"error (default {sensing_um('thermal_drift'):g}: a shop held to ±0.5 K/h)",
        )
        parser.add_argument(
            "--accept",
            action="store_true",
            help="write calibrated.toml even when the fit is refused (its header says why)",
        )


class Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Help text with every option's default: argparse's ``(default: …)``, or the help's own words where the
    default is "none" (an option that is off, or taken from elsewhere, says so itself)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default is None or "default" in (action.help or "").lower():
            return action.help or ""
        return super()._get_help_string(action)


#: What each extra of the package brings, by the modules a command needs from it.
EXTRAS = {"testbed": ("mujoco", "rerun", "pyarrow"), "cluster": ("dask", "distributed")}


def require_extra(extra: str, command: str) -> None:
    """Raise a :class:`HexcalError` naming the extra to install when ``command`` needs one that is missing."""
    import importlib.util

    missing = []
    for module in EXTRAS[extra]:
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            missing.append(module)
    if missing:
        raise HexcalError(
            f"{command} needs hexcal's {extra} ({', '.join(missing)} not installed): "
            f"pip install 'hexcal[{extra}]' (from a clone: pip install '.[{extra}]')"
        )


def plate_alias(args: argparse.Namespace, *, constraint_option: bool = True) -> None:
    """``--setup plate`` is ``--constraint C1`` and ``--setup plate-3`` is ``--constraint C3``: the plate's own run.

    Rewrites ``args`` so the command runs the plate (``setup`` None, ``constraint`` set where the command takes
    one and ``constraint_option``: a driver run's comes from its design); a ``--constraint`` that says otherwise
    is refused naming both.
    """
    from calib.setup.references import PLATE_CONSTRAINTS

    constraint = PLATE_CONSTRAINTS.get(getattr(args, "setup", None) or "")
    if constraint is None:
        return
    given = getattr(args, "constraint", None)
    if given is not None and given.upper() != constraint:
        raise HexcalError(
            f"--setup {args.setup} is --constraint {constraint}, not --constraint {given}: give one of them"
        )
    if constraint_option and hasattr(args, "constraint"):
        args.constraint = constraint
    args.setup = None
