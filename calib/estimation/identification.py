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
(:func:`calib.estimation.result.verdict`): both conclude through
:class:`calib.estimation.result.FitContext`.

:func:`identify` takes its steps — check the data, count what it can support,
solve, the covariance, the adequacy of the model, the accuracy over the working
volume — and returns an :class:`~calib.estimation.result.IdentificationResult` whose
:class:`~calib.estimation.result.IdentificationStatus` names the first rule a fit broke (or ``ok``). A
refused fit keeps its solution (``geometry``) for inspection and ``--accept``,
but is never a calibrated machine by default.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Sequence

import numpy as np
import scipy.linalg
import scipy.optimize

from calib import defaults
from calib.acquisition.measurements import Measurements
from calib.acquisition.setup_measurements import SetupData
from calib.errors import HexcalError
from calib.estimation.accuracy import LEG_OFFSETS, MeasurementBias, predict_accuracy
from calib.estimation.adequacy import ResidualNull, SignatureTest, diagnose
from calib.estimation.backlash import (
    LostMotions,
    at_bound_note,
    backlash_legs,
    lost_motions,
    one_sided,
    solve_at_bound,
    to_reported,
)
from calib.estimation.equations import CalibrationEquations, KinematicsError, observable_jacobian
from calib.estimation.observability import (
    RankDeficientError,
    analyse,
    centered_rows,
    fit_covariance,
    numerical_rank,
    structural_gauge,
)
from calib.estimation.result import FitContext, IdentificationResult, IdentificationStatus, row_labels
from calib.estimation.setup_fit import identify_setup
from calib.estimation.use import UseConditions, rigid_readings, systematic_leg_errors
from calib.machine.geometry import Geometry
from calib.machine.kinematics import forward_kinematics, point_positions
from calib.machine.parameters import parameter_index
from calib.machine.workspace import Workspace
from calib.setup.budget import ErrorBudget
from calib.setup.references import ReferenceSetup


class _BacklashEquations:
    """Calibration equations with each leg's lost motion as an unknown (:class:`calib.estimation.backlash.LostMotions`).

    The unknowns are (ρ_free, β of the estimated legs, held values).
    """

    def __init__(self, base: CalibrationEquations, signs: np.ndarray, legs: list[int]) -> None:
        self.base, self.legs = base, legs
        self.measured = base.dq.copy()
        self.lag = LostMotions(signs, legs)
        self.p = len(base.parameters)
        self.offset_columns = [base.parameters.index(f"q_off{leg + 1}") for leg in legs]

    def _split(self, theta: np.ndarray) -> np.ndarray:
        self.base.dq = self.lag.extensions(self.measured, theta[self.p : self.p + len(self.legs)])  # β
        return np.concatenate([theta[: self.p], theta[self.p + len(self.legs) :]])

    def initial_unknowns(self) -> np.ndarray:
        theta = self.base.initial_unknowns()
        return np.concatenate([theta[: self.p], np.zeros(len(self.legs)), theta[self.p :]])

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        return self.base.residuals(self._split(theta))

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        full = self.base.jacobian(self._split(theta))
        lags = self.lag.columns(full[:, self.offset_columns], self.base.operator.n_equations)
        return np.concatenate([full[:, : self.p], lags, full[:, self.p :]], axis=1)

    def held_values(self, theta: np.ndarray) -> np.ndarray:
        return self.base.held_values(self._split(theta))


