"""Identification: the kinematic parameters from a measurement file (conventions §5–§12, §17).

Generalised least squares (``scipy.optimize.least_squares`` on whitened
residuals) on the calibration equations with the exact Jacobian: one unknown
held value per plane, the equations' covariance from the error model
(:mod:`calib.setup.budget`: independent reading errors, the table's correlated map,
each leg's lead), the readings entering exactly (the contact point sits
r − r_ref along the plunger from its ball point, so the held quantity is the
table height under it). Started from the model, with the set-up's structural
gauge fixed (ᵂB_1 and B2y, conventions §9); lost motions bounded at zero.

It is the one identification of every calibration: a set-up's rows (``setup=``, conventions
§19) go to :func:`calib.estimation.setup_fit.identify_setup`, which solves the set-up's
reference equations into the same result under the same verdict
(:func:`calib.estimation.result.verdict`).

:func:`identify` takes its steps — check the data, count what it can support,
solve, the covariance, the adequacy of the model, the accuracy over the working
volume — and returns an :class:`~calib.estimation.result.IdentificationResult` whose
:class:`~calib.estimation.result.IdentificationStatus` names the first rule a fit broke (or ``ok``). A
refused fit keeps its solution (``geometry``) for inspection and ``--accept``,
but is never a calibrated machine by default.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import numpy as np
import scipy.linalg
import scipy.optimize

from calib import defaults
from calib.acquisition.measurements import Measurements
from calib.acquisition.setup_measurements import SetupData
from calib.errors import HexcalError
from calib.estimation.accuracy import MeasurementBias, fitted_shift, predict_accuracy
from calib.estimation.adequacy import SignatureTest, chi2_survival, error_columns, signature_tests
from calib.estimation.equations import CalibrationEquations, KinematicsError, observable_jacobian
from calib.estimation.observability import (
    RankDeficientError,
    analyse,
    centered_rows,
    fit_covariance,
    numerical_rank,
    structural_gauge,
)
from calib.estimation.result import (
    IdentificationResult,
    IdentificationStatus,
    fit_line,
    row_labels,
    too_few_equations,
    unsolved_fields,
    verdict,
    worst_rows,
)
from calib.estimation.setup_fit import identify_setup
from calib.machine.geometry import Geometry
from calib.machine.kinematics import forward_kinematics, point_positions
from calib.machine.parameters import parameter_index
from calib.machine.workspace import Workspace
from calib.setup.budget import ErrorBudget
from calib.setup.constraints import ConstraintOperator
from calib.setup.references import ReferenceSetup


def _offsets(measurements: Measurements, travel: float) -> np.ndarray:
    return measurements.readings - 0.5 * travel


class _BacklashEquations:
    """Calibration equations with each leg's lost motion as an unknown.

    A leg lags its encoder by β_i = lost_i / 2 against its last direction s_i
    (±1, recorded by the procedure): true extension = Δq_i − s_i·β_i. The
    unknowns are (ρ_free, β of the estimated legs, held values).
    """

    def __init__(self, base: CalibrationEquations, signs: np.ndarray, legs: list[int]) -> None:
        self.base, self.legs = base, legs
        self.measured = base.dq.copy()
        self.signs = signs[:, legs].astype(float)
        self.p = len(base.parameters)
        self.offset_columns = [base.parameters.index(f"q_off{leg + 1}") for leg in legs]

    def _split(self, theta: np.ndarray) -> np.ndarray:
        beta = theta[self.p : self.p + len(self.legs)]
        dq = self.measured.copy()
        dq[:, self.legs] -= self.signs * beta
        self.base.dq = dq
        return np.concatenate([theta[: self.p], theta[self.p + len(self.legs) :]])

    def initial_unknowns(self) -> np.ndarray:
        theta = self.base.initial_unknowns()
        return np.concatenate([theta[: self.p], np.zeros(len(self.legs)), theta[self.p :]])

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        return self.base.residuals(self._split(theta))

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        full = self.base.jacobian(self._split(theta))
        k = self.base.operator.n_equations
        rows = np.repeat(self.signs, k, axis=0)  # (n·k, legs)
        backlash = -full[:, self.offset_columns] * rows  # ∂q/∂β = −s, as ∂q/∂q_off = 1
        return np.concatenate([full[:, : self.p], backlash, full[:, self.p :]], axis=1)

    def geometry(self, theta: np.ndarray) -> Geometry:
        return self.base.geometry(self._split(theta))

    def held_values(self, theta: np.ndarray) -> np.ndarray:
        return self.base.held_values(self._split(theta))


def backlash_legs(measurements: Measurements, minimum: int = 3) -> list[int]:
    """Legs whose recorded last direction takes both signs at least ``minimum`` times each."""
    if measurements.directions is None:
        return []
    signs = measurements.directions
    return [leg for leg in range(6) if min(np.sum(signs[:, leg] > 0), np.sum(signs[:, leg] < 0)) >= minimum]


@dataclasses.dataclass
class _Problem:
    """The checked inputs of an identification, ready for the solver."""

    model: Geometry
    measurements: Measurements
    operator: ConstraintOperator
    source: str
    names: tuple[str, ...]
    fixed: tuple[str, ...]
    free: tuple[str, ...]
    legs: list[int]
    budget: ErrorBudget
    sigma: np.ndarray  # (n, k) mm, each equation's marginal σ
    whitener: np.ndarray  # (n·k, n·k) lower Cholesky factor of the equations' correlation
    start_jacobian: np.ndarray  # (n, k, p)
    equations: CalibrationEquations | _BacklashEquations
    warnings: list[str]
    started: float
    workspace: Workspace
    tolerance: float

    @property
    def unknowns(self) -> int:
        """Free parameters, held values and lost motions the data must determine."""
        return len(self.free) + len(np.unique(self.measurements.plane)) * self.operator.n_equations + len(self.legs)

    @property
    def n_equations(self) -> int:
        return len(self.measurements) * self.operator.n_equations

    def whiten(self, values: np.ndarray) -> np.ndarray:
        """σ-weighted residuals (n·k,) or Jacobian rows (n·k, m) made independent and of unit variance."""
        return scipy.linalg.solve_triangular(self.whitener, values, lower=True, check_finite=False)

    def result(self, status: IdentificationStatus, message: str, **fields) -> IdentificationResult:
        """An :class:`IdentificationResult` of this problem; what ``fields`` leaves out is empty."""
        empty = unsolved_fields(self.free, len(self.measurements), self.operator.n_equations)
        return IdentificationResult(
            status=status,
            message=message,
            operator=self.operator,
            gauge=self.fixed,
            budget_rms=float(np.sqrt(np.mean(self.sigma**2))),
            budget=self.budget,
            wall=time.perf_counter() - self.started,
            warnings=tuple(self.warnings),
            equations=self.n_equations,
            unknowns=self.unknowns,
            workspace=self.workspace,
            tolerance=self.tolerance,
            **{**empty, **fields},
        )


def _check(
    model: Geometry,
    measurements: Measurements,
    travel: float,
    budget: ErrorBudget,
    gauge: Sequence[str] | None,
    source: str,
    estimate_backlash: bool,
    workspace: Workspace,
    tolerance: float,
) -> _Problem:
    """Validate the data and build the weighted equations (raises on data that cannot be used at all)."""
    started = time.perf_counter()
    operator = measurements.operator
    measurements.validate(model, travel, source)
    names = operator.parameters_for(model)
    fixed = tuple(gauge) if gauge is not None else tuple(n for n, _ in structural_gauge(model, names))
    parameter_index(list(fixed))
    free = tuple(n for n in names if n not in fixed)
    offsets = _offsets(measurements, travel)
    legs = backlash_legs(measurements) if estimate_backlash else []
    if len(legs) == 6:
        budget = dataclasses.replace(budget, lost_motion=0.0)
    warnings = list(measurements.notes)
    if measurements.directions is None:
        warnings.append(
            f"{source}: no dir1..dir6 columns (each leg's last direction of motion), so backlash is not "
            f"modelled: the error budget counts ±{budget.lost_motion * 1e3 / 2:g} µm per leg for it instead"
        )
    elif estimate_backlash and len(legs) < 6:
        unseen = [f"leg{leg + 1}" for leg in range(6) if leg not in legs]
        warnings.append(
            f"{source}: {', '.join(unseen)} approached from one side only (fewer than 3 rows each way): "
            "their backlash is not estimated; the error budget counts it instead"
        )
    start = forward_kinematics(model, measurements.dq)
    if not start.success:
        raise KinematicsError(f"{source}: the model's forward kinematics fails for some rows ({start.message})")
    start_jacobian = observable_jacobian(model, operator, start.poses, names, offsets)  # (n, k, p)
    leg_sensitivity = -start_jacobian[:, :, [names.index(f"q_off{i}") for i in range(1, 7)]]
    contacts = point_positions(start.poses, operator.sensing_points(model))[..., :2]  # (n, k, 2) in {W}
    covariance = budget.covariance(leg_sensitivity, contacts)
    sigma = np.sqrt(np.diag(covariance)).reshape(len(measurements), -1)
    correlation = covariance / np.outer(sigma.reshape(-1), sigma.reshape(-1))
    whitener = np.linalg.cholesky(correlation)
    equations = CalibrationEquations(
        model, operator, measurements.dq, measurements.plane, sigma=sigma, parameters=free, offsets=offsets
    )
    if legs:
        equations = _BacklashEquations(equations, measurements.directions, legs)
    return _Problem(
        model=model,
        measurements=measurements,
        operator=operator,
        source=source,
        names=names,
        fixed=fixed,
        free=free,
        legs=legs,
        budget=budget,
        sigma=sigma,
        whitener=whitener,
        start_jacobian=start_jacobian,
        equations=equations,
        warnings=warnings,
        started=started,
        workspace=workspace,
        tolerance=tolerance,
    )


def _identifiability(problem: _Problem) -> tuple[int, IdentificationResult | None]:
    """The rank with the held values eliminated, and a refusal if the free parameters are not all identifiable."""
    names, free = problem.names, problem.free
    weighted = problem.start_jacobian / problem.sigma[:, :, None]
    centred = centered_rows(weighted, problem.measurements.plane, weights=1.0 / problem.sigma)
    rank = numerical_rank(centred)[0]
    free_rank = numerical_rank(centred[:, [names.index(n) for n in free]])[0]
    if free_rank == len(free):
        return rank, None
    report = analyse(centred, names, problem.model)
    beyond = tuple(d.describe() for d in report.unobservable if d.kind is None or not d.kind.structural)
    message = (
        f"{problem.source}: the configurations cannot identify every parameter outside the gauge "
        f"{list(problem.fixed)}: rank {rank} of {len(names)}, {len(free) - free_rank} more direction(s) unobservable"
    )
    return rank, problem.result(IdentificationStatus.RANK_DEFICIENT, message, rank=rank, unobservable=beyond)


def _solve(problem: _Problem, max_nfev: int, jacobian: str):
    """``least_squares`` from the model, with each iteration's cost and parameters recorded."""
    history_cost: list[float] = []
    history_values: list[np.ndarray] = []
    p = len(problem.free)

    def record(intermediate_result: scipy.optimize.OptimizeResult) -> None:  # scipy passes by this name
        history_cost.append(float(intermediate_result.cost))
        history_values.append(np.array(intermediate_result.x[:p]))

    equations = problem.equations
    lost = slice(p, p + len(problem.legs))

    def jac(theta: np.ndarray) -> np.ndarray:
        return problem.whiten(equations.jacobian(theta))

    def solve(start: np.ndarray, lower: np.ndarray, budget: int):
        return scipy.optimize.least_squares(
            lambda theta: problem.whiten(equations.residuals(theta)),
            start,
            jac=jac if jacobian == "exact" else jacobian,
            bounds=(lower, np.inf),
            method="trf",
            x_scale="jac",
            ftol=1e-15,
            xtol=1e-15,
            gtol=1e-15,
            max_nfev=budget,
            callback=record,
        )

    # unbounded first (fast); a lost motion that came out negative is then held at its bound, 0
    free = np.full(equations.initial_unknowns().shape, -np.inf)
    solution = solve(equations.initial_unknowns(), free, max_nfev)
    if solution.status > 0 and np.any(solution.x[lost] < 0.0):
        start, lower = solution.x.copy(), free.copy()
        lower[lost] = 0.0
        start[lost] = np.maximum(start[lost], 1e-9)  # strictly inside the bound
        nfev = solution.nfev
        solution = solve(start, lower, max_nfev)
        solution.nfev += nfev
    else:
        solution.active_mask = np.zeros(solution.x.shape, dtype=int)
    return solution, np.array(history_cost), np.array(history_values).reshape(-1, p)


