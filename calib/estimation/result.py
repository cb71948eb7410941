"""An identification's result: the rules a fit is held to, the status naming the first it broke, the result.

:func:`calib.estimation.identification.identify` returns an :class:`IdentificationResult`;
its :class:`IdentificationStatus` is ``ok`` or the first rule the fit broke: too few
equations per unknown (:data:`EQUATIONS_PER_UNKNOWN`), a χ² or a signature test
improbable under the error model (:data:`ADEQUACY_P`, :data:`SIGNATURE_CAUSES`), … The
report and the run's files read both back (:mod:`calib.run.record`).
"""

from __future__ import annotations

import dataclasses
import enum
import math

import numpy as np

from calib import defaults
from calib.acquisition.measurements import Measurements
from calib.errors import HexcalError
from calib.estimation.accuracy import MeasurementBias, PredictedAccuracy
from calib.estimation.adequacy import SignatureTest
from calib.machine.geometry import Geometry
from calib.machine.workspace import Workspace
from calib.setup.budget import ErrorBudget
from calib.setup.constraints import ConstraintOperator

#: A fit whose χ² is this improbable under the error model is refused as model-inadequate.
ADEQUACY_P = 1e-3
#: Equations per unknown (parameters, held values, lost motions) below which a fit is refused.
EQUATIONS_PER_UNKNOWN = 2.0
#: What each signature test's residual follows, and what to check when it fires.
SIGNATURE_CAUSES = {
    "lead": (
        "the legs' extensions: lead (scale) errors beyond the declared lead accuracy",
        "Check the screws' lead (a laser along each leg), or declare the class they have (--lead-ppm)",
    ),
    "drift": (
        "machine time: the legs grow or shrink during the run",
        "Warm the machine up first, keep the shop's temperature steady, or measure in a shorter run",
    ),
}
#: Rows named by :func:`worst_rows`.
WORST_ROWS = 5


class IdentificationStatus(enum.IntEnum):
    """The first rule a fit broke, or ``OK``; :attr:`label` is how files and outputs say it."""

    OK = 0
    RANK_DEFICIENT = 1
    TOO_FEW_EQUATIONS = 2
    NOT_CONVERGED = 3
    MODEL_INADEQUATE = 4
    OVER_TOLERANCE = 5

    @property
    def label(self) -> str:
        return self.name.lower().replace("_", "-")

    @classmethod
    def from_label(cls, label: str) -> IdentificationStatus:
        for status in cls:
            if status.label == label:
                return status
        raise HexcalError(f"identification status: expected one of {[s.label for s in cls]}, got {label!r}")

    def __str__(self) -> str:
        return self.label


