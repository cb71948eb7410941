"""Measurement files: one row per accepted configuration, as a data logger writes them.

CSV with the header ``plane,config,dq1,dq2,dq3,dq4,dq5,dq6,ind1[,ind2,ind3]``:
encoder readings and indicator readings in mm (conventions §6: a reading increases as
the contact ball moves toward the table). Rows with the same ``plane`` share
the held coordinates; the first row of a plane is its touch-off. One indicator
column means the single probe (C1), three the fixture (C3).

hexcal's procedure adds optional columns: ``time_s``, the machine time of the
row in seconds (the machine's clock where it has one, else the wall clock from
the start of the session), so that residuals can be seen against time; and
``dir1..dir6``: the direction (+1 extending, −1 retracting) of each leg's last
move before the row was taken, on which side the leg's lost motion sits. A data
logger without them is read all the same; the identification then cannot
estimate backlash, nor show drift.

:class:`MeasurementWriter` appends and flushes a row as soon as it is
accepted, so an interrupted run keeps every accepted row.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from calib.errors import HexcalError
from calib.files import csv_number
from calib.machine.geometry import Geometry
from calib.setup.constraints import C1, C3, ConstraintOperator

DIRECTION_COLUMNS = tuple(f"dir{i}" for i in range(1, 7))
TIME_COLUMN = "time_s"
#: A set-up's rows end with these (optional; a file without them is the plate's).
SETUP_COLUMNS = ("reference", "mounting")


class MeasurementError(HexcalError):
    """A measurement file that cannot be used, with the row and column at fault."""


def columns_for(indicators: int, directions: bool = False, time: bool = False) -> tuple[str, ...]:
    """The header of a file: the directions last, so that a row ends in one (a cut row is then seen)."""
    columns = ("plane", "config", *(f"dq{i}" for i in range(1, 7)), *(f"ind{k}" for k in range(1, indicators + 1)))
    return columns + ((TIME_COLUMN,) if time else ()) + (DIRECTION_COLUMNS if directions else ())


@dataclasses.dataclass(frozen=True)
class Measurements:
    """Accepted configurations: plane labels, encoder readings, indicator readings.

    Attributes
    ----------
    plane : (n,) ndarray of int
    config : (n,) ndarray of int
    dq : (n, 6) ndarray, mm
    readings : (n, m) ndarray, mm
        m = 1 (probe, C1) or 3 (fixture, C3).
    directions : (n, 6) ndarray of int or None
        Each leg's last direction of motion (+1, −1), when the file has it.
    time : (n,) ndarray, s, or None
        Machine time of each row, when the file has it.
    reference, mounting : (n,) tuple of str, or None
        A set-up's rows (conventions §19): the reference each row touched and the mounting
        that touched it; ``plane`` is then the set-up's (touch, level) group. None: the plate
        and the probe (or the fixture), as every file before set-ups.
    """

    plane: np.ndarray
    config: np.ndarray
    dq: np.ndarray
    readings: np.ndarray
    directions: np.ndarray | None = None
    notes: tuple[str, ...] = ()
    time: np.ndarray | None = None
    reference: tuple[str, ...] | None = None
    mounting: tuple[str, ...] | None = None

    @property
    def operator(self) -> ConstraintOperator:
        """C1 for one indicator column, C3 for three."""
        return C1 if self.readings.shape[1] == 1 else C3

    def __len__(self) -> int:
        return len(self.plane)

    def validate(self, machine: Geometry, travel: float, source: str = "measurements") -> None:
        """Raise :class:`MeasurementError` unless the data can be identified from.

        Checks: every plane has at least two rows, readings within [0, travel],
        encoder readings within the machine's stroke.
        """
        if len(self) == 0:
            raise MeasurementError(f"{source}: no rows")
        labels, counts = np.unique(self.plane, return_counts=True)
        single = labels[counts < 2]
        if single.size:
            raise MeasurementError(
                f"{source}: plane(s) {single.tolist()} have a single row; a plane needs at least two "
                "configurations (the held value of each plane is unknown)"
            )
        lower, upper = machine.stroke
        for values, column, low, high, where in (
            (self.readings, "ind", 0.0, travel, f"indicator travel [0, {travel:g}] mm"),
            (self.dq, "dq", lower, upper, f"stroke [{lower:g}, {upper:g}] mm of machine '{machine.name}'"),
        ):
            outside = (values < low) | (values > high)
            if np.any(outside):
                row, c = np.argwhere(outside)[0]
                raise MeasurementError(
                    f"{source}: row {row + 1}, {column}{c + 1} = {values[row, c]:g} mm is outside the {where}"
                )


def read_measurements(path: str | os.PathLike[str]) -> Measurements:
    """Read and check a measurement CSV (header, numbers, finiteness, one row per configuration).

    A last line cut short (no line end, too few values or a value cut in the
    middle: a power cut while the row was written) is dropped, and said so in
    :attr:`Measurements.notes`; anything else malformed is an error.

    Raises
    ------
    MeasurementError
        Naming the file, row and column.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MeasurementError(f"{path}: no such measurement file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise MeasurementError(f"{path}: cannot read ({error})") from None
    body, tail = split_tail(text)
    rows = [row for row in csv.reader(io.StringIO(body)) if row and not row[0].startswith("#")]
    notes = []
    if tail and rows:
        if is_whole_row(tail, rows[0]):
            rows.append(next(csv.reader([tail])))
        else:
            notes.append(
                f"{path}: the last line {tail.strip()!r} is cut short (no line end: the run stopped while "
                "writing it); dropped"
            )
    if not rows:
        raise MeasurementError(f"{path}: empty file; expected the header {','.join(columns_for(1))}")
    header = tuple(c.strip() for c in rows[0])
    names: tuple[tuple[str, ...], tuple[str, ...]] | None = None
    if header[-2:] == SETUP_COLUMNS:  # a set-up's rows: the reference touched and the mounting touching it
        for r, row in enumerate(rows[1:]):
            if len(row) != len(header):
                raise MeasurementError(f"{path}: row {r + 1} has {len(row)} values, expected {len(header)}")
            if not (row[-2].strip() and row[-1].strip()):
                raise MeasurementError(f"{path}: row {r + 1}: columns reference and mounting must each name one")
        names = (tuple(row[-2].strip() for row in rows[1:]), tuple(row[-1].strip() for row in rows[1:]))
        rows = [row[:-2] for row in rows]
        header = header[:-2]
    directions = header[-6:] == DIRECTION_COLUMNS
    rest = header[:-6] if directions else header
    timed = bool(rest) and rest[-1] == TIME_COLUMN
    indicators = len(rest) - 8 - int(timed)
    if indicators not in (1, 3) or header != columns_for(indicators, directions, timed):
        missing = [c for c in columns_for(1 if indicators < 3 else 3) if c not in header]
        raise MeasurementError(
            f"{path}: expected the columns {','.join(columns_for(1))} (C1) or "
            f"{','.join(columns_for(3))} (C3), got {','.join(header)}" + (f"; missing {missing}" if missing else "")
        )
    values = np.empty((len(rows) - 1, len(header)))
    for r, row in enumerate(rows[1:]):
        if len(row) != len(header):
            raise MeasurementError(f"{path}: row {r + 1} has {len(row)} values, expected {len(header)}")
        for c, text in enumerate(row):
            try:
                values[r, c] = float(text)
            except ValueError:
                raise MeasurementError(
                    f"{path}: row {r + 1}, column {header[c]}: expected a number, got {text!r}"
                ) from None
            if not np.isfinite(values[r, c]):
                raise MeasurementError(f"{path}: row {r + 1}, column {header[c]}: expected a finite number")
    for c in (0, 1):
        if np.any(values[:, c] != np.round(values[:, c])):
            raise MeasurementError(f"{path}: column {header[c]} must hold whole numbers")
    first: dict[tuple[int, int], int] = {}  # each (plane, config)'s first row
    duplicates = [
        f"rows {first[key] + 1} and {r + 1} (plane {key[0]}, config {key[1]})"
        for r, key in enumerate((int(p), int(c)) for p, c in values[:, :2])
        if first.setdefault(key, r) != r
    ]
    if duplicates:
        raise MeasurementError(
            f"{path}: a configuration appears more than once: {'; '.join(duplicates[:5])}"
            + (f" and {len(duplicates) - 5} more" if len(duplicates) > 5 else "")
            + "; keep one row per (plane, config)"
        )
    # machine time only goes forward: a negative or earlier time is a mixed-up or edited file
    times = values[:, 8 + indicators] if timed else np.zeros(0)
    negative = np.flatnonzero(times < 0.0)
    if negative.size:
        raise MeasurementError(
            f"{path}: row {negative[0] + 1}, column {TIME_COLUMN} = {times[negative[0]]:g} s: expected a machine "
            "time ≥ 0"
        )
    back = np.flatnonzero(np.diff(times) < 0.0)
    if back.size:
        r = back[0] + 1
        raise MeasurementError(
            f"{path}: row {r + 1}, column {TIME_COLUMN} = {times[r]:g} s is earlier than row {r}'s "
            f"{times[r - 1]:g} s: rows are written in the order measured, so machine time never goes back "
            "(older hexcal versions restarted the clock at each resumed session: add the earlier sessions' "
            f"last time to the later rows, or remove the {TIME_COLUMN} column)"
        )
    if directions and not np.all(np.isin(values[:, -6:], (-1.0, 0.0, 1.0))):
        raise MeasurementError(f"{path}: columns dir1..dir6 must hold -1, 0 or 1")
    plane, config = values[:, 0].astype(int), values[:, 1].astype(int)
    dq, readings = values[:, 2:8], values[:, 8 : 8 + indicators]
    signs = values[:, -6:].astype(int) if directions else None
    return Measurements(
        plane, config, dq, readings, signs, tuple(notes), times if timed else None, *(names or (None, None))
    )


def split_tail(text: str) -> tuple[str, str]:
    """(the lines that end with a line end, the last line if it has none)."""
    if not text or text.endswith("\n"):
        return text, ""
    cut = text.rfind("\n") + 1
    return text[:cut], text[cut:]


def is_whole_row(line: str, header: Sequence[str]) -> bool:
    """A line without its line end is a whole row of a file with ``header`` if it has every value and each is a
    number (but a set-up's ``reference,mounting``, names).

    A row cut short by a power cut lacks values, or ends in a cut number (hexcal's
    rows end with a direction, ±1, which a cut leaves as ``-`` or nothing).
    """
    values = next(csv.reader([line]), [])
    numbers = len(values) - (len(SETUP_COLUMNS) if tuple(header[-2:]) == SETUP_COLUMNS else 0)
    if len(values) != len(header) or not all(v.strip() for v in values[numbers:]):
        return False
    try:
        [float(v) for v in values[:numbers]]
    except ValueError:
        return False
    return True


class MeasurementWriter(contextlib.AbstractContextManager):
    """Append accepted configurations to a measurement CSV, flushed row by row.

    Parameters
    ----------
    path : path-like
    indicators : int
        1 (probe) or 3 (fixture).
    resume : bool
        Keep an existing file (same header) and append to it.
    directions : bool
        Write each leg's last direction of motion (``dir1..dir6``).
    time : bool
        Write each row's machine time (``time_s``). Resuming a file without the
        column goes on without it.
    setup : bool
        A set-up's rows: each names its reference and mounting (``reference,mounting``).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        indicators: int,
        resume: bool = False,
        directions: bool = True,
        time: bool = False,
        setup: bool = False,
    ) -> None:
        self.path = Path(path)
        names = SETUP_COLUMNS if setup else ()  # a set-up's rows name their reference and mounting
        self.columns = columns_for(indicators, directions, time) + names
        self.path.parent.mkdir(parents=True, exist_ok=True)
        exists = resume and self.path.exists() and self.path.stat().st_size > 0
        text = self.path.read_bytes().decode("utf-8") if exists else ""  # as stored: \r\n counts for the truncation
        # lines end in \n (a Unix text file); a file of an older hexcal (\r\n, csv's default) keeps its own
        self._line_end = "\r\n" if text.split("\n", 1)[0].endswith("\r") else "\n"
        if exists:
            first = tuple(next(csv.reader(io.StringIO(text)), []))
            # a file from before (or after) the time column: keep its columns
            if first not in (self.columns, columns_for(indicators, directions, not time) + names):
                raise MeasurementError(f"{self.path}: cannot resume, its header is {','.join(first)}")
            self.columns = first
            body, tail = split_tail(text)
            if tail and not is_whole_row(tail, self.columns):
                # a row cut short by a power cut: drop it (read_measurements does too)
                os.truncate(self.path, len(body.encode("utf-8")))
            elif tail:  # a whole last row without its line end: end it, or the next row would be glued to it
                with open(self.path, "a", encoding="utf-8", newline="") as stream:
                    stream.write(self._line_end)
        self._stream = open(self.path, "a" if exists else "w", newline="", encoding="utf-8")
        self._writer = csv.writer(self._stream, lineterminator=self._line_end)
        if not exists:
            self._writer.writerow(self.columns)
            self._flush()

    def _flush(self) -> None:
        self._stream.flush()
        os.fsync(self._stream.fileno())

    def append(
        self,
        plane: int,
        config: int,
        dq: Sequence[float],
        readings: Sequence[float],
        directions: Sequence[int] | None = None,
        time: float | None = None,
        reference: str | None = None,
        mounting: str | None = None,
    ) -> None:
        row = [int(plane), int(config), *(csv_number(float(v)) for v in dq), *(csv_number(float(v)) for v in readings)]
        if TIME_COLUMN in self.columns:
            if time is None:
                raise HexcalError("measurement row: this file records each row's machine time (time_s)")
            row.append(csv_number(float(time)))
        if DIRECTION_COLUMNS[-1] in self.columns:
            if directions is None:
                raise HexcalError("measurement row: this file records each leg's direction (dir1..dir6)")
            row += [int(d) for d in directions]
        if self.columns[-2:] == SETUP_COLUMNS:
            if not reference or not mounting:
                raise HexcalError("measurement row: this file names each row's reference and mounting")
            row += [reference, mounting]
        if len(row) != len(self.columns):
            raise HexcalError(f"measurement row: expected {len(self.columns)} values, got {len(row)}")
        self._writer.writerow(row)
        self._flush()

    def close(self) -> None:
        self._stream.close()  # a second close does nothing

    def __exit__(self, *exc: object) -> None:
        self.close()
