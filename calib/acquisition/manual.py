"""The operator-in-the-loop driver: the hardware protocol at a terminal, for a machine with no link yet.

For each move the terminal shows the leg targets (the waypoints of the
approach), and waits for the operator to confirm the move; for each reading it
asks for the indicator values, checks them (numbers, within the travel) and
asks again on a typo. The procedure's constraint-motion generator shows the
deviation from the set readings and the correction it commands; accepted rows
go to the measurement file at once, so a session can be interrupted (``q`` or
Ctrl-C) and resumed (``--resume``) without losing a row.

What is recorded is what the operator types: after each move the terminal
asks for the six encoder readings the controller shows (Enter takes the last
target, i.e. a controller without following error), and for the indicator
readings. Values are shown at the encoder's resolution (0.1 µm: 4 decimals in mm).
Encoder readings are typed as the prompt shows them (``a, b, c, …``), or apart by
spaces or ``;`` (a comma inside a value is then a decimal comma): :func:`encoder_values`.

Lines the operator (or a script) can rely on::

    MOVE <n> waypoint(s), feed <f> mm/s
      TARGET dq = [<6 numbers>]          (one line per waypoint, mm, in order)
    confirm the move [Enter = done, s = skip this configuration, q = quit]:
    READ encoders dq1..dq6 (mm) [Enter = <6 numbers>]:
    READ indicator <k> of <m> (mm, 0–<travel>; x = saturated):
"""

from __future__ import annotations

import math
import re
import sys
from typing import IO

import numpy as np

from calib import defaults
from calib.acquisition.hardware import DEFAULT_FEED_RATE, IndicatorReadings, MoveRefused, MoveResult
from calib.errors import HexcalError


def encoder_values(answer: str) -> list[str] | None:
    """The values of a typed line of encoder readings, as text; None where a comma's role cannot be told.

    The prompt shows the targets as ``a, b, c, …``: a comma beside a space (or at either end of the line)
    separates values, as do spaces and ``;``. A comma inside a value (``12,5``) is a decimal comma
    when the values are apart otherwise (six of them), and a separator when nothing else parts them
    (``1,2,3,4,5,6``); a line with both kinds cannot be read either way without guessing.
    """
    parts = re.sub(r",(?=\s|$)|(?<=\s),|^,", " ", answer).replace(";", " ").split()
    if len(parts) == 6:
        return [part.replace(",", ".") for part in parts]
    if len(parts) == 1:
        return parts[0].split(",")
    return None if any("," in part for part in parts) else parts


class OperatorQuit(KeyboardInterrupt):
    """The operator asked to stop (rows so far are kept)."""


