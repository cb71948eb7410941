"""The range of every number a user gives on the command line, checked before any command runs.

:data:`RANGES` is the one table: option → :class:`Range`. :func:`check_ranges` walks
the parsed arguments of every subcommand right after argparse, so an out-of-range
value is a :class:`~calib.errors.HexcalError` naming the option, its range and unit
(exit 1) before a file is read or a folder touched. ``docs/conventions.md`` §20
prints the same table (:func:`ranges_markdown`; a test compares them), and
``tests/test_ranges.py`` walks every entry and checks that every numeric option of
the parser has one.

The bounds are what the quantity can physically be, not what is advisable:
advice belongs to the verdict and the design's warnings.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Iterable

from calib.errors import HexcalError


@dataclasses.dataclass(frozen=True)
class Range:
    """An interval of allowed values.

    Attributes
    ----------
    low, high : float
        Bounds (``±inf``: none).
    unit : str
    low_open : bool
        ``low`` itself is excluded (a length that must be positive).
    integer : bool
        Whole numbers only.
    why : str
        What the bound stands for (printed with a refusal).
    """

    low: float
    high: float = math.inf
    unit: str = ""
    low_open: bool = False
    integer: bool = False
    why: str = ""

    def holds(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        return math.isfinite(value) and not (self.integer and value != int(value)) and above and value <= self.high

    def text(self) -> str:
        """``> 0 µm``, ``0 … 1000 µm``, ``whole number ≥ 1``."""
        unit = f" {self.unit}" if self.unit else ""
        kind = "whole number " if self.integer else ""
        if math.isinf(self.high):
            return f"{kind}{'>' if self.low_open else '≥'} {self.low:g}{unit}"
        if self.low_open:
            return f"{kind}> {self.low:g} and ≤ {self.high:g}{unit}"
        return f"{kind}{self.low:g} … {self.high:g}{unit}"


#: Option → its range. Every option of a ``type`` that is a number (or a list of them) is here.
RANGES: dict[str, Range] = {
    "--backlash": Range(0.0, 1000.0, "µm", why="lost motion per leg"),
    "--circles": Range(1, 100, integer=True, why="circles a ballbar plan holds"),
    "--radius-mm": Range(25.0, 1000.0, "mm", why="a ballbar's length (ISO 230-4's bars: 50–600 mm)"),
    "--feed-mm-per-min": Range(0.0, 1e5, "mm/min", low_open=True, why="the ballbar circles' feed"),
    "--drift-um-per-hour": Range(0.0, 1000.0, "µm/h", why="a leg's declared thermal stability"),
    "--flatness": Range(0.0, 1000.0, "µm", why="the table's flatness P-V"),
    "--heights": Range(-1000.0, 1000.0, "mm", why="each table height about home, within any leg's reach"),
    "--indicator-noise": Range(0.0, 1000.0, "µm", why="a reading's noise σ"),
    "--indicator-resolution": Range(0.0, 1000.0, "µm", why="a reading's quantum"),
    "--joint-limit": Range(0.0, 90.0, "degrees", low_open=True, why="a joint's half cone angle"),
    "--joint-offset-um": Range(0.0, 1000.0, "µm", why="a universal joint's axis offset, 1σ"),
    "--lead-pitch-mm": Range(0.0, 1000.0, "mm", low_open=True, why="a screw's lead"),
    "--leg-stiffness-n-per-um": Range(0.0, 1e6, "N/µm", low_open=True, why="a leg's axial stiffness"),
    "--payload-com-mm": Range(-1e4, 1e4, "mm", why="each coordinate of the payload's centre of mass in {P}"),
    "--payload-kg": Range(0.0, 1e5, "kg", why="the mass the legs carry"),
    "--lead-periodic-um": Range(0.0, 1000.0, "µm", why="a screw's travel tolerance within one revolution"),
    "--lead-ppm": Range(0.0, 10000.0, "ppm", why="a screw's lead accuracy"),
    "--lost-motion": Range(0.0, 1000.0, "µm", why="the backlash left in the data"),
    "--per-plane": Range(2, 100000, integer=True, why="a plane needs two configurations (its held value is unknown)"),
    "--planes": Range(1, 1000, integer=True, why="constraint planes"),
    # checked by its own parser (port_number) as it is read; listed for the table
    "--port": Range(0, 65535, integer=True, why="a TCP port (0: any free port)"),
    "--runs": Range(1, 1000000, integer=True, why="runs per cell"),
    "--seed": Range(0, 2**63 - 1, integer=True, why="numpy's seeds are non-negative"),
    "--sessions": Range(1, math.inf, integer=True, why="clients served"),
    "--span": Range(0.0, 1000.0, "mm", low_open=True, why="planes spread over ±SPAN"),
    "--table-size": Range(0.0, 10000.0, "mm", low_open=True, why="the table's side"),
    "--tilt": Range(0.0, 0.5, "rad", why="C3's held tilt (0.5 rad is beyond any hexapod's joints)"),
    "--timeout": Range(0.0, math.inf, "s", low_open=True, why="a run's time limit"),
    "--tolerance-um": Range(0.0, 1e6, "µm", low_open=True, why="the accuracy a calibration must reach"),
    "--tool-length-mm": Range(0.0, 2000.0, "mm", why="the tool beyond the probe ball"),
    "--travel": Range(0.0, 1000.0, "mm", low_open=True, why="the indicator's plunger travel"),
    "--worker-timeout": Range(0.0, math.inf, "s", low_open=True, why="the wait for a worker"),
    "--workers": Range(1, 100000, integer=True, why="local processes"),
    "--working-period-h": Range(0.0, 1000.0, "h", why="the working period the statement holds over"),
    # checked by its own parser (Workspace.parse) as it is read; listed for the table
    "--workspace": Range(0.0, math.inf, "mm (TILT in rad, ≥ 0)", low_open=True, why="each half extent HX, HY, HZ"),
}
#: Options whose own argparse type already checks the range (the table documents them all the same).
CHECKED_BY_TYPE = ("--port", "--workspace", "--payload-com-mm")


def _numbers(value: object) -> Iterable[float]:
    if isinstance(value, (list, tuple)):
        for item in value:
            yield from _numbers(item)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        yield value


def numeric_actions(parser: argparse.ArgumentParser, path: str = "") -> Iterable[tuple[str, argparse.Action]]:
    """(command path, action) of every option with a ``type`` in ``parser`` (at ``path``) and its subcommands."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from numeric_actions(sub, f"{path} {name}".strip())
        elif action.option_strings and action.type is not None:
            yield path, action