@dataclasses.dataclass(frozen=True)
class IdentificationResult:
    """Outcome of :func:`calib.estimation.identification.identify`.

    Attributes
    ----------
    status : IdentificationStatus
    message : str
    geometry : Geometry or None
        The solution (``None`` unless the solver converged; a calibrated machine only
        when ``success``). Its leg offsets are those of legs whose last move extended
        (with the backlash lag taken off where it was estimated): approach from below.
    operator : ConstraintOperator
    parameters : tuple of str
        Estimated parameters (the operator's, minus the gauge).
    values : (p,) ndarray, mm
    standard_errors : (p,) ndarray, mm
        Predicted by the error model (whitened Jacobian at the solution), inflated by
        χ²/ν where that exceeds 1.
    covariance : (p, p) ndarray, mm²
    gauge : tuple of str
        Fixed parameters (at the model's values).
    rank : int
        Rank of the observation matrix at the start (held values eliminated).
    unobservable : tuple of str
        Descriptions of the unobservable directions beyond the gauge (rank deficiency).
    cost_history : (iterations,) ndarray
        ½ Σ g² after each iteration (the paper's Fig. 6 and 9a).
    value_history : (iterations, p) ndarray, mm
        Every estimated parameter after each iteration (Fig. 7 and 9b).
    residuals : (n, k) ndarray, mm
        Height residuals at the solution (unweighted).
    residual_rms : float, mm
    budget_rms : float, mm
        RMS of the equations' σ.
    held_values : (planes, k) ndarray, mm
    budget : ErrorBudget
    nfev : int
    wall : float, s
    backlash : dict of str to (float, float), mm
        Each estimated leg's lost motion and its standard error.
    warnings : tuple of str
        What the data lacked or the fit could not do, said to the user.
    converged : bool
        The solver converged (whatever the verdict).
    equations, unknowns : int
        Equations, and unknowns the data must determine: free parameters, held values, lost motions.
    chi2 : float
        Σ of the whitened residuals² at the solution; ν = equations − unknowns.
    chi2_p : float
        P(χ²_ν ≥ chi2) under the error model: small means the model does not fit.
    accuracy : PredictedAccuracy or None
        The statement over ``workspace`` (converged fits only).
    workspace : Workspace
    tolerance : float, mm
        What ``accuracy.max_um`` was held to.
    at_bound : tuple of str
        Legs whose lost motion ended at its bound, 0.
    normalised : (n, k) ndarray
        Residual ÷ σ of each equation (its marginal σ; rows are named by it).
    signatures : tuple of SignatureTest
        Whether the residual follows the legs' extensions (lead) or machine time
        (drift) more than chance allows (:mod:`calib.estimation.adequacy`; converged fits only).
    bias : MeasurementBias or None
        How the legs' lead during the measurement shifted ``values`` (the statement draws it).
    """

    status: IdentificationStatus
    message: str
    geometry: Geometry | None
    operator: ConstraintOperator
    parameters: tuple[str, ...]
    values: np.ndarray
    standard_errors: np.ndarray
    covariance: np.ndarray
    gauge: tuple[str, ...]
    rank: int
    unobservable: tuple[str, ...]
    cost_history: np.ndarray
    value_history: np.ndarray
    residuals: np.ndarray
    residual_rms: float
    budget_rms: float
    held_values: np.ndarray
    budget: ErrorBudget
    nfev: int
    wall: float
    backlash: dict[str, tuple[float, float]] = dataclasses.field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    converged: bool = False
    equations: int = 0
    unknowns: int = 0
    chi2: float = math.nan
    chi2_p: float = math.nan
    accuracy: PredictedAccuracy | None = None
    workspace: Workspace = dataclasses.field(default_factory=Workspace)
    tolerance: float = defaults.default("tolerance")
    at_bound: tuple[str, ...] = ()
    normalised: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 1)))
    signatures: tuple[SignatureTest, ...] = ()
    bias: MeasurementBias | None = None

    @property
    def success(self) -> bool:
        """A calibrated machine exists: every rule held (status ``ok``)."""
        return self.status is IdentificationStatus.OK

    @property
    def dof(self) -> int:
        """ν, the degrees of freedom of the fit: equations less unknowns."""
        return self.equations - self.unknowns

    def to_dict(self) -> dict[str, object]:
        return {
            "converged": self.converged,
            "accepted": self.success,
            "status": self.status.label,
            "message": self.message,
            "constraint": self.operator.name,
            "rank": self.rank,
            "gauge": list(self.gauge),
            "residual_rms_um": self.residual_rms * 1e3,
            "budget_rms_um": self.budget_rms * 1e3,
            "values": dict(zip(self.parameters, self.values.tolist(), strict=True)) if self.values.size else {},
            "standard_errors_um": (
                dict(zip(self.parameters, (self.standard_errors * 1e3).tolist(), strict=True))
                if self.standard_errors.size
                else {}
            ),
            "unobservable": list(self.unobservable),
            "backlash_um": {
                leg: {"lost_motion": v * 1e3, "standard_error": e * 1e3} for leg, (v, e) in self.backlash.items()
            },
            "iterations": len(self.cost_history),
            "nfev": self.nfev,
            "wall_s": self.wall,
            "warnings": list(self.warnings),
            "equations": self.equations,
            "unknowns": self.unknowns,
            "chi2": self.chi2,
            "chi2_p": self.chi2_p,
            "lost_motion_at_bound": list(self.at_bound),
            "signatures": [test.to_dict() for test in self.signatures],
            "accuracy": {
                "workspace": self.workspace.to_dict(),
                "tolerance_um": self.tolerance * 1e3,
                "predicted": self.accuracy.to_dict() if self.accuracy is not None else None,
            },
        }


def worst_rows(measurements: Measurements, normalised: np.ndarray, count: int = WORST_ROWS) -> str:
    """The rows with the largest normalised residuals (residual ÷ σ, (n, k)), as a phrase naming them.

    A single bad reading stands out far above the rest; errors of the model
    spread over many rows.
    """
    worst = np.abs(normalised).max(axis=1)
    order = np.argsort(-worst)[:count]
    rows = ", ".join(
        f"row {r + 1} (plane {measurements.plane[r]}, config {measurements.config[r]}) {worst[r]:.1f}σ" for r in order
    )
    median = float(np.median(worst))
    return f"largest normalised residuals: {rows}; median {median:.2f}σ"
