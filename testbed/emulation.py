"""Hardware emulation shared by the physics testbed and the kinematic twin: the sensing and the drives.

Each piece is a small model with documented defaults and seeded noise:

- :class:`LegDrive`: position command in, encoder reading out. The encoder
  reads the motor side (a rotary encoder on a ball screw), so the screw's lead
  error and backlash — a play operator with a lost motion per leg, both from the
  machine's imperfections (:mod:`testbed.imperfections`) — sit between the
  reading and the true leg extension. Encoder resolution quantises the reading.
- :class:`TableSurface`: the granite table, 500 × 500 mm², its top a smooth
  random height map scaled to ``flatness`` peak to valley, at an adjustable height.
- :class:`IndicatorModel`: touch-probe indicators with 25 mm travel, 1 µm
  resolution and 0.3 µm noise, on any surface given by its normal and where it is
  along it (the table's height map; a set-up's reference faces,
  :class:`testbed.lab.references.SetupBench`); readings follow conventions §6 (they
  increase as the ball moves toward the surface), saturate and are flagged outside the travel.

Units: mm (the testbed converts to MuJoCo's metres at its boundary).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from calib import defaults
from calib.errors import HexcalError

from .imperfections import LeadError

#: A surveyed granite plate's content, as shares of its peak-to-valley before scaling: bow, twist,
#: waviness, one local dip (conventions §12; not the calibration's own table model, §17).
PLATE_CONTENT = {"bow": 0.45, "twist": 0.25, "waviness": 0.2, "dip": 0.3}
#: Waviness wavelengths, mm, and the dip's radius range, mm.
WAVINESS_MM, DIP_RADIUS_MM = (80.0, 200.0), (25.0, 60.0)


@dataclasses.dataclass(frozen=True)
class HardwareOptions:
    """The virtual sensing hardware (mm): encoders, table, indicators; :meth:`ideal` makes them exact.

    Every default is the default sensing's (:mod:`calib.defaults`): the virtual
    machine is built like the hardware the controller expects, unless told
    otherwise. The machine's mechanics — backlash, lead error, thermal growth,
    joints — are its imperfections (:mod:`testbed.imperfections`, from a profile).

    Parameters
    ----------
    encoder_resolution : float, mm
        Encoder quantum; 0 reads the motor position exactly.
    flatness : float, mm
        Table top peak-to-valley; 0 is a perfect plane.
    indicator_noise : float, mm
        Standard deviation of the reading noise.
    indicator_resolution : float, mm
        Reading quantum; 0 reads exactly.
    indicator_travel : float, mm
        Plunger travel.
    table_size : (2,) float, mm
    """

    encoder_resolution: float = defaults.default("encoder_resolution")
    flatness: float = defaults.default("flatness")
    indicator_noise: float = defaults.default("indicator_noise")
    indicator_resolution: float = defaults.default("indicator_resolution")
    indicator_travel: float = defaults.default("indicator_travel")
    table_size: tuple[float, float] = defaults.default("table_size")

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name != "table_size" and not (np.isfinite(value) and value >= 0.0):
                raise HexcalError(f"HardwareOptions.{field.name}: expected a number ≥ 0, got {value}")
        if not self.indicator_travel > 0.0:
            raise HexcalError("HardwareOptions.indicator_travel: expected a positive travel in mm")

    @classmethod
    def ideal(cls) -> HardwareOptions:
        """A flat table, exact indicators and encoders."""
        return cls(encoder_resolution=0.0, flatness=0.0, indicator_noise=0.0, indicator_resolution=0.0)


def quantise(values: np.ndarray, resolution: float) -> np.ndarray:
    """Round to the nearest multiple of ``resolution`` (unchanged when 0)."""
    if resolution <= 0.0:
        return np.asarray(values, dtype=float)
    return np.round(np.asarray(values, dtype=float) / resolution) * resolution


class LegDrive:
    """Six ball-screw legs: motor positions, lead error, backlash, encoder readings (mm).

    The motor follows the command exactly (its servo loop is on the encoder);
    the screw turns the motor's travel into the nut's, with its lead error
    (:class:`~testbed.imperfections.LeadError`); the leg follows the nut through
    a play operator: it does not move until the nut has taken up the lost
    motion, then lags it by half the lost motion. Starts centred in the play,
    at encoder zero.

    Parameters
    ----------
    lost_motion : float or (6,) array_like, mm
    resolution : float, mm
        Encoder quantum.
    lead : LeadError, optional
        Default: exact screws.
    """

    def __init__(self, lost_motion, resolution: float, lead: LeadError | None = None) -> None:
        self.lost_motion = np.broadcast_to(np.asarray(lost_motion, dtype=float), (6,)).copy()
        self.resolution = float(resolution)
        self.lead = lead or LeadError()
        self.restore((np.zeros(6), np.zeros(6)))  # motor and leg at encoder zero, centred in the play

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Motor and leg positions (6,) each, mm: what :meth:`restore` puts back."""
        return self.motor.copy(), self.leg.copy()

    def restore(self, state: tuple[np.ndarray, np.ndarray]) -> None:
        self.motor, self.leg = state[0].copy(), state[1].copy()

    def follow(self, motor_path: np.ndarray) -> np.ndarray:
        """Leg extensions (n, 6) along a motor path (n, 6), each leg monotone from the current motor.

        The play operator keeps each leg within ±lost/2 of its motor; on a
        monotone stretch that is a running maximum (rising) or minimum (falling).
        """
        motor_path = np.atleast_2d(np.asarray(motor_path, dtype=float))
        if len(motor_path) == 0:
            return motor_path.copy()
        half = 0.5 * self.lost_motion
        rising = motor_path[-1] >= self.motor
        nut = self.lead.nut(motor_path)  # monotone in the motor: the same direction on the stretch
        stacked = np.vstack([self.leg, np.where(rising, nut - half, nut + half)])  # the leg, then its bounds
        legs = np.where(rising, np.maximum.accumulate(stacked, axis=0), np.minimum.accumulate(stacked, axis=0))[1:]
        self.motor = motor_path[-1].copy()
        self.leg = legs[-1].copy()
        return legs

    def follow_path(self, motor_path: np.ndarray, segment_ends: np.ndarray) -> np.ndarray:
        """Leg extensions (n, 6) along a motor path made of monotone segments ending at ``segment_ends``."""
        ends = np.asarray(segment_ends)  # a segment at least: a move has a waypoint
        return np.concatenate([self.follow(part) for part in np.split(motor_path[: ends[-1] + 1], ends[:-1] + 1)])

    def encoders(self) -> np.ndarray:
        """Encoder readings (6,), mm: the motor side, quantised."""
        return quantise(self.motor, self.resolution)


