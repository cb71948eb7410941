"""The error model of a plate calibration: what limits the equations, and how their errors are related.

One model, used alike by the identification (its weights and covariance), the
design (its predicted accuracy) and the report (conventions §17):

- **independent per reading**: the indicator's noise and quantisation, the
  encoders' quantisation and, where it is not estimated, the backlash,
  propagated to the heights through each leg's sensitivity;
- **the table's height map**, the same under every configuration and plane: a
  correlated random field over the table, σ_t = flatness / 4.6, its correlation
  between contact points d apart ½·m(d/ℓ_L) + ½·m(d/ℓ_S), m(x) = (1 + √3x)·e^(−√3x)
  (Matérn, ν = 3/2), with ℓ_L = 0.5 and ℓ_S = 0.12 × the table's side — what a
  surveyed plate holds, a long-wave part (bow, twist) and a short one (waviness,
  local dips); a field of that correlation has a median peak-to-valley of 4.6σ
  over the plate. Not the squared exponential, whose spectrum falls as e^(−f²):
  it takes a plate's waviness and dips for near-impossible shapes, and the χ²
  test refuses sound runs (conventions §17);
- **each leg's lead** (the ball screw's travel error): its periodic part, within
  a revolution, independent per reading (the extensions of a calibration spread
  over many revolutions): a sine whose peak-to-peak has the class's tolerance
  within one revolution v2πp at 2σ, so σ = v2πp / (4√2) per reading. Its
  cumulative part, a scale s_i of the extension with σ_s = lead_ppm / 2 (the
  declared class tolerance at 2σ), barely shows in plate readings — the geometry
  absorbs most of it — so it is not in the equations' covariance (where it would
  only blunt the adequacy test against screws far outside their class); it is in
  the accuracy statement, as each leg's lead error at use and as the same lead
  shifted the fit (:class:`calib.estimation.accuracy.MeasurementBias`), and a scale common to
  every leg, which no residual can see, is stated as an assumption.

Correlated errors do not average down: with them in the covariance the
identification is generalised least squares, and its predicted σ no longer
halves when the configurations are doubled while the table stays the same.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from calib import defaults
from calib.errors import HexcalError

#: The unit of each :class:`ErrorBudget` field that is not in mm (what its refusals say).
BUDGET_UNITS = {"lead_ppm": "ppm", "thermal_drift": "mm/h"}
#: Peak-to-valley over σ of the table's field: the median over the plate of a field of its correlation
#: (4000 draws on 81 × 81 points over a square plate: 4.61; 4.52 on 41 × 41).
TABLE_PV_SIGMAS = 4.6
#: The table field's long and short correlation lengths as shares of the table's smaller side.
TABLE_CORRELATION_SHARES = (0.5, 0.12)
#: The share of the declared thermal drift each leg has on its own, beside the part every leg shares
#: (the shop's air and the screws' warming at a working speed reach every leg; their lengths and speeds differ).
THERMAL_OWN_SHARE = 0.25


def thermal_factor() -> np.ndarray:
    """(6, 6) F with F Fᵀ the legs' drift rates' covariance in units of the declared σ²: a shared part of 1, each
    leg's own of :data:`THERMAL_OWN_SHARE` (what the statement draws and the χ² test holds; a leg's marginal σ is
    1.03 × the declared)."""
    return np.linalg.cholesky(np.ones((6, 6)) + THERMAL_OWN_SHARE**2 * np.eye(6))


def surface_covariance(points: np.ndarray, flatness: float, side: float) -> np.ndarray:
    """Covariance (n, n), mm², of a reference surface's map at ``points`` (n, 2) mm in its plane.

    The field of the table (conventions §17): σ = flatness / TABLE_PV_SIGMAS, two
    Matérn-3/2 parts of correlation lengths TABLE_CORRELATION_SHARES × ``side``.
    """
    points = np.asarray(points, dtype=float)
    distance = np.sqrt(np.sum((points[:, None, :] - points[None, :, :]) ** 2, axis=-1))
    sigma = flatness / TABLE_PV_SIGMAS
    scaled = (math.sqrt(3.0) * distance / (share * side) for share in TABLE_CORRELATION_SHARES)
    return sum(0.5 * sigma**2 * (1.0 + x) * np.exp(-x) for x in scaled)


@dataclasses.dataclass(frozen=True)
class ErrorBudget:
    """What limits one height equation, mm (conventions §12 defaults: the paper's sensing).

    Parameters
    ----------
    indicator_noise : float, mm
    indicator_resolution : float, mm
        Quantisation: resolution / √12.
    flatness : float, mm
        Table peak-to-valley: a correlated field of σ = flatness / 4.6 (module docstring).
    encoder_resolution : float, mm
        Per leg, resolution / √12, propagated to heights.
    lost_motion : float, mm
        Backlash per leg left in the data: the leg lags its encoder by ±lost/2
        depending on its last direction (σ = lost/2). It drops out where the
        identification estimates the backlash from the recorded directions, and
        for the unidirectional approach, whose constant lag the offsets absorb.
    acceptance : float, mm
        The ±band readings are held to. It does not enter the budget: the
        equations use the readings as measured, not the set values.
    floor : float, mm
        Model error below which nothing is resolved (the physics testbed's loop
        closure, ~1e-6 mm; the floor of every σ).
    lead_ppm : float, ppm
        Declared lead accuracy of the legs' screws: the class tolerance of the
        travel over 300 mm, taken as 2σ of each leg's scale (default ISO 3408-3
        class P3, 12 µm / 300 mm).
    lead_periodic : float, mm
        The class's tolerance of the travel within one revolution, v2πp (default P3's 6 µm).
    thermal_drift : float, mm/h
        Declared thermal stability of each leg during a run (1σ of its drift rate): not in
        the equations' covariance, but the prior of the fit's drift test (:mod:`calib.estimation.adequacy`);
        mostly shared between the legs (:func:`thermal_factor`).
    table_side : float, mm
        The table's smaller side, which sets the field's correlation lengths (default the default table's).
    """

    indicator_noise: float = defaults.default("indicator_noise")
    indicator_resolution: float = defaults.default("indicator_resolution")
    flatness: float = defaults.default("flatness")
    encoder_resolution: float = defaults.default("encoder_resolution")
    lost_motion: float = defaults.default("lost_motion")
    acceptance: float = defaults.default("acceptance")
    floor: float = 1e-6
    lead_ppm: float = defaults.default("lead_ppm")
    lead_periodic: float = defaults.default("lead_periodic")
    thermal_drift: float = defaults.default("thermal_drift")
    table_side: float = dataclasses.field(default_factory=lambda: min(defaults.SENSING.table_size))

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value, unit = getattr(self, field.name), BUDGET_UNITS.get(field.name, "mm")
            number = isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)
            if not (number and math.isfinite(value) and value >= 0.0):
                raise HexcalError(f"ErrorBudget.{field.name}: expected a finite value ≥ 0 {unit}, got {value!r}")
        if not self.table_side > 0.0:
            raise HexcalError(f"ErrorBudget.table_side: expected > 0 mm, got {self.table_side!r}")

    @property
    def table_sigma(self) -> float:
        """σ of the table's field, mm."""
        return self.flatness / TABLE_PV_SIGMAS

    @property
    def lead_sigma(self) -> float:
        """σ of each leg's lead scale (dimensionless)."""
        return 0.5 * self.lead_ppm * 1e-6

    def height_sigma(self) -> float:
        """σ of a height from the indicator alone, mm (independent per reading)."""
        return math.sqrt(self.indicator_noise**2 + self.indicator_resolution**2 / 12.0 + self.floor**2)

    def leg_sigma(self) -> float:
        """σ of a leg length from the encoder, backlash and periodic lead, mm (independent per reading)."""
        periodic = self.lead_periodic / (4.0 * math.sqrt(2.0))
        return math.sqrt(self.encoder_resolution**2 / 12.0 + self.lost_motion**2 / 4.0 + periodic**2)

    def independent_sigmas(self, leg_sensitivity: np.ndarray) -> np.ndarray:
        """σ (n, k) of every equation's independent part, given ∂h/∂q_i (n, k, 6) of its configuration."""
        legs = self.leg_sigma() ** 2 * np.sum(leg_sensitivity**2, axis=-1)
        return np.sqrt(self.height_sigma() ** 2 + legs)

    def covariance(self, leg_sensitivity: np.ndarray, contacts: np.ndarray) -> np.ndarray:
        """The equations' covariance (n·k, n·k), mm², row-major as the residuals.

        Parameters
        ----------
        leg_sensitivity : (n, k, 6) ndarray
            ∂h/∂q_i of every equation.
        contacts : (n, k, 2) ndarray, mm
            Where each equation's contact touches the table, x and y in {W}
            (the table stays put over the planes: conventions §7).
        """
        n, k = leg_sensitivity.shape[:2]
        covariance = surface_covariance(np.reshape(contacts, (n * k, 2)), self.flatness, self.table_side)
        covariance[np.diag_indices_from(covariance)] += self.independent_sigmas(leg_sensitivity).reshape(-1) ** 2
        return covariance

    def sigmas(self, leg_sensitivity: np.ndarray) -> np.ndarray:
        """Marginal σ (n, k) of every equation: its independent part and the table's."""
        return np.sqrt(self.independent_sigmas(leg_sensitivity) ** 2 + self.table_sigma**2)

    def components(self) -> dict[str, float]:
        """Each contribution, µm (1σ), for the report."""
        return {
            "indicator noise": self.indicator_noise * 1e3,
            "indicator resolution (res/√12)": self.indicator_resolution / math.sqrt(12) * 1e3,
            f"table map (P-V/{TABLE_PV_SIGMAS:g}, correlated over the plate)": self.table_sigma * 1e3,
            "encoder resolution (per leg, res/√12)": self.encoder_resolution / math.sqrt(12) * 1e3,
            "backlash not modelled (per leg, lost/2)": self.lost_motion / 2.0 * 1e3,
            f"lead scale (per leg, {self.lead_ppm:g} ppm at 2σ; × 100 mm of extension; in the statement)": (
                self.lead_sigma * 100.0 * 1e3
            ),
            "periodic lead (per leg, v2πp/(4√2))": self.lead_periodic / (4.0 * math.sqrt(2.0)) * 1e3,
            "declared thermal drift (per leg, per hour; the drift test's prior, not in the equations)": (
                self.thermal_drift * 1e3
            ),
            "acceptance band (not in the equations)": 0.0,
            "model floor": self.floor * 1e3,
        }

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)