def _estimates(
    problem: _Problem, solution, whitened: np.ndarray
) -> tuple[np.ndarray, np.ndarray, dict[str, tuple[float, float]]]:
    """Parameter values and covariance at the solution, the legs' offsets as an extending approach sees them.

    The leg offsets reported are q_off − β (the lag β taken off): what an
    extending approach reaches, what the unidirectional approach identifies
    directly, and what the calibrated machine file holds.
    """
    p, legs = len(problem.free), problem.legs
    covariance = fit_covariance(whitened, 2.0 * float(solution.cost), problem.n_equations - problem.unknowns)
    backlash = {
        f"leg{leg + 1}": (2.0 * float(solution.x[p + j]), 2.0 * float(np.sqrt(covariance[p + j, p + j])))
        for j, leg in enumerate(legs)
    }
    transform = _to_parameters(problem, covariance.shape[0])
    return transform @ solution.x, transform @ covariance @ transform.T, backlash


def _to_parameters(problem: _Problem, unknowns: int) -> np.ndarray:
    """(p, u): the unknowns (parameters, held values, lost motions) to the parameters as reported (q_off − β)."""
    p = len(problem.free)
    transform = np.zeros((p, unknowns))
    transform[:, :p] = np.eye(p)
    for j, leg in enumerate(problem.legs):
        transform[problem.free.index(f"q_off{leg + 1}"), p + j] = -1.0
    return transform