class TableSurface:
    """The granite table top: a surveyed plate's height map at an adjustable height (mm, in {W}).

    What a flatness survey of a granite plate shows (ISO 8512-2, DIN 876): a bow
    (the plate sags or crowns), a twist (opposite corners high), waviness of a
    lapped surface (wavelengths 80–200 mm) and a local dip (a worn spot) — each
    drawn from ``rng`` with the shares :data:`PLATE_CONTENT`, then scaled so the
    peak-to-valley over the plate is ``flatness``. It is deliberately not the
    calibration's own model of a table (a correlated random field, conventions
    §17), so that Monte Carlo runs test that model against a world it did not assume.

    Parameters
    ----------
    size : (2,) float, mm
    flatness : float, mm
        Peak-to-valley of the map over the table.
    rng : numpy.random.Generator, int or None
    """

    def __init__(
        self, size: tuple[float, float], flatness: float, rng: np.random.Generator | int | None = None
    ) -> None:
        rng = np.random.default_rng(rng)
        self.size = (float(size[0]), float(size[1]))
        self.flatness = float(flatness)
        self.place(0.0, np.zeros(2))
        self._half = 0.5 * np.asarray(self.size)
        # every draw is made whatever the flatness: the same seed gives the same plate shape
        self._bow = rng.choice([-1.0, 1.0]) * PLATE_CONTENT["bow"]
        self._twist = rng.choice([-1.0, 1.0]) * PLATE_CONTENT["twist"]
        waves = rng.uniform(*WAVINESS_MM, 3)
        directions = rng.uniform(0.0, np.pi, 3)
        self._waves = np.column_stack([np.cos(directions), np.sin(directions)]) * (2.0 * np.pi / waves)[:, None]
        self._wave_phases = rng.uniform(0.0, 2.0 * np.pi, 3)
        self._dip_centre = rng.uniform(-0.7, 0.7, 2) * self._half
        self._dip_radius = rng.uniform(*DIP_RADIUS_MM)
        self._offset, self._scale = 0.0, 0.0
        if self.flatness > 0.0:
            points = np.stack(np.meshgrid(*(np.linspace(-h, h, 201) for h in self._half)), axis=-1).reshape(-1, 2)
            fine = self._shape(points)
            self._offset = float(0.5 * (fine.max() + fine.min()))
            self._scale = self.flatness / float(fine.max() - fine.min())

    def _shape(self, local: np.ndarray) -> np.ndarray:
        """The unscaled map at table-local points (n, 2)."""
        u = local / self._half  # −1 … 1 over the plate
        bow = self._bow * (u[:, 0] ** 2 + u[:, 1] ** 2) / 2.0
        twist = self._twist * u[:, 0] * u[:, 1]
        waviness = PLATE_CONTENT["waviness"] * np.mean(np.sin(local @ self._waves.T + self._wave_phases), axis=1)
        squared = np.sum((local - self._dip_centre) ** 2, axis=1)  # distance² to the dip's centre
        dip = -PLATE_CONTENT["dip"] * np.exp(-0.5 * squared / self._dip_radius**2)
        return bow + twist + waviness + dip

    def place(self, height: float, centre: np.ndarray) -> None:
        """Put the top's mean plane at ``height`` mm with its centre at ``centre`` (x, y) mm."""
        self.height = float(height)
        self.centre = np.asarray(centre, dtype=float).reshape(2)

    def deviation(self, local: np.ndarray) -> np.ndarray:
        """Height-map deviation (n,) at table-local points (n, 2), mm (zero mid-way between P and V)."""
        local = np.atleast_2d(np.asarray(local, dtype=float))
        if self._scale == 0.0:
            return np.zeros(len(local))
        return (self._shape(local) - self._offset) * self._scale

    def surface(self, xy: np.ndarray) -> np.ndarray:
        """Top height (n,) at points (n, 2) in {W}, mm; NaN off the table."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        local = xy - self.centre
        inside = np.all(np.abs(local) <= 0.5 * np.asarray(self.size), axis=1)
        heights = np.full(len(xy), np.nan)
        heights[inside] = self.height + self.deviation(local[inside])
        return heights

    def grid(self, n: int = 41) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Table-local x (n,), y (n,) and deviations (n, n), mm — for plots and recordings."""
        xs, ys = (np.linspace(-h, h, n) for h in self._half)
        points = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)  # (x, y), x slowest
        return xs, ys, self.deviation(points).reshape(n, n)