@dataclasses.dataclass(kw_only=True)
class _Problem(FitContext):
    """The checked inputs of a plate identification, ready for the solver."""

    measurements: Measurements
    row_poses: np.ndarray  # (n, 6) the rows' poses by the starting model
    legs: list[int]
    whitener: np.ndarray  # (n·k, n·k) lower Cholesky factor of the equations' correlation
    system: CalibrationEquations | _BacklashEquations

    def whiten(self, values: np.ndarray) -> np.ndarray:
        """σ-weighted residuals (n·k,) or Jacobian rows (n·k, m) made independent and of unit variance."""
        return scipy.linalg.solve_triangular(self.whitener, values, lower=True, check_finite=False)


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
    use: UseConditions,
    statics: Geometry,
) -> tuple[_Problem, int, IdentificationResult | None]:
    """Validate the data and build the weighted equations (raises on data that cannot be used at all); the rank
    with the held values eliminated, and a refusal if the free parameters are not all identifiable or too few
    equations are there for the unknowns."""
    started = time.perf_counter()
    operator = measurements.operator
    measurements.validate(model, travel, source)
    load = []
    if use.payload is not None:  # the declared load taken off the legs: the geometry is estimated rigid
        rigid = rigid_readings(statics, measurements.dq, use.payload)
        load = [
            f"{source}: each row's legs taken as a rigid machine's: the declared payload's deflection "
            f"({np.abs(rigid - measurements.dq).max() * 1e3:.3g} µm at most) taken off the readings"
        ]
        measurements = dataclasses.replace(measurements, dq=rigid)
    names = operator.parameters_for(model)
    fixed = tuple(gauge) if gauge is not None else tuple(n for n, _ in structural_gauge(model, names))
    parameter_index(list(fixed))
    free = tuple(n for n in names if n not in fixed)
    offsets = measurements.readings - 0.5 * travel
    legs = backlash_legs(measurements.directions) if estimate_backlash else []
    if len(legs) == 6:
        budget = dataclasses.replace(budget, lost_motion=0.0)
    warnings = [*measurements.notes, *load]
    if measurements.directions is None:
        warnings.append(
            f"{source}: no dir1..dir6 columns (each leg's last direction of motion), so backlash is not "
            f"modelled: the error budget counts ±{budget.lost_motion * 1e3 / 2:g} µm per leg for it instead"
        )
    elif estimate_backlash and len(legs) < 6:
        warnings.append(one_sided(source, legs))
    start = forward_kinematics(model, measurements.dq)
    if not start.success:
        raise KinematicsError(f"{source}: the model's forward kinematics fails for some rows ({start.message})")
    start_jacobian = observable_jacobian(model, operator, start.poses, names, offsets)  # (n, k, p)
    leg_sensitivity = -start_jacobian[:, :, [names.index(name) for name in LEG_OFFSETS]]
    contacts = point_positions(start.poses, operator.sensing_points(model))[..., :2]  # (n, k, 2) in {W}
    covariance = budget.covariance(leg_sensitivity, contacts)
    sigma = np.sqrt(np.diag(covariance)).reshape(len(measurements), -1)
    system = CalibrationEquations(
        model, operator, measurements.dq, measurements.plane, sigma=sigma, parameters=free, offsets=offsets
    )
    held = len(np.unique(measurements.plane)) * operator.n_equations
    problem = _Problem(
        source=source,
        parameters=free,
        free=free,
        gauge=fixed,
        unknowns=len(free) + held + len(legs),
        budget=budget,
        sigma=sigma,
        workspace=workspace,
        tolerance=tolerance,
        warnings=warnings,
        started=started,
        model=model,
        labels=lambda: row_labels(measurements.plane, measurements.config),
        remedy="add configurations or planes (a taller spread of heights, more of the table), or relax --tolerance-um",
        operator=operator,
        measurements=measurements,
        row_poses=start.poses,
        use=use.after(measurements.time),
        legs=legs,
        whitener=np.linalg.cholesky(covariance / np.outer(sigma.reshape(-1), sigma.reshape(-1))),  # of the correlation
        system=_BacklashEquations(system, measurements.directions, legs) if legs else system,
    )
    centred = centered_rows(start_jacobian / sigma[:, :, None], measurements.plane, weights=1.0 / sigma)
    rank = numerical_rank(centred)[0]
    free_rank = numerical_rank(centred[:, [names.index(n) for n in free]])[0]
    if free_rank == len(free):
        counted = f"{len(free)} parameters, {held} held values, {len(legs)} lost motions"
        return problem, rank, problem.too_few(counted, "spread over the planes", rank)
    beyond = tuple(d.describe() for d in analyse(centred, names, model).unobservable if d.kind is None)  # not gauge
    message = (
        f"{source}: the configurations cannot identify every parameter outside the gauge "
        f"{list(fixed)}: rank {rank} of {len(names)}, {len(free) - free_rank} more direction(s) unobservable"
    )
    return problem, rank, problem.result(IdentificationStatus.RANK_DEFICIENT, message, rank=rank, unobservable=beyond)


#: ``least_squares``' settings for the plate's fit: trust-region reflective, scaled by the Jacobian, to the last bit.
_SOLVER = {"method": "trf", "x_scale": "jac", **dict.fromkeys(("ftol", "xtol", "gtol"), 1e-15)}


