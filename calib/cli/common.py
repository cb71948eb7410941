"""What every command shares: exit statuses, the parser and its help, ``--json``, progress, parsing of list options,
the default sensing in µm, the error budget and workspace of the options."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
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
    EXIT_REFUSED: "refused: the calibration ran, but the data cannot support it (the verdict says why); a ballbar "
    "check (`validate --ballbar … --plan`) found a circle outside its band",
    EXIT_INTERRUPTED: "interrupted (Ctrl-C); the message says what the run folder holds",
    EXIT_TERMINATED: "terminated (SIGTERM); the message says what the run folder holds",
}


class Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Help text with every option's default: argparse's ``(default: …)``, or the help's own words where the
    default is "none" (an option that is off, or taken from elsewhere, says so itself)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default is None or "default" in (action.help or "").lower():
            return action.help or ""
        return super()._get_help_string(action)


class Parser(argparse.ArgumentParser):
    """A command's parser: help that shows every option's default (:class:`Formatter`), and the function that runs
    the command (``handler``, stored as the parsed arguments' ``handler``). A subcommand's parser is one too."""

    def __init__(self, *args, handler: Callable[[argparse.Namespace], int] | None = None, **kwargs) -> None:
        kwargs.setdefault("formatter_class", Formatter)
        super().__init__(*args, **kwargs)
        if handler is not None:
            self.set_defaults(handler=handler)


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
    """With ``--json`` (:func:`json_mode`): a command's result as one JSON object on standard output; without,
    nothing (the command's text says it)."""
    if _json_streams:
        _json_streams[-1].write(json_text(data))
        _json_streams[-1].flush()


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


def workspace_of(spec: Sequence[float] | None):
    """The :class:`~calib.machine.workspace.Workspace` of a ``--workspace`` value (None: not given)."""
    from calib.machine.workspace import Workspace

    return Workspace(spec[:3], spec[3]) if spec else None


#: The options of an error budget: option → (the :class:`~calib.setup.budget.ErrorBudget` field, µm → mm or None).
BUDGET_OPTIONS = {
    "indicator_noise": ("indicator_noise", 1e-3),
    "indicator_resolution": ("indicator_resolution", 1e-3),
    "flatness": ("flatness", 1e-3),
    "lost_motion": ("lost_motion", 1e-3),
    "lead_ppm": ("lead_ppm", None),
    "lead_periodic_um": ("lead_periodic", 1e-3),
    "drift_um_per_hour": ("thermal_drift", 1e-3),
}


def error_budget(given: Mapping[str, object], options: Iterable[str] = tuple(BUDGET_OPTIONS), **fields):
    """The error budget of the ``options`` ``given`` holds (``vars(args)``, a run's settings; the others not None at
    the budget's defaults), and ``fields``."""
    from calib.setup.budget import ErrorBudget

    for option in options:
        field, scale = BUDGET_OPTIONS[option]
        value = given.get(option)
        if value is not None:
            fields[field] = value if scale is None else value * scale
    return ErrorBudget(**fields)


#: The options of the machine at use (:class:`~calib.estimation.use.UseConditions`): option → (field, scale to mm/h).
USE_OPTIONS = {
    "working_period_h": ("working_period_h", 1.0),
    "tool_length_mm": ("tool_length", 1.0),
    "joint_offset_um": ("joint_offset", 1e-3),
    "lead_pitch_mm": ("lead_pitch", 1.0),
}


def use_conditions(given: Mapping[str, object], lost_motion: float | None = None):
    """The machine at use the options ``given`` holds (``vars(args)``, a run's settings; the rest at their defaults):
    the working period, the tool, the joints, the screws' lead, the payload (``--payload-kg`` with its centre and the
    legs' stiffness), whether the controller compensates the play, and ``lost_motion`` (mm) where the run says it."""
    from calib.estimation.use import UseConditions
    from calib.machine.statics import Payload

    fields = {
        field: given[option] * scale for option, (field, scale) in USE_OPTIONS.items() if given.get(option) is not None
    }
    if lost_motion is not None:
        fields["lost_motion"] = lost_motion
    if given.get("no_play_compensation"):
        fields["compensate_play"] = False
    mass, centre, stiffness = (given.get(k) for k in ("payload_kg", "payload_com_mm", "leg_stiffness_n_per_um"))
    if (mass, centre, stiffness) != (None, None, None):
        if None in (mass, centre, stiffness):
            raise HexcalError(
                "--payload-kg, --payload-com-mm and --leg-stiffness-n-per-um: a payload is declared by all three "
                f"(given: mass {mass}, centre {centre}, stiffness {stiffness})"
            )
        fields["payload"] = Payload(float(mass), tuple(centre), float(stiffness))
    return UseConditions(**fields)


def _vector3(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(abs(v) <= 1e4 for v in values):
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in mm (three numbers within ±10000), got {text!r}")
    return values


def add_accuracy_options(
    parser: argparse.ArgumentParser, accept: bool = True, declare: bool = True, verdict: bool = True
) -> None:
    """The options of an accuracy statement and its verdict: tolerance (``verdict``), declared lead, workspace, the
    machine at use (``declare``: its joints, screws' lead and payload too) and --accept."""
    if verdict:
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
        "--working-period-h",
        type=float,
        help="how long after the calibration the statement holds, h: its thermal state over that period (default 1)",
    )
    parser.add_argument(
        "--tool-length-mm",
        type=float,
        help="the tool's tip beyond the probe ball along the spindle: the statement holds there too (default 100)",
    )
    parser.add_argument(
        "--no-play-compensation",
        action="store_true",
        default=None,
        help="the controller does not compensate the legs' play (default: it does, by each leg's lost motion as "
        "calibrated where every leg's was estimated: the machine file's [controller] backlash1…6, LinuxCNC BACKLASH)",
    )
    if declare:  # what is declared of a real machine (a virtual run declares its profile's)
        parser.add_argument(
            "--joint-offset-um",
            type=float,
            help="1σ of each universal joint's axis offset, µm (default 0: point joints)",
        )
        parser.add_argument(
            "--lead-pitch-mm", type=float, help="the screws' lead, mm: their periodic error's period (default 10)"
        )
        none = "(default: none, rigid legs)"
        parser.add_argument("--payload-kg", type=float, help=f"the mass on the legs (platform, spindle, tool) {none}")
        parser.add_argument(
            "--payload-com-mm", type=_vector3, metavar="X,Y,Z", help=f"its centre of mass in {{P}}, mm {none}"
        )
        parser.add_argument("--leg-stiffness-n-per-um", type=float, help=f"each leg's axial stiffness, N/µm {none}")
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


#: What each extra of the package brings, by the modules a command needs from it.
EXTRAS = {"testbed": ("mujoco", "rerun", "pyarrow"), "cluster": ("dask", "distributed")}


def require_extra(extra: str, command: str) -> None:
    """Raise a :class:`HexcalError` naming the extra to install when ``command`` needs one that is missing."""
    import importlib.util

    def found(module: str) -> bool:
        try:
            return importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            return False

    missing = [module for module in EXTRAS[extra] if not found(module)]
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