def _measurement_bias(problem: _Problem, jacobian: np.ndarray, whitened: np.ndarray) -> MeasurementBias | None:
    """How the legs' lead during the measurement shifts the solved fit (``jacobian`` σ-weighted at it, and
    whitened); none if a leg offset is held fixed."""
    names = [f"q_off{leg}" for leg in range(1, 7)]
    if not set(names) <= set(problem.free):
        return None
    offsets = jacobian[:, [problem.free.index(name) for name in names]]
    lead = error_columns(offsets, problem.measurements.dq, None, problem.operator.n_equations)["lead"]
    shift = fitted_shift(whitened, problem.whiten(lead))
    return MeasurementBias(lead=_to_parameters(problem, jacobian.shape[1]) @ shift)


def identify(
    model: Geometry,
    measurements: Measurements | SetupData,
    *,
    setup: ReferenceSetup | None = None,
    travel: float | None = None,
    budget: ErrorBudget | None = None,
    gauge: Sequence[str] | None = None,
    max_nfev: int | None = None,
    source: str | None = None,
    estimate_backlash: bool = True,
    jacobian: str = "exact",
    workspace: Workspace | None = None,
    tolerance: float | None = None,
) -> IdentificationResult:
    """Identify the parameters of a machine from its measurement file, and say whether they can be used.

    Parameters
    ----------
    model : Geometry
        The starting model (the design machine); supplies the gauge's values.
    measurements : Measurements or SetupData
        The plate's measurement file (one indicator column: C1; three: C3), or a set-up's rows
        (:func:`calib.acquisition.setup_measurements.read_setup_measurements`), with ``setup``.
    setup : ReferenceSetup, optional
        The set-up of references the rows are over (conventions §19): the fit is then over every
        unknown of the set-up (:func:`calib.estimation.setup_fit.identify_setup`), held to the same
        rules and returning the same result; ``travel``, ``estimate_backlash`` and ``jacobian`` are
        the plate's.
    travel : float, mm, optional
        Indicator travel: readings are offsets from mid-travel, where the
        machine file's ball points are (default: the default sensing's).
    budget : ErrorBudget, optional
        The error model (default: the paper's sensing, 5 µm backlash, P3 screws; over a set-up,
        whose configurations are approached one way, without the backlash term).
    gauge : sequence of str, optional
        Parameters to fix; default the set-up's structural gauge.
    max_nfev : int, optional
        Solver evaluations before "not converged" (default 200; over a set-up 100).
    source : str, optional
        How messages name the data (default ``measurements``; over a set-up, the set-up).
    estimate_backlash : bool
        Where the file records each leg's last direction (``dir1..dir6``) and
        a leg was seen both ways, estimate its lost motion too (bounded at 0);
        the budget's backlash term then drops out for it.
    jacobian : {"exact", "2-point"}
        The exact Jacobian (default), or scipy's finite differences (for comparison only).
    workspace : Workspace, optional
        Where the accuracy is claimed (default: :class:`Workspace`'s).
    tolerance : float, mm, optional
        The predicted accuracy over the workspace (95th percentile of the largest
        error) a fit must meet (default the sensing defaults' 50 µm).

    Raises
    ------
    MeasurementError
        If the file's data cannot be used at all (see :meth:`Measurements.validate`).
    """
    if isinstance(measurements, SetupData) or setup is not None:
        if setup is None or not isinstance(measurements, SetupData):
            raise HexcalError("identify: a set-up's rows (SetupData) and their set-up go together; give both")
        return identify_setup(
            model,
            setup,
            measurements,
            budget=budget,
            gauge=gauge,
            workspace=workspace,
            tolerance=tolerance,
            source=source,
            **({} if max_nfev is None else {"max_nfev": max_nfev}),
        )
    max_nfev = 200 if max_nfev is None else max_nfev
    source = "measurements" if source is None else source
    travel = defaults.SENSING.indicator_travel if travel is None else travel
    workspace = workspace or Workspace()
    tolerance = defaults.SENSING.tolerance if tolerance is None else float(tolerance)
    problem = _check(
        model, measurements, travel, budget or ErrorBudget(), gauge, source, estimate_backlash, workspace, tolerance
    )
    rank, refusal = _identifiability(problem)
    if refusal is not None:
        return refusal
    few = too_few_equations(
        source,
        problem.n_equations,
        problem.unknowns,
        f"{len(problem.free)} parameters, {problem.unknowns - len(problem.free) - len(problem.legs)} held values, "
        f"{len(problem.legs)} lost motions",
        "spread over the planes",
    )
    if few is not None:
        return problem.result(IdentificationStatus.TOO_FEW_EQUATIONS, few, rank=rank)
    try:
        solution, cost_history, value_history = _solve(problem, max_nfev, jacobian)
        at_solution = problem.equations.jacobian(solution.x)  # σ-weighted, not whitened
        whitened = problem.whiten(at_solution)
        values, covariance, backlash = _estimates(problem, solution, whitened)
    except KinematicsError as error:
        message = f"{source}: the solver left the workspace ({error})"
        return problem.result(IdentificationStatus.NOT_CONVERGED, message, rank=rank)
    except RankDeficientError:
        message = f"{source}: the Jacobian at the solution does not determine every unknown"
        return problem.result(IdentificationStatus.RANK_DEFICIENT, message, rank=rank)
    k = problem.operator.n_equations
    normalised = problem.equations.residuals(solution.x).reshape(-1, k)
    residuals = normalised * problem.sigma
    residual_rms = float(np.sqrt(np.mean(residuals**2)))
    budget_rms = float(np.sqrt(np.mean(problem.sigma**2)))
    chi2, dof = 2.0 * float(solution.cost), problem.n_equations - problem.unknowns
    chi2_p = chi2_survival(chi2, dof)
    converged = solution.status > 0
    geometry = dataclasses.replace(
        Geometry.from_parameters(values, model, problem.free), name=f"{model.name}-calibrated"
    )
    at_bound = tuple(
        f"leg{leg + 1}" for j, leg in enumerate(problem.legs) if solution.active_mask[len(problem.free) + j]
    )
    accuracy, bias = None, None
    if converged:
        bias = _measurement_bias(problem, at_solution, whitened)
        accuracy = predict_accuracy(
            geometry,
            covariance,
            problem.free,
            workspace.poses(geometry),
            lead_sigma=problem.budget.lead_sigma,
            bias=bias,
        )
    fit = fit_line(chi2, dof, chi2_p, residual_rms, budget_rms)
    signatures = _signatures(problem, solution.x, at_solution, whitened) if converged else ()
    status, message = verdict(
        source,
        stopped=None if accuracy is not None else str(solution.message),
        solved=f"converged in {len(cost_history)} iterations ({solution.nfev} evaluations)",
        fit=fit,
        chi2_p=chi2_p,
        worst=lambda: worst_rows(row_labels(measurements.plane, measurements.config), normalised),
        accuracy=accuracy,
        tolerance=problem.tolerance,
        remedy="add configurations or planes (a taller spread of heights, more of the table), or relax --tolerance-um",
        signatures=signatures,
    )
    if at_bound:
        problem.warnings.append(
            f"the lost motion of {', '.join(at_bound)} ended at its bound, 0: that leg shows no backlash "
            "(or the data hold an error that looks like negative play)"
        )
    return problem.result(
        status,
        message,
        geometry=geometry if converged else None,
        values=values,
        standard_errors=np.sqrt(np.diag(covariance)),
        covariance=covariance,
        rank=rank,
        cost_history=cost_history,
        value_history=value_history,
        residuals=residuals,
        residual_rms=residual_rms,
        held_values=problem.equations.held_values(solution.x),
        nfev=int(solution.nfev),
        backlash=backlash,
        converged=bool(converged),
        chi2=chi2,
        chi2_p=chi2_p,
        accuracy=accuracy,
        at_bound=at_bound,
        normalised=normalised,
        signatures=signatures,
        bias=bias,
    )


def _signatures(
    problem: _Problem, theta: np.ndarray, jacobian: np.ndarray, whitened_jacobian: np.ndarray
) -> tuple[SignatureTest, ...]:
    """The signature tests of the solved fit (:mod:`calib.estimation.adequacy`; ``jacobian`` σ-weighted at ``theta``,
    and whitened); none if a leg offset is held fixed."""
    names = [f"q_off{leg}" for leg in range(1, 7)]
    if not set(names) <= set(problem.free):
        return ()
    m = problem.measurements
    return signature_tests(
        whitened_jacobian,
        problem.whiten(problem.equations.residuals(theta)),
        problem.whiten,
        jacobian[:, [problem.free.index(name) for name in names]],
        m.dq,
        m.time,
        problem.operator.n_equations,
        {"lead": problem.budget.lead_sigma, "drift": problem.budget.thermal_drift},
    )
