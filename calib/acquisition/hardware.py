"""The hardware protocol: all the calibration procedure asks of a machine, real or virtual.

The calibration core never talks to MuJoCo, a controller or a data logger
directly; it drives a :class:`Machine`. The testbed implements it twice (a
MuJoCo physics machine and a fast kinematic twin), and a driver for a real
controller implements it the same way: ``docs/hardware-protocol.md`` says what
each call must do.

Everything is in the machine's own terms: leg encoder readings Δq_i in mm (the
controller's commanded and measured positions), indicator readings in mm of
plunger travel (0 free … travel fully pushed in; the reading increases as the
contact ball moves toward the table, conventions §6), table heights in mm in {W}.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol, runtime_checkable

import numpy as np

from calib.machine.geometry import IndicatorMount

#: Default leg feed rate of a move, mm/s (largest leg speed along each path segment).
DEFAULT_FEED_RATE = 100.0


class HardwareError(RuntimeError):
    """The machine refused or failed a request (named, with the reason)."""


class MoveRefused(HardwareError):
    """A move the controller will not make (e.g. a target beyond the stroke)."""


class ConnectionLost(HardwareError):
    """The link to the machine is gone: the procedure stops (its accepted rows are kept)."""

    fatal = True


@dataclasses.dataclass(frozen=True)
class MoveResult:
    """Outcome of :meth:`Machine.move_legs`.

    Attributes
    ----------
    settled : bool
        The machine came to rest at the last target within its settle time.
    duration : float, s
        Machine time the move took, settling included.
    encoders : (6,) ndarray, mm
        Encoder readings at the end of the move.
    message : str
    """

    settled: bool
    duration: float
    encoders: np.ndarray
    message: str = ""


@dataclasses.dataclass(frozen=True)
class IndicatorReadings:
    """Readings of the mounted indicators.

    Attributes
    ----------
    values : (m,) ndarray, mm
        Plunger travel, quantised to the indicator's resolution; saturated at 0
        or the travel where the ball is out of range.
    in_travel : (m,) ndarray of bool
        False where the reading saturated (ball off the table or plunger bottomed out).
    """

    values: np.ndarray
    in_travel: np.ndarray

    @property
    def ok(self) -> bool:
        """Every reading is within the travel."""
        return bool(np.all(self.in_travel))


@runtime_checkable
class Machine(Protocol):
    """A hexapod the calibration procedure can drive (real or virtual).

    Motion is in encoder space: the procedure computes leg targets from its
    model; the machine servos its legs to them. Operator steps are what a
    person does at the machine: place the table, mount indicators.
    """

    def set_table(self, height: float, centre: tuple[float, float] | None = None) -> None:
        """Operator step: put the table top at ``height`` mm in {W}, centred at ``centre`` (x, y) mm."""

    def mount_indicators(self, mount: IndicatorMount) -> None:
        """Operator step: mount the single probe (``"probe"``) or the three-indicator fixture."""

    def move_legs(self, path: np.ndarray, feed_rate: float = DEFAULT_FEED_RATE) -> MoveResult:
        """Move the legs through encoder targets ``path`` (k, 6) mm, in order, and settle at the last.

        Raises
        ------
        MoveRefused
            If a target is beyond a leg's stroke (nothing moves).
        """

    def read_encoders(self) -> np.ndarray:
        """Leg encoder readings (6,), mm."""

    def read_indicators(self) -> IndicatorReadings:
        """Readings of the mounted indicators (1 for the probe, 3 for the fixture), mm."""

    def log_event(self, text: str, level: str = "INFO") -> None:
        """Record what the procedure is doing (a data logger's comment line)."""

    def clock(self) -> float | None:
        """The machine's time, s, from any fixed origin: each measurement row records it (``time_s``).

        None from a controller that keeps no machine time (or does not report it): the procedure then
        records the wall clock from the session's start.
        """

    def close(self) -> None:
        """End the session: release the link to the controller, finish what the machine records.

        Called once the run is over, however it ended; nothing is asked of the machine after it.
        """


@runtime_checkable
class SetupMachine(Machine, Protocol):
    """A machine a set-up of references can be used on (conventions §19): besides the plate's steps, the
    operator puts each of the set-up's references in place and mounts each of its indicators by name.

    :meth:`Machine.mount_indicators` then also takes a set-up's mounting (``"stylus-x"``), and
    :meth:`Machine.read_indicators` gives that one indicator's reading on the reference in place.
    """

    def place_reference(self, name: str, level: float = 0.0) -> None:
        """Operator step: put the set-up's reference ``name`` in place, ``level`` mm along its normal from
        where the set-up puts it (a plate: its height, on its gauge blocks; a face of a square: 0)."""
