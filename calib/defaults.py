"""The one home of the default sensing: the paper's hardware (conventions §12), in mm.

Everything that has a sensing default takes it from :data:`SENSING` when it is
*used*, not when it is imported: the set-up (:class:`calib.setup.planes.CalibrationSetup`),
the error budget (:class:`calib.estimation.identification.ErrorBudget`), the procedure's
acceptance band, the manual driver, the command line's defaults, and — on the
virtual side — the testbed's hardware and the study factors. Change it in one
place and all of them follow. The virtual machine's *truth* may differ from what
the controller believes (that is what a profile of imperfections is for), but
both start from here.
"""

from __future__ import annotations

import dataclasses
import math

from calib.errors import HexcalError


@dataclasses.dataclass(frozen=True)
class Sensing:
    """The sensing hardware of a calibration, mm.

    Parameters
    ----------
    indicator_noise : float, mm
        Standard deviation of an indicator reading (0.3 µm).
    indicator_resolution : float, mm
        Reading quantum (1 µm).
    indicator_travel : float, mm
        Plunger travel (25 mm); readings run from 0 to this.
    table_size : (2,) float, mm
        Granite table top along X_W and Y_W (500 × 500 mm).
    flatness : float, mm
        Table top peak to valley (5 µm).
    encoder_resolution : float, mm
        Leg encoder quantum (0.1 µm).
    lost_motion : float, mm
        Backlash of each leg's ball screw (5 µm).
    acceptance : float, mm
        A configuration counts when every reading is within ± this of its set value (2 µm).
    lead_ppm : float, ppm
        Declared lead accuracy of the legs' ball screws (not sensing, but what the controller
        believes of them): ISO 3408-3 class P3's 12 µm per 300 mm of travel, 40 ppm.
    lead_periodic : float, mm
        Their travel tolerance within one revolution, v2πp: class P3's 6 µm.
    thermal_drift : float, mm/h
        Declared thermal stability of the legs during a run (not sensing either): a shop
        held to ±0.5 K/h moves an 850 mm steel leg (11.5 ppm/K) by ≈ 5 µm/h. A drift
        within it is no inadequacy of the fit (the drift test's prior, conventions §17).
    tolerance : float, mm
        The accuracy a calibration must reach over the working volume to be accepted (50 µm).
    """

    indicator_noise: float = 0.3e-3
    indicator_resolution: float = 1e-3
    indicator_travel: float = 25.0
    table_size: tuple[float, float] = (500.0, 500.0)
    flatness: float = 5e-3
    encoder_resolution: float = 1e-4
    lost_motion: float = 5e-3
    acceptance: float = 2e-3
    lead_ppm: float = 40.0
    lead_periodic: float = 6e-3
    thermal_drift: float = 5e-3
    tolerance: float = 50e-3

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            values = value if isinstance(value, tuple) else (value,)
            if not all(math.isfinite(v) and v >= 0.0 for v in values):
                raise HexcalError(f"Sensing.{field.name}: expected finite values ≥ 0, got {value}")

    def to_dict(self) -> dict[str, object]:
        return {**dataclasses.asdict(self), "table_size": list(self.table_size)}


#: The default sensing: read it where it is used (``defaults.SENSING``), so that it has one home.
SENSING = Sensing()


def sensing() -> Sensing:
    """The current default sensing (:data:`SENSING`)."""
    return SENSING


def default(name: str):
    """A ``dataclasses.field`` whose default is the current ``SENSING.<name>``, read at construction."""
    return dataclasses.field(default_factory=lambda: getattr(SENSING, name))


#: How long a Monte Carlo study waits for a first worker of a Dask scheduler, s (``--worker-timeout``).
WORKER_TIMEOUT_S = 60.0
#: The embedded set-ups' names (calib.setup.references.SETUPS, which a test holds equal), for help texts that must not
#: import the set-ups' module to be printed.
EMBEDDED_SETUPS = ("plate", "plate+square", "plate+gauge-blocks", "plate+square+gauge-blocks")