def _solve(problem: _Problem, max_nfev: int, jacobian: str):
    """``least_squares`` from the model, with each iteration's cost and parameters recorded."""
    history_cost, history_values = [], []
    p = len(problem.free)

    def record(intermediate_result: scipy.optimize.OptimizeResult) -> None:  # scipy passes by this name
        history_cost.append(float(intermediate_result.cost))
        history_values.append(np.array(intermediate_result.x[:p]))

    equations = problem.system
    lost = slice(p, p + len(problem.legs))

    def jac(theta: np.ndarray) -> np.ndarray:
        return problem.whiten(equations.jacobian(theta))

    def residuals(theta: np.ndarray) -> np.ndarray:
        return problem.whiten(equations.residuals(theta))

    derivative = jac if jacobian == "exact" else jacobian
    options = {**_SOLVER, "max_nfev": max_nfev, "callback": record}

    def solve(start: np.ndarray, lower: np.ndarray):
        return scipy.optimize.least_squares(residuals, start, derivative, (lower, np.inf), **options)

    solution = solve_at_bound(solve, equations.initial_unknowns(), lost)
    return solution, np.array(history_cost), np.array(history_values).reshape(-1, p)


def _estimates(
    problem: _Problem, solution, whitened: np.ndarray, expected: float
) -> tuple[np.ndarray, np.ndarray, dict[str, tuple[float, float]], tuple[str, ...]]:
    """Parameter values and covariance at the solution, the legs' offsets as an extending approach sees them;
    each estimated leg's lost motion and its standard error, and the legs whose lost motion ended at its bound.

    The leg offsets reported are q_off − β (the lag β taken off): what an
    extending approach reaches, what the unidirectional approach identifies
    directly, and what the calibrated machine file holds. ``expected``: χ²'s mean under the error model.
    """
    p = len(problem.free)
    covariance = fit_covariance(whitened, 2.0 * float(solution.cost), expected)
    backlash, at_bound = lost_motions(problem.legs, solution, covariance, p)
    transform = _to_parameters(problem, covariance.shape[0])
    return transform @ solution.x, transform @ covariance @ transform.T, backlash, at_bound


def _to_parameters(problem: _Problem, unknowns: int) -> np.ndarray:
    """(p, u): the unknowns (parameters, held values, lost motions) to the parameters as reported (q_off − β)."""
    p = len(problem.free)
    offsets = [problem.free.index(f"q_off{leg + 1}") for leg in problem.legs]
    return to_reported(p, unknowns, offsets, p)