#: The contact's fixed-point iteration stops once no reading moves by this much, mm, or after
#: :data:`CONTACT_ITERATIONS` passes.
CONTACT_TOLERANCE, CONTACT_ITERATIONS = 1e-12, 8
#: The plate's normal in {W}: its height map is a height along +Z.
UP = np.array([0.0, 0.0, 1.0])
#: A surface: under contact points (m, 3), where it is along its normal (m,), NaN where it is not under them.
Surface = Callable[[np.ndarray], np.ndarray]
#: Readings (m,) and in-travel flags (m,).
Readings = tuple[np.ndarray, np.ndarray]


class IndicatorModel:
    """Touch-probe indicators: travel, resolution, seeded noise (mm), and where a plunger meets a surface.

    A ball point b is where the contact ball sits at the reference reading
    r_ref = travel / 2; the plunger runs along the unit axis a, so at reading r
    the ball is at b + (r − r_ref) a. A surface is a unit normal n and a function
    S giving, under contact points c, where the surface is along n (the face is
    n · x = S(c)). In contact the ball rests on it, so the reading is
    r = r_ref + (S(c) − n · b) / (n · a), c the contact — which moves with r
    along the plunger. The plate is S = H(x, y), the table top, with n = +Z;
    a reference of a set-up is its true face with its normal.

    Parameters
    ----------
    options : HardwareOptions
        Its ``indicator_travel``, ``indicator_resolution`` and ``indicator_noise``.
    rng : numpy.random.Generator, int or None
        The noise stream.
    """

    def __init__(self, options: HardwareOptions, rng: np.random.Generator | int | None = None) -> None:
        self.options = options
        self.rng = np.random.default_rng(rng)

    def contact_readings(self, balls: np.ndarray, axis: np.ndarray, normal: np.ndarray, surface: Surface) -> np.ndarray:
        """Noise-free plunger travel (m,) for ball points (m, 3) and a plunger ``axis`` (3,) on a surface, mm.

        ``surface`` maps contact points (m, 3) to where the surface is along ``normal`` (3,) there;
        NaN where it is not under the ball (the reading is NaN).
        """
        balls = np.atleast_2d(np.asarray(balls, dtype=float))
        axis, normal = np.asarray(axis, dtype=float), np.asarray(normal, dtype=float)
        along, start = float(normal @ axis), balls @ normal
        reference = 0.5 * self.options.indicator_travel  # r_ref
        reading = np.full(len(balls), reference)
        # the contact moves along the plunger as the reading does: a fixed point whose error shrinks by
        # the surface's slope times the plunger's tilt to the normal (< 1e-4) a pass, so 3–4 passes
        # settle it to the tolerance (2 leave up to ~1e-9 mm); NaN (off the surface) counts as settled
        for _ in range(CONTACT_ITERATIONS):
            contact = balls + (reading - reference)[:, None] * axis
            settled, reading = reading, reference + (surface(contact) - start) / along
            if not np.any(np.abs(reading - settled) > CONTACT_TOLERANCE):
                break
        return reading

    def sense(self, exact: np.ndarray) -> Readings:
        """Readings (m,) and in-travel flags (m,) from noise-free travel (m,): noisy, quantised, saturated."""
        exact = np.asarray(exact, dtype=float)
        noise = self.options.indicator_noise
        noisy = exact + self.rng.normal(0.0, noise, exact.shape) if noise > 0.0 else exact
        travel = self.options.indicator_travel
        off_surface = ~np.isfinite(noisy)
        values = quantise(np.where(off_surface, 0.0, noisy), self.options.indicator_resolution)
        return np.clip(values, 0.0, travel), (~off_surface) & (values >= 0.0) & (values <= travel)

    def read_surface(self, balls: np.ndarray, axis: np.ndarray, normal: np.ndarray, surface: Surface) -> Readings:
        """Readings (m,) and in-travel flags (m,) on a surface (:meth:`contact_readings`, :meth:`sense`)."""
        return self.sense(self.contact_readings(balls, axis, normal, surface))

    def read(self, balls: np.ndarray, axis_z: np.ndarray, table: TableSurface) -> Readings:
        """Readings (m,) and in-travel flags (m,) on the table for ball points (m, 3) and Z_P (3,) in {W}.

        Not in travel (and read 0) where a ball is not over the table.
        """
        return self.read_surface(balls, axis_z, UP, lambda contact: table.surface(contact[:, :2]))