def check_value(option: str, value: object) -> None:
    """Raise :class:`HexcalError` unless every number in ``value`` is within ``option``'s range."""
    allowed = RANGES.get(option)
    if allowed is None or option in CHECKED_BY_TYPE:
        return
    for number in _numbers(value):
        if not allowed.holds(float(number)):
            raise HexcalError(
                f"{option} {number:g}: expected {allowed.text()}" + (f" ({allowed.why})" if allowed.why else "")
            )


def check_ranges(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Check every numeric option ``args`` holds (a value the user gave, or a default) against :data:`RANGES`: the
    options of the subcommand ``args`` was parsed for (the chain of chosen subparsers)."""
    current: argparse.ArgumentParser | None = parser
    while current is not None:
        following = None
        for action in current._actions:
            if isinstance(action, argparse._SubParsersAction):
                following = action.choices.get(getattr(args, action.dest, None) or "")
            elif action.option_strings and action.type is not None and getattr(args, action.dest, None) is not None:
                check_value(action.option_strings[-1], getattr(args, action.dest))
        current = following


def ranges_markdown() -> str:
    """The table of ``docs/conventions.md`` §20: option, range, unit, what it is."""
    lines = ["| option | range | what the bound stands for |", "|---|---|---|"]
    for option in sorted(RANGES):
        allowed = RANGES[option]
        lines.append(f"| `{option}` | {allowed.text()} | {allowed.why} |")
    return "\n".join(lines) + "\n"