def _diagnostics(
    problem: _Problem, theta: np.ndarray, jacobian: np.ndarray, whitened: np.ndarray
) -> tuple[MeasurementBias | None, tuple[SignatureTest, ...], ResidualNull]:
    """How the legs' lead, the joints and the heat during the measurement shift the solved fit, its signature tests
    and χ²'s distribution (:func:`calib.estimation.adequacy.diagnose`; ``jacobian`` σ-weighted at ``theta``, and
    whitened); if a leg offset is held fixed, no shift and no tests, and χ²'s distribution without the
    declared sources."""
    if not set(LEG_OFFSETS) <= set(problem.free):
        return None, (), ResidualNull(problem.dof)
    offsets = jacobian[:, [problem.free.index(name) for name in LEG_OFFSETS]]
    residuals = problem.whiten(problem.system.residuals(theta))
    m, k = problem.measurements, problem.operator.n_equations
    systematic = systematic_leg_errors(problem.model, problem.row_poses)
    found = diagnose(
        whitened,
        residuals,
        problem.whiten,
        offsets,
        m.dq,
        m.time,
        k,
        problem.budget,
        systematic,
        dof=problem.dof,
        joint_offset=problem.use.joint_offset,
    )
    transform = _to_parameters(problem, jacobian.shape[1])
    heat = None if found.heat is None else transform @ found.heat
    return MeasurementBias(transform @ found.lead, transform @ found.at_use, heat), found.tests, found.null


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
    use: UseConditions | None = None,
    statics: Geometry | None = None,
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
        without the backlash term). Over a set-up too, each leg's lost motion is estimated where its
        rows show the leg both ways (``dir1..dir6``), the budget's backlash term out where every leg's is.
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
    use : UseConditions, optional
        The machine at use the statement holds for (:mod:`calib.estimation.use`: the working
        period, the tool, the legs from either direction and what is declared of the screws'
        lead, the joints and the payload); default :class:`UseConditions`' defaults.
    statics : Geometry, optional
        The machine whose statics give each leg's force under a declared payload (without one it is not
        used). By default, under a payload, the fit is made twice: on ``model``'s statics, then on the
        rigid machine that first fit found — the design's joints, millimetres off, put the forces a
        percent off, 0.2–0.3 µm of a 20 µm sag, which the χ² test sees once the screws' periodic error
        is modelled (conventions §17). The result is the second fit's; its ``wall`` covers both.

    Raises
    ------
    MeasurementError
        If the file's data cannot be used at all (see :meth:`Measurements.validate`).
    """
    if isinstance(measurements, SetupData) != (setup is not None):
        raise HexcalError("identify: a set-up's rows (SetupData) and their set-up go together; give both")
    workspace = workspace or Workspace()
    tolerance = defaults.SENSING.tolerance if tolerance is None else float(tolerance)
    use = use or UseConditions()
    if statics is None and use.payload is not None:  # the forces on the machine found, not on the design
        fit = functools.partial(
            identify,
            model,
            measurements,
            setup=setup,
            travel=travel,
            budget=budget,
            gauge=gauge,
            max_nfev=max_nfev,
            source=source,
            estimate_backlash=estimate_backlash,
            jacobian=jacobian,
            workspace=workspace,
            tolerance=tolerance,
            use=use,
        )
        first = fit(statics=model)
        if first.geometry is None:  # refused before a machine was found: the design's forces are the fit's
            return first
        # the rigid machine it found (its geometry is the loaded one's point-joint equivalent, µm off)
        found = dict(zip(first.parameters, first.values, strict=True))
        machine = tuple(name for name in first.parameters if name in model.parameter_names)
        second = fit(statics=Geometry.from_parameters(np.array([found[name] for name in machine]), model, machine))
        return dataclasses.replace(second, wall=first.wall + second.wall)
    statics = model if statics is None else statics
    if setup is not None:
        nfev = 100 if max_nfev is None else max_nfev
        return identify_setup(
            model, setup, measurements, budget, gauge, workspace, nfev, tolerance, source, use, statics=statics
        )
    source = "measurements" if source is None else source
    travel = defaults.SENSING.indicator_travel if travel is None else travel
    problem, rank, refusal = _check(
        model,
        measurements,
        travel,
        budget or ErrorBudget(),
        gauge,
        source,
        estimate_backlash,
        workspace,
        tolerance,
        use,
        statics,
    )
    if refusal is not None:
        return refusal
    try:
        solution, cost_history, value_history = _solve(problem, 200 if max_nfev is None else max_nfev, jacobian)
        at_solution = problem.system.jacobian(solution.x)  # σ-weighted, not whitened
        whitened = problem.whiten(at_solution)
        bias, signatures, null = _diagnostics(problem, solution.x, at_solution, whitened)
        values, covariance, backlash, at_bound = _estimates(problem, solution, whitened, null.mean)
    except KinematicsError as error:
        message = f"{source}: the solver left the workspace ({error})"
        return problem.result(IdentificationStatus.NOT_CONVERGED, message, rank=rank)
    except RankDeficientError:
        message = f"{source}: the Jacobian at the solution does not determine every unknown"
        return problem.result(IdentificationStatus.RANK_DEFICIENT, message, rank=rank)
    normalised = problem.system.residuals(solution.x).reshape(-1, problem.operator.n_equations)
    if at_bound:
        problem.warnings.append(at_bound_note(at_bound))

    def assess(geometry: Geometry) -> dict[str, object]:
        poses = workspace.poses(geometry)
        accuracy = predict_accuracy(
            geometry,
            covariance,
            problem.free,
            poses,
            problem.budget.lead_sigma,
            bias=bias,
            use=problem.use,
            budget=problem.budget,
            grid_per_axis=workspace.per_axis,
        )
        return {"accuracy": accuracy, "signatures": signatures, "bias": bias, "chi2_null": null}

    return problem.conclude(
        solution,
        solved=f"converged in {len(cost_history)} iterations ({solution.nfev} evaluations)",
        assess=assess,
        values=values,
        covariance=covariance,
        residuals=normalised * problem.sigma,
        normalised=normalised,
        rank=rank,
        cost_history=cost_history,
        value_history=value_history,
        held_values=problem.system.held_values(solution.x),
        backlash=backlash,
        at_bound=at_bound,
    )