class ManualMachine:
    """A :class:`calib.acquisition.hardware.Machine` whose moves and readings come from a person at a terminal.

    Parameters
    ----------
    travel : float, mm, optional
        Indicator travel, for checking typed readings (default: the default sensing's).
    stdin, stdout : text streams
    encoder_resolution : float, mm, optional
        The controller's encoder quantum: values are shown to it (default: the default sensing's).
    """

    def __init__(
        self,
        travel: float | None = None,
        stdin: IO[str] | None = None,
        stdout: IO[str] | None = None,
        *,
        encoder_resolution: float | None = None,
    ) -> None:
        sensing = defaults.sensing()
        self.travel = float(sensing.indicator_travel if travel is None else travel)
        encoder_resolution = sensing.encoder_resolution if encoder_resolution is None else encoder_resolution
        self.stdin = stdin or sys.stdin
        self.stdout = stdout or sys.stdout
        self.mount = "probe"
        if not encoder_resolution > 0.0:
            raise HexcalError(f"encoder_resolution: expected a positive resolution in mm, got {encoder_resolution}")
        self.encoder_resolution = float(encoder_resolution)
        self.decimals = max(0, math.ceil(-math.log10(self.encoder_resolution) - 1e-9))
        self.target = np.zeros(6)
        self.encoders: np.ndarray | None = np.zeros(6)  # None: moved since the last reading

    def _mm(self, values: np.ndarray) -> str:
        return "[" + ", ".join(f"{float(v):.{self.decimals}f}" for v in values) + "]"

    def _say(self, text: str) -> None:
        print(text, file=self.stdout, flush=True)

    def _ask(self, prompt: str) -> str:
        print(prompt, end="", file=self.stdout, flush=True)
        line = self.stdin.readline()
        if not line:
            raise OperatorQuit("end of input")
        answer = line.strip()
        if answer.lower() in ("q", "quit"):
            raise OperatorQuit("the operator stopped the session")
        return answer

    # -- operator steps
    def set_table(self, height: float, centre: tuple[float, float] | None = None) -> None:
        where = "" if centre is None else f", centred at ({centre[0]:.1f}, {centre[1]:.1f}) mm"
        self._say(f"OPERATOR put the table top at {height:g} mm in the table frame{where}")
        self._ask("press Enter when the table is in place: ")

    def place_reference(self, name: str, level: float = 0.0) -> None:
        self._say(f"OPERATOR put the set-up's reference {name} in place, at {level:g} mm along its normal")
        self._ask("press Enter when it is in place: ")

    def mount_indicators(self, mount: str) -> None:
        self.mount = mount
        names = {"probe": "the single indicator (probe)", "fixture": "the three-indicator fixture"}
        self._say(f"OPERATOR mount {names.get(mount, f'the {mount} indicator')}")
        self._ask("press Enter when mounted: ")

    # -- the protocol
    def move_legs(self, path: np.ndarray, feed_rate: float = DEFAULT_FEED_RATE) -> MoveResult:
        path = np.atleast_2d(np.asarray(path, dtype=float))
        self._say(f"MOVE {len(path)} waypoint(s), feed {feed_rate:g} mm/s, in this order:")
        self._say("\n".join("  TARGET dq = " + self._mm(waypoint) for waypoint in path))
        if self._ask("confirm the move [Enter = done, s = skip this configuration, q = quit]: ").lower() == "s":
            raise MoveRefused("move refused: the operator skipped it")
        self.target = np.round(path[-1] / self.encoder_resolution) * self.encoder_resolution
        self.encoders = None
        return MoveResult(True, 0.0, self.target.copy(), "confirmed by the operator")

    def read_encoders(self) -> np.ndarray:
        """The encoder readings the operator reads off the controller (asked once per move)."""
        if self.encoders is None:
            self.encoders = self._ask_encoders()
        return self.encoders.copy()

    def _ask_encoders(self) -> np.ndarray:
        while True:
            answer = self._ask(f"READ encoders dq1..dq6 (mm) [Enter = {self._mm(self.target)[1:-1]}]: ")
            if not answer:
                return self.target.copy()
            parts = encoder_values(answer)
            if parts is None:
                self._say(
                    f"  could not read {answer!r}: a comma between numbers with no space after it is a decimal "
                    "comma when the values are apart, a separator when they are not; separate the six values "
                    "with ', ' (as shown), spaces or ';'"
                )
                continue
            try:
                values = np.array([float(v) for v in parts])
            except ValueError:
                self._say(f"  could not read {answer!r}: type six numbers in mm, or Enter for the targets")
                continue
            if values.shape == (6,) and np.all(np.isfinite(values)):
                return values
            self._say(f"  expected six finite numbers (dq1..dq6, mm), got {len(values)}: type them again")

    def read_indicators(self) -> IndicatorReadings:
        count = 3 if self.mount == "fixture" else 1
        values, flags = zip(*(self._ask_indicator(k, count) for k in range(count)), strict=True)
        return IndicatorReadings(np.array(values), np.array(flags))

    def _ask_indicator(self, k: int, count: int) -> tuple[float, bool]:
        """Indicator ``k``'s reading, mm, and whether it is within the travel (``x``: saturated), asked until valid."""
        while True:
            answer = self._ask(f"READ indicator {k + 1} of {count} (mm, 0–{self.travel:g}; x = saturated): ")
            if answer.lower() == "x":
                return 0.0, False
            try:
                value = float(answer.replace(",", "."))
            except ValueError:
                self._say(f"  could not read {answer!r}: type the reading in mm, e.g. 12.503")
                continue
            if np.isfinite(value) and 0.0 <= value <= self.travel:
                return value, True
            self._say(
                f"  {answer} mm is outside the travel [0, {self.travel:g}] mm: type it again, "
                "or x if the indicator is saturated"
            )

    def log_event(self, text: str, level: str = "INFO") -> None:
        self._say(f"{'NOTE' if level == 'INFO' else level} {text}")

    def clock(self) -> None:
        """None: the operator reads no machine time off the controller (the procedure records the wall clock)."""

    def close(self) -> None:
        """Nothing to release: the terminal is the operator's."""
