"""What a controller compensates of each leg's ball screw: its lead scale and its periodic error.

A leg's nut travels, for the motor's m from encoder zero (mm),

    nut(m) = m·(1 + s) + a·sin(2πm/p) + b·(cos(2πm/p) − 1),

with s the lead scale, p the screw's lead and (a, b) = A·(cos φ, sin φ) the periodic
error's amplitude A and phase φ, zero at encoder zero (where the leg is q_off by
definition). A controller that knows them commands the motor to m = nut⁻¹(e) for the
extension e it wants (LinuxCNC: each joint's ``COMP_FILE``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from calib.errors import HexcalError

#: At most this many entries of a controller's compensation table (LinuxCNC 2.9 ``EMCMOT_COMP_SIZE``), the two
#: beyond the stroke's ends included.
TABLE_MAX_ENTRIES = 256
#: Entries over the stroke where only the lead is compensated (its trim is linear in the joint's position, which
#: LinuxCNC interpolates linearly, so the entries between the ends are for the reader).
TABLE_LEAD_ENTRIES = 11
#: Entries per screw lead where the periodic error is compensated, as many as the table holds: a sine sampled
#: 16 times per period and interpolated linearly is within 2 % of its amplitude (1 − cos(π/16)); over a 300 mm
#: stroke the 256 hold 8.4 per 10 mm lead, within 7 %.
TABLE_PER_PITCH = 16

#: The periodic error's largest slope, 2πA/p, beyond which a nut is no screw's (its travel would barely rise with
#: the motor's, and the inverse would not converge in :data:`INVERSE_STEPS`).
SLOPE_LIMIT = 0.1
#: A lead scale beyond this (1 %) is no screw's.
SCALE_LIMIT = 1e-2
#: Fixed-point steps of :meth:`ScrewCompensation.motor`: each shrinks the error by 2πA/p (6e-4 for 1 µm at 10 mm).
INVERSE_STEPS = 4


def periodic_travel(motor: np.ndarray, sine: np.ndarray, cosine: np.ndarray, pitch: float) -> np.ndarray:
    """The periodic part of each nut's travel (..., 6) mm: a·sin(2πm/p) + b·(cos(2πm/p) − 1) for the motors' m
    (..., 6) mm from encoder zero, ``sine`` a and ``cosine`` b (6,) mm, ``pitch`` p mm."""
    angle = 2.0 * np.pi * np.asarray(motor, dtype=float) / pitch
    return np.asarray(sine) * np.sin(angle) + np.asarray(cosine) * (np.cos(angle) - 1.0)


@dataclasses.dataclass(frozen=True)
class ScrewCompensation:
    """Each leg's screw as the controller compensates it.

    Parameters
    ----------
    scales : (6,) floats, 1, or None
        Each leg's lead scale s (ppm × 1e-6); None: the lead is not compensated.
    sine, cosine : (6,) floats, mm, or None
        Each leg's periodic error a = A cos φ and b = A sin φ; None: the periodic error is not compensated.
    pitch : float, mm
        The screws' lead, the periodic error's period.
    knots : floats, mm, or None
        Where a controller's table holds the motor's position (extensions from encoder zero): between them it
        interpolates linearly (:meth:`tabled`, LinuxCNC's ``COMP_FILE``); None: the exact compensation.
    """

    scales: tuple[float, ...] | None = None
    sine: tuple[float, ...] | None = None
    cosine: tuple[float, ...] | None = None
    pitch: float = 10.0
    knots: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.knots is not None:
            knots = np.asarray(self.knots, dtype=float)
            if knots.ndim != 1 or len(knots) < 2 or not np.all(np.diff(knots) > 0.0):
                raise HexcalError(f"ScrewCompensation.knots: expected increasing extensions, mm, got {self.knots!r}")
            object.__setattr__(self, "knots", tuple(knots.tolist()))
        if (self.sine is None) != (self.cosine is None):
            raise HexcalError("ScrewCompensation: sine and cosine are both given (the periodic error) or neither")
        for name in ("scales", "sine", "cosine"):
            if getattr(self, name) is None:
                continue
            values = np.asarray(getattr(self, name), dtype=float)
            if values.shape != (6,) or not np.all(np.isfinite(values)):
                raise HexcalError(f"ScrewCompensation.{name}: expected 6 finite values, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(values.tolist()))
        if self.scales is not None and not np.all(np.abs(self.scales) < SCALE_LIMIT):
            raise HexcalError(
                f"ScrewCompensation.scales: expected lead scales |s| < {SCALE_LIMIT:g}, got {self.scales}"
            )
        if not (isinstance(self.pitch, int | float) and math.isfinite(self.pitch) and self.pitch > 0.0):
            raise HexcalError(f"ScrewCompensation.pitch: expected a screw lead > 0 mm, got {self.pitch!r}")
        object.__setattr__(self, "pitch", float(self.pitch))
        if self.periodic:
            amplitude = float(np.hypot(self.sine, self.cosine).max())
            slope = 2.0 * np.pi * amplitude / self.pitch
            if not slope < SLOPE_LIMIT:
                raise HexcalError(
                    f"ScrewCompensation: a periodic error of {amplitude * 1e3:.4g} µm on a "
                    f"{self.pitch:g} mm lead is no screw's (2πA/p = {slope:.3g}, expected < {SLOPE_LIMIT:g})"
                )

    @property
    def periodic(self) -> bool:
        """Whether the periodic error is compensated."""
        return self.sine is not None

    def _scale(self) -> np.ndarray:
        return 1.0 + (np.zeros(6) if self.scales is None else np.array(self.scales))

    def nut(self, motor: np.ndarray) -> np.ndarray:
        """Each leg's nut travel (..., 6) mm for the motor's (..., 6) mm from encoder zero."""
        motor = np.asarray(motor, dtype=float)
        travel = motor * self._scale()
        if not self.periodic:
            return travel
        return travel + periodic_travel(motor, self.sine, self.cosine, self.pitch)

    def motor(self, extension: np.ndarray) -> np.ndarray:
        """The motor's position (..., 6) mm that puts each nut at ``extension`` (..., 6) mm from encoder zero (with
        ``knots``, as the table interpolates it, the trims held beyond its ends)."""
        extension = np.asarray(extension, dtype=float)
        if self.knots is not None:
            knots = np.array(self.knots)
            trims = dataclasses.replace(self, knots=None).motor(knots[:, None]) - knots[:, None]  # (k, 6)
            extension = np.broadcast_to(extension, np.broadcast_shapes(extension.shape, (6,)))
            flat = extension.reshape(-1, 6)
            trim = np.column_stack([np.interp(flat[:, n], knots, trims[:, n]) for n in range(6)])
            return extension + trim.reshape(extension.shape)
        scale = self._scale()
        motor = extension / scale
        if self.periodic:
            for _ in range(INVERSE_STEPS):
                motor = motor + (extension - self.nut(motor)) / scale
        return motor

    def tabled(self, stroke: tuple[float, float] | np.ndarray) -> ScrewCompensation:
        """This compensation as a controller's table over ``stroke`` (lower, upper) mm from encoder zero holds it:
        :data:`TABLE_LEAD_ENTRIES` for the lead alone, :data:`TABLE_PER_PITCH` per screw lead with the periodic
        error where :data:`TABLE_MAX_ENTRIES` (two beyond the ends) allow, else as many as they do."""
        lower, upper = (float(v) for v in stroke)
        entries = TABLE_LEAD_ENTRIES
        if self.periodic:
            entries = min(math.ceil((upper - lower) / self.pitch * TABLE_PER_PITCH) + 1, TABLE_MAX_ENTRIES - 2)
            entries = max(entries, 3)  # a knot at encoder zero besides the ends
        knots = np.linspace(lower, upper, entries)
        if lower < 0.0 < upper:  # a knot at encoder zero: the table's trim there is exact, and so the homed datum
            below = min(max(2, round(-lower / (upper - lower) * (entries - 1)) + 1), entries - 1)
            knots = np.r_[np.linspace(lower, 0.0, below), np.linspace(0.0, upper, entries - below + 1)[1:]]
        return dataclasses.replace(self, knots=tuple(knots))

    def table_residual(self) -> float:
        """The largest motor error (mm) the table's linear interpolation leaves over its knots' span (0 without a
        table; the lead's alone is linear)."""
        if self.knots is None:
            return 0.0
        fine = np.linspace(self.knots[0], self.knots[-1], 20 * len(self.knots))[:, None].repeat(6, axis=1)
        exact = dataclasses.replace(self, knots=None)
        return float(np.abs(self.motor(fine) - exact.motor(fine)).max())
