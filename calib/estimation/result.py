"""An identification's result: the rules a fit is held to, the status naming the first it broke, the result.

:func:`calib.estimation.identification.identify` returns an :class:`IdentificationResult`;
its :class:`IdentificationStatus` is ``ok`` or the first rule the fit broke: too few
equations per unknown (:data:`EQUATIONS_PER_UNKNOWN`), a χ² or a signature test
improbable under the error model (:data:`ADEQUACY_P`, :data:`SIGNATURE_CAUSES`), … The
report and the run's files read both back (:mod:`calib.run.record`). The plate's fit and a set-up's
make their results, refused or solved, through one :class:`FitContext` (:meth:`FitContext.conclude`:
χ², the calibrated machine, the verdict).
"""

from __future__ import annotations

import dataclasses
import enum
import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from calib import defaults
from calib.errors import HexcalError
from calib.estimation.accuracy import LEAD_SCALES, PERIODIC_TERMS, MeasurementBias, PredictedAccuracy
from calib.estimation.adequacy import ResidualNull, SignatureTest
from calib.estimation.use import UseConditions, compliant_equivalent
from calib.machine.geometry import Geometry
from calib.machine.screws import ScrewCompensation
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
        "machine time: the legs grow or shrink during the run beyond the declared thermal stability",
        "Warm the machine up first, keep the shop's temperature steady, or measure in a shorter run",
    ),
    "joints": (
        "the joints' pose: universal-joint axis offsets beyond the declared joint accuracy, or another leg "
        "error that follows the pose (an undeclared payload's deflection shows so too)",
        "Check the joints for wear and that the payload is declared (--payload-kg, --leg-stiffness-n-per-um), "
        "or declare the joint accuracy they have (--joint-offset-um)",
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
    operator : ConstraintOperator or None
        The plate's constraint (None for a fit over a set-up of references: ``setup`` names it).
    parameters : tuple of str
        Estimated parameters (the operator's, minus the gauge); over a set-up, every unknown of
        its fit (the machine's parameters, the mountings' balls, the squares, the held values, the
        lead scales), each in its unit (``units``).
    values : (p,) ndarray, mm (over a set-up, each parameter in its unit: ``units``)
    standard_errors : (p,) ndarray, mm (likewise)
        Predicted by the error model (whitened Jacobian at the solution), inflated by
        χ²/ν where that exceeds 1.
    covariance : (p, p) ndarray, mm²
    gauge : tuple of str
        Fixed parameters (at the model's values).
    rank : int
        Rank of the observation matrix at the start (held values eliminated); over a set-up, of its
        whitened Jacobian with the priors at the solution (the held values among its unknowns).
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
    priors : int
        A set-up's prior equations (its certificates: squareness, length standards), beside the readings'.
    chi2 : float
        Σ of the whitened residuals² at the solution, the priors' included; ν = equations + priors − unknowns.
    chi2_p : float
        P(χ² ≥ chi2) under the error model, its declared lead, heat and joints included (``chi2_null``):
        small means the model does not fit.
    chi2_null : ResidualNull or None
        χ²'s distribution the test holds ``chi2`` to (converged fits only).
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
        Whether the residual follows the legs' extensions (lead), machine time (drift) or the joints'
        pose-dependent error (joints) more than chance allows (:mod:`calib.estimation.adequacy`; converged
        fits only).
    bias : MeasurementBias or None
        How the legs' lead, the joints and the heat during the measurement shifted ``values`` (the statement
        draws it).
    setup : str or None
        The set-up of references the fit is over (None: the plate's ``operator``).
    units : tuple of str
        Each parameter's unit (``mm``, ``rad``, ``1``, ``mm/h``) where not every one is mm (a set-up's unknowns).
    use : UseConditions
        The machine at use the statement holds for (:mod:`calib.estimation.use`).
    """

    status: IdentificationStatus
    message: str
    geometry: Geometry | None
    operator: ConstraintOperator | None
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
    priors: int = 0  # a set-up's prior equations (certificates), which χ² holds beside the readings'
    chi2: float = math.nan
    chi2_p: float = math.nan
    chi2_null: ResidualNull | None = None
    accuracy: PredictedAccuracy | None = None
    workspace: Workspace = dataclasses.field(default_factory=Workspace)
    tolerance: float = defaults.default("tolerance")
    at_bound: tuple[str, ...] = ()
    normalised: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 1)))
    signatures: tuple[SignatureTest, ...] = ()
    bias: MeasurementBias | None = None
    setup: str | None = None
    units: tuple[str, ...] = ()
    use: UseConditions = dataclasses.field(default_factory=UseConditions)

    @property
    def constraint(self) -> str:
        """What the fit is over: the plate's constraint (``C1``, ``C3``) or the set-up's name."""
        return self.setup if self.setup is not None else self.operator.name

    def unit(self, name: str) -> str:
        """The unit of the estimated parameter ``name``."""
        return self.units[self.parameters.index(name)] if self.units else "mm"

    def lengths_um(self, values: np.ndarray) -> dict[str, float]:
        """``values`` (p,) mm of the parameters in mm, in µm by name (an angle or a scale is not a length)."""
        if not values.size:
            return {}
        return {n: float(v) * 1e3 for n, v in zip(self.parameters, values, strict=True) if self.unit(n) == "mm"}

    def periodic_um(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Each leg's identified periodic screw error, its amplitude A and 1σ of it (6,) µm and its phase φ (6,) rad
        (a set-up fit with the periodic model only): a = A cos φ, b = A sin φ."""
        if PERIODIC_TERMS[0] not in self.parameters or not self.values.size:
            return None
        columns = [self.parameters.index(name) for name in PERIODIC_TERMS]
        a, b = self.values[columns[:6]], self.values[columns[6:]]
        amplitude = np.hypot(a, b)
        block = self.covariance[np.ix_(columns, columns)]
        # σ of A along the estimate's own direction (a, b)/A: the 2 × 2 block of each leg
        unit = np.stack([a, b]) / np.where(amplitude > 0.0, amplitude, 1.0)
        legs = [block[np.ix_([i, i + 6], [i, i + 6])] for i in range(6)]  # each leg's 2 × 2 of (a, b)
        # along the estimate's direction; where the amplitude is no larger than its noise, the mean of the two
        variance = [
            unit[:, i] @ leg @ unit[:, i] if amplitude[i] ** 2 > np.trace(leg) else np.trace(leg) / 2.0
            for i, leg in enumerate(legs)
        ]
        return amplitude * 1e3, np.sqrt(variance) * 1e3, np.arctan2(b, a)

    def lead_ppm(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Each leg's identified lead scale and its 1σ, ppm (a set-up fit with the lead model only)."""
        if LEAD_SCALES[0] not in self.parameters or not self.values.size:
            return None
        columns = [self.parameters.index(name) for name in LEAD_SCALES]
        return self.values[columns] * 1e6, self.standard_errors[columns] * 1e6

    @property
    def success(self) -> bool:
        """A calibrated machine exists: every rule held (status ``ok``)."""
        return self.status is IdentificationStatus.OK

    @property
    def dof(self) -> int:
        """ν, the degrees of freedom of the fit: equations (the readings' and the priors') less unknowns."""
        return self.equations + self.priors - self.unknowns

    def to_dict(self) -> dict[str, object]:
        backlash = {leg: {"lost_motion": v * 1e3, "standard_error": e * 1e3} for leg, (v, e) in self.backlash.items()}
        predicted = self.accuracy.to_dict() if self.accuracy is not None else None
        accuracy = {"workspace": self.workspace.to_dict(), "tolerance_um": self.tolerance * 1e3, "predicted": predicted}
        return {
            "converged": self.converged,
            "accepted": self.success,
            "status": self.status.label,
            "message": self.message,
            "constraint": self.constraint,
            "rank": self.rank,
            "gauge": list(self.gauge),
            "residual_rms_um": self.residual_rms * 1e3,
            "budget_rms_um": self.budget_rms * 1e3,
            "values": dict(zip(self.parameters, self.values.tolist(), strict=True)) if self.values.size else {},
            "standard_errors_um": self.lengths_um(self.standard_errors),
            "unobservable": list(self.unobservable),
            "backlash_um": backlash,
            "iterations": len(self.cost_history),
            "nfev": self.nfev,
            "wall_s": self.wall,
            "warnings": list(self.warnings),
            **{key: getattr(self, key) for key in ("equations", "unknowns", "dof", "chi2", "chi2_p")},
            "chi2_null": None if self.chi2_null is None else self.chi2_null.to_dict(),
            "lost_motion_at_bound": list(self.at_bound),
            "signatures": [test.to_dict() for test in self.signatures],
            "accuracy": accuracy,
            **(self._setup_dict() if self.setup is not None else {}),
        }

    def _setup_dict(self) -> dict[str, object]:
        """What a set-up's fit says beyond the plate's keys: every unknown's 1σ in its unit, the unit, and its prior
        equations (which ν counts)."""
        return {
            "setup": self.setup,
            "standard_errors": self.sigma_by_name(),
            "units": self.units_by_name(),
            "priors": self.priors,
        }

    def sigma_by_name(self) -> dict[str, float]:
        """Every parameter's 1σ in its unit (NaN where the fit did not get as far as a covariance)."""
        sigma = self.standard_errors if self.standard_errors.size else np.full(len(self.parameters), np.nan)
        return dict(zip(self.parameters, sigma.tolist(), strict=True))

    def units_by_name(self) -> dict[str, str]:
        """Every parameter's unit (``mm``, ``rad``, ``1``, ``mm/h``)."""
        return {name: self.unit(name) for name in self.parameters}


def row_labels(plane: np.ndarray, config: np.ndarray) -> list[str]:
    """How :func:`worst_rows` names each row of a measurement file: its plane (or group) and config columns."""
    return [f"plane {p}, config {c}" for p, c in zip(plane, config, strict=True)]


def worst_rows(labels: Sequence[str], normalised: np.ndarray, count: int = WORST_ROWS) -> str:
    """The rows with the largest normalised residuals (residual ÷ σ, (n, k)), as a phrase naming them.

    ``labels`` (n,): each row as the user finds it in the file (:func:`row_labels`). A single bad
    reading stands out far above the rest; errors of the model spread over many rows.
    """
    worst = np.abs(normalised).max(axis=1)
    rows = ", ".join(f"row {r + 1} ({labels[r]}) {worst[r]:.1f}σ" for r in np.argsort(-worst)[:count])
    return f"largest normalised residuals: {rows}; median {float(np.median(worst)):.2f}σ"


def verdict(
    context: FitContext,
    *,
    stopped: str | None,
    solved: str,
    fit: str,
    chi2_p: float,
    worst: Callable[[], str],
    accuracy: PredictedAccuracy | None,
    signatures: Sequence[SignatureTest] = (),
) -> tuple[IdentificationStatus, str]:
    """The first rule a solved fit breaks, and what to do about it; or ``ok`` and a summary (conventions §17).

    ``context``: the fit's (its ``source``, its ``tolerance`` in mm that ``accuracy.max_um`` is held to,
    its ``remedy`` when it is over); ``stopped``: the solver's message when it did not converge (None: it
    did); ``solved``: how it converged; ``fit``: how well it explains its data (χ², residual and σ RMS);
    ``worst``: :func:`worst_rows` of the fit, asked for only when a rule fails. One verdict for the plate's
    fit and a set-up's.
    """
    source, tolerance = context.source, context.tolerance
    if stopped is not None or accuracy is None:  # no prediction without a converged solution
        return IdentificationStatus.NOT_CONVERGED, f"{source}: the solver stopped without converging ({stopped})"
    fired = [test for test in signatures if test.p < ADEQUACY_P]
    signs = "".join(
        f" The residual follows {SIGNATURE_CAUSES[test.name][0]} (score test χ² = {test.statistic:.4g} for "
        f"{test.dof}, p = {test.p:.2g}): per leg {', '.join(f'{v:+.3g}' for v in test.estimates)} {test.unit}. "
        f"{SIGNATURE_CAUSES[test.name][1]}."
        for test in fired
    )
    if chi2_p < ADEQUACY_P:
        return IdentificationStatus.MODEL_INADEQUATE, (
            f"{source}: the kinematic model does not explain the data: {fit}. Systematic errors beyond the error "
            f"model (lead, heat, joints, deflection, a table or fixture that moved) or a bad reading; {worst()}."
            f"{signs} Check the residual plots; a calibrated machine from these data would claim more than it has"
        )
    if fired:
        return IdentificationStatus.MODEL_INADEQUATE, (
            f"{source}: the residual is small ({fit}) but not of the error model's kind.{signs} {worst()}. "
            "A calibrated machine from these data would claim more than it has"
        )
    claim = (
        f"predicted accuracy over the working volume {accuracy.max_um:.3g} µm (95th percentile of the largest "
        f"tool-point error; X {accuracy.x_um:.3g}, Y {accuracy.y_um:.3g}, Z {accuracy.z_um:.3g} µm)"
    )
    if accuracy.max_um > tolerance * 1e3:
        one_way = accuracy.one_way_max_um
        remedy = (
            f"the legs' lost motion met from either direction takes it over (arriving one way, as the calibration "
            f"did, it would be {one_way:.3g} µm): compensate each leg's play in the controller, or approach every "
            "target one way"
            if one_way is not None and one_way <= tolerance * 1e3 and not accuracy.play_compensated
            else context.remedy
        )
        return IdentificationStatus.OVER_TOLERANCE, (
            f"{source}: {claim} exceeds the tolerance {tolerance * 1e3:.3g} µm: the data cannot support "
            f"that accuracy; {remedy}"
        )
    return IdentificationStatus.OK, f"{solved}; {fit}; {claim}"


#: What a :class:`FitContext` gives each of its results as it holds it.
_SHARED = (
    "parameters operator gauge budget budget_rms equations unknowns priors workspace tolerance setup units use".split()
)


@dataclasses.dataclass(kw_only=True)
class FitContext:
    """What every result of one fit shares: its data's size, its error model and the rules' inputs.

    The plate's fit (:mod:`calib.estimation.identification`) and a set-up's
    (:mod:`calib.estimation.setup_fit`) make their results through it, refused or solved.
    ``parameters``: the result's columns, the machine's ``free`` parameters first; ``sigma`` (n, k): the
    marginal σ (mm) of each of the n rows' k equations; ``started``: :func:`time.perf_counter` at the start;
    ``model``: the starting machine; ``labels``: each row's name (:func:`worst_rows`); ``remedy``: what to
    add when a solved fit is over the tolerance; ``priors``: the prior equations (a set-up's certificates) among
    the residuals beside the readings' (χ² holds them, and ν counts them).
    """

    source: str
    parameters: tuple[str, ...]
    free: tuple[str, ...]
    gauge: tuple[str, ...]
    unknowns: int
    budget: ErrorBudget
    sigma: np.ndarray
    workspace: Workspace
    tolerance: float
    warnings: list[str]
    started: float
    model: Geometry
    labels: Callable[[], Sequence[str]]
    remedy: str
    operator: ConstraintOperator | None = None
    setup: str | None = None
    units: tuple[str, ...] = ()
    use: UseConditions = dataclasses.field(default_factory=UseConditions)
    priors: int = 0

    @property
    def equations(self) -> int:
        return self.sigma.size

    @property
    def dof(self) -> int:
        """ν: the residuals χ² sums (the readings' equations and the priors) less the unknowns."""
        return self.equations + self.priors - self.unknowns

    @property
    def budget_rms(self) -> float:
        """RMS of the equations' σ, mm."""
        return float(np.sqrt(np.mean(self.sigma**2)))

    def result(self, status: IdentificationStatus, message: str, **fields) -> IdentificationResult:
        """An :class:`IdentificationResult` of this fit: nothing estimated, but what ``fields`` holds."""
        unsolved = {
            **dict.fromkeys(("values", "standard_errors", "cost_history"), np.zeros(0)),
            **dict(geometry=None, rank=0, unobservable=(), residual_rms=math.nan, nfev=0, backlash={}),
            "covariance": np.zeros((0, 0)),
            "value_history": np.zeros((0, len(self.parameters))),
            "held_values": np.zeros((0, self.sigma.shape[1])),
            "residuals": np.zeros(self.sigma.shape),
            "normalised": np.zeros(self.sigma.shape),
        }
        return IdentificationResult(
            status=status,
            message=message,
            wall=time.perf_counter() - self.started,
            warnings=tuple(self.warnings),
            **{name: getattr(self, name) for name in _SHARED},
            **{**unsolved, **fields},
        )

    def too_few(self, counted: str, where: str, rank: int) -> IdentificationResult | None:
        """The refusal of a fit with fewer than :data:`EQUATIONS_PER_UNKNOWN` equations per unknown, or None.

        ``counted``: what the unknowns are (``35 parameters, 6 held values``); ``where``: where to measure more.
        """
        if self.equations >= EQUATIONS_PER_UNKNOWN * self.unknowns:
            return None
        needed = math.ceil(EQUATIONS_PER_UNKNOWN * self.unknowns)
        message = (
            f"{self.source}: {self.equations} equations for {self.unknowns} unknowns ({counted}): a calibration "
            f"needs at least {EQUATIONS_PER_UNKNOWN:g} equations per unknown ({needed}); measure "
            f"{needed - self.equations} more, {where}"
        )
        return self.result(IdentificationStatus.TOO_FEW_EQUATIONS, message, rank=rank)

    def _screws(self, fields: dict, converged: bool) -> ScrewCompensation | None:
        """What the statement takes the controller as compensating of the screws: what a converged fit estimated
        (the lead model's scales, the periodic model's terms at the declared screw lead), or nothing."""
        values = dict(zip(self.parameters, fields["values"], strict=False))
        leads = [values[n] for n in LEAD_SCALES] if LEAD_SCALES[0] in values else None
        periodic = [values[n] for n in PERIODIC_TERMS] if PERIODIC_TERMS[0] in values else None
        if not converged or (leads is None and periodic is None):
            return None
        sine, cosine = (None, None) if periodic is None else (periodic[:6], periodic[6:])
        return ScrewCompensation(leads, sine, cosine, self.use.lead_pitch)

    def conclude(
        self, solution, *, solved: str, assess: Callable[[Geometry], dict[str, object]], **fields
    ) -> IdentificationResult:
        """A solved fit's result under :func:`verdict`, the plate's and a set-up's alike.

        ``solution``: what ``scipy.optimize.least_squares`` returned; ``solved``: how it converged; ``assess``:
        a converged fit's ``accuracy``, ``signatures`` (and ``bias``) from its calibrated machine; ``fields``:
        the result's at the solution, among them (needed here) ``values`` as reported and their
        ``covariance``, ``residuals`` (n, k) mm and ``normalised`` (residual ÷ σ).
        """
        chi2, converged = 2.0 * float(solution.cost), bool(solution.status > 0)
        residual_rms = float(np.sqrt(np.mean(fields["residuals"] ** 2)))
        backlash = fields.get("backlash") or {}
        self.use = self.use.with_play(backlash)  # the statement and the machine: the play compensated, or met in full
        calibrated = Geometry.from_parameters(fields["values"][: len(self.free)], self.model, self.free)
        play = [backlash[f"leg{leg}"][0] for leg in range(1, 7)] if self.use.play_compensated else None
        geometry = dataclasses.replace(calibrated, name=f"{self.model.name}-calibrated")
        geometry = geometry.with_play_compensation(play).with_screw_compensation(self._screws(fields, converged))
        found = assess(geometry) if converged else {}
        null = found.get("chi2_null") or ResidualNull(self.dof)  # unconverged: χ²_ν, and none recorded
        chi2_p = null.survival(chi2)
        if self.use.payload is not None:  # the controller commands the loaded machine: its best point-joint equivalent
            poses, points = self.workspace.poses(geometry), self.use.tool_points(geometry)
            equivalent = compliant_equivalent(geometry, self.free, self.use.payload, poses, points)
            note = "the rigid estimate's point-joint equivalent under the declared payload (conventions §17)"
            geometry = dataclasses.replace(equivalent, name=geometry.name, notes=(*geometry.notes, note))
        status, message = verdict(
            self,
            stopped=None if converged else str(solution.message),
            solved=solved,
            fit=(
                f"χ² = {chi2:.4g} for ν = {self.dof}{null.expected()} (p = {chi2_p:.2g}); "
                f"residual RMS {residual_rms * 1e3:.3g} µm "
                f"against equations' σ of {self.budget_rms * 1e3:.3g} µm (RMS)"
            ),
            chi2_p=chi2_p,
            worst=lambda: worst_rows(self.labels(), fields["normalised"]),
            accuracy=found.get("accuracy"),
            signatures=found.get("signatures", ()),
        )
        return self.result(
            status,
            message,
            geometry=geometry if converged else None,
            standard_errors=np.sqrt(np.diag(fields["covariance"])),
            residual_rms=residual_rms,
            nfev=int(solution.nfev),
            converged=converged,
            chi2=chi2,
            chi2_p=chi2_p,
            **found,
            **fields,
        )
