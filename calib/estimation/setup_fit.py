"""What a set-up's data determine, and the identification over a set-up (conventions §19).

:func:`assess_setup` gives the rank, null space and predicted accuracy (the
statement of conventions §17) of a set-up's configurations under the error model,
before anything is measured; :func:`identify_setup` identifies the machine, the
mountings' balls, the squares and the held values from a set-up's measurements
(generalised least squares), with its rank guard (:func:`setup_identifiability`),
into the plate's :class:`~calib.estimation.result.IdentificationResult` under the
plate's verdict (:func:`calib.estimation.result.verdict`).
The equations are :mod:`calib.estimation.reference_equations`'.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from calib.acquisition.measurements import MeasurementError
from calib.acquisition.setup_measurements import SetupData, setup_groups, setup_row_labels
from calib.estimation.accuracy import (
    LEAD_SCALES,
    PERIODIC_TERMS,
    MeasurementBias,
    PredictedAccuracy,
    fitted_shift,
    predict_accuracy,
)
from calib.estimation.adequacy import diagnose, error_columns
from calib.estimation.backlash import (
    LostMotions,
    at_bound_note,
    backlash_legs,
    lag_names,
    lost_motions,
    one_sided,
    solve_at_bound,
    to_reported,
)
from calib.estimation.equations import KinematicsError
from calib.estimation.observability import (
    RANK_TOLERANCE,
    NullDirection,
    fit_covariance,
    numerical_rank,
    parameter_covariance,
    structural_gauge_of,
)
from calib.estimation.reference_equations import (
    DRIFT_RATES,
    SetupRows,
    approach_sides,
    certified_map,
    contacts,
    equation_covariance,
    prior_rows,
    reference_jacobian,
    reference_values,
    screw_terms,
    unknown_names,
    unknown_unit,
)
from calib.estimation.result import FitContext, IdentificationResult, IdentificationStatus
from calib.estimation.use import UseConditions, predicted_play, rigid_readings, systematic_leg_errors
from calib.machine.geometry import Geometry
from calib.machine.kinematics import inverse_kinematics
from calib.machine.screws import ScrewCompensation, periodic_travel
from calib.machine.workspace import Workspace
from calib.setup.budget import ErrorBudget
from calib.setup.references import ReferenceSetup, with_unknowns


# ---------------------------------------------------------------------- assessment
@dataclasses.dataclass(frozen=True)
class SetupAssessment:
    """What a set-up's data can determine, under the error model.

    Attributes
    ----------
    setup : str
    equations, unknowns, rank : int
        Rows, columns (gauge removed; approached both ways, each leg's lag among them) and the numerical
        rank of the whitened Jacobian.
    null_space : (u, d) ndarray
        Orthonormal basis of the undetermined directions (d = unknowns − rank).
    names : tuple of str
        The columns: the set-up's unknowns (:func:`calib.estimation.reference_equations.unknown_names`), then
        approached both ways each leg's lag β, half its lost motion (:func:`calib.estimation.backlash.lag_names`).
    accuracy : PredictedAccuracy or None
        The statement over the working volume (full rank only).
    covariance : (u, u) ndarray or None
        Of the unknowns (full rank only), in their units (mm, rad, lead scales), the leg offsets as the fit
        reports them (q_off − β where the lags are estimated).
    """

    setup: str
    equations: int
    unknowns: int
    rank: int
    null_space: np.ndarray
    names: tuple[str, ...]
    accuracy: PredictedAccuracy | None
    covariance: np.ndarray | None = None

    @property
    def lost_motions(self) -> int:
        """The legs whose lost motion the identification will estimate (their lags among the unknowns)."""
        return sum(name in lag_names(range(6)) for name in self.names)

    def sigma(self, name: str) -> float:
        """Predicted 1σ of one unknown (NaN if the data do not determine it)."""
        if self.covariance is None:
            return math.nan
        return float(np.sqrt(self.covariance[self.names.index(name), self.names.index(name)]))


def assess_setup(
    geometry: Geometry,
    setup: ReferenceSetup,
    rows: SetupRows,
    gauge: Sequence[str] | None = None,
    budget: ErrorBudget | None = None,
    workspace: Workspace | None = None,
    use: UseConditions | None = None,
    both_ways: bool = True,
) -> SetupAssessment:
    """Rank, null space and the predicted accuracy of a set-up's data (generalised least squares).

    The equations' covariance: each reading's independent part (indicator, encoder,
    backlash, periodic lead, through ∂h/∂q) and each reference's map as its own
    correlated field over its plane (flatness, side); the squares' squareness as a
    prior of its certified size. The accuracy is the statement of conventions §17.
    ``both_ways``: the rows are approached both ways, as a set-up's procedure does with the paper's
    approach (:func:`calib.estimation.reference_equations.approach_sides`), so the identification
    estimates each leg's lost motion where a leg is seen both ways: its lag is an unknown of its
    own, and where every leg's is, the budget's backlash term drops out (the plate's design counts them
    so). The default budget is the default sensing's with the backlash term out.
    """
    setup.check_on(geometry)
    declared = budget or ErrorBudget(lost_motion=0.0)  # lost motions estimated, as identify does
    budget = modelled(setup, declared)
    workspace = workspace or Workspace()
    gauge = structural_gauge_of(geometry) if gauge is None else tuple(gauge)
    parameters = tuple(name for name in geometry.parameter_names if name not in set(gauge))
    pitch = (use or UseConditions()).lead_pitch
    jacobian, names = reference_jacobian(geometry, setup, rows, parameters, pitch=pitch)
    offset_columns = [names.index(f"q_off{i}") for i in range(1, 7)]
    legs = jacobian[:, offset_columns]
    directions = np.repeat(approach_sides(rows, both_ways)[:, None], 6, axis=1)  # what the rows will record
    estimated = backlash_legs(directions)  # the identification's rule
    if len(estimated) == 6:
        budget = dataclasses.replace(budget, lost_motion=0.0)
    columns = (*names, *lag_names(estimated))
    if estimated:
        jacobian = np.hstack([jacobian, LostMotions(directions, estimated).columns(legs[:, estimated])])
    _, world = contacts(geometry, setup, rows)
    whitener = np.linalg.cholesky(equation_covariance(setup, rows, world, legs, budget))
    prior = prior_rows(setup, names)[0]
    prior = np.hstack([prior, np.zeros((len(prior), len(estimated)))]) if estimated else prior
    whitened = np.vstack([np.linalg.solve(whitener, jacobian), prior])
    rank, _ = numerical_rank(whitened)
    _, _, vt = np.linalg.svd(whitened, full_matrices=True)
    accuracy, full = None, None
    if rank == len(columns):
        full = parameter_covariance(whitened)  # the one covariance, its rank guard included
        whiten = _whitening(whitener, len(whitened) - len(jacobian))
        use = (use or UseConditions()).with_play(predicted_play(estimated, full, len(names), use))
        lead = error_columns(legs, inverse_kinematics(geometry, rows.poses), None, 1)["lead"]
        systematic = np.einsum("mi,mie->me", legs, systematic_leg_errors(geometry, rows.poses))
        shift, at_use = fitted_shift(whitened, whiten(lead)), fitted_shift(whitened, whiten(systematic))
        if estimated:  # the leg offsets as the fit reports them, q_off − β
            transform = to_reported(len(columns), len(columns), [offset_columns[leg] for leg in estimated], len(names))
            full, shift, at_use = transform @ full @ transform.T, transform @ shift, transform @ at_use
        at_use_budget = tables_left(budget, geometry, use.lead_pitch, declared.lead_periodic)
        bias = _bias(setup, len(names), shift, at_use, None)
        accuracy = _statement(geometry, setup, names, parameters, full, at_use_budget, workspace, use, bias)
    return SetupAssessment(setup.name, len(rows.poses), len(columns), rank, vt[rank:].T, columns, accuracy, full)


def modelled(setup: ReferenceSetup, budget: ErrorBudget) -> ErrorBudget:
    """The error budget of a set-up's equations: without the screws' periodic error where the set-up models it
    (its estimate's error then holds it, in the equations and at use, besides :func:`tables_left`)."""
    return dataclasses.replace(budget, lead_periodic=0.0) if setup.periodic_model else budget


def tables_left(budget: ErrorBudget, geometry: Geometry, pitch: float, declared: float | None = None) -> ErrorBudget:
    """The budget at use of a fit that modelled the screws' periodic error (``budget``: :func:`modelled`'s): what the
    controller's tables leave of it by their linear interpolation, held as a periodic error of that size (1σ
    amplitude) — the calibrated machine's tables where it has them, else (a design) the ``declared`` class's
    v2πp (mm) through tables over this stroke at the screws' lead ``pitch`` (mm). Unchanged where the periodic
    error was not modelled (``budget`` still holds it) or ``declared`` is None."""
    if budget.lead_periodic > 0.0:
        return budget
    table = geometry.screw_table
    if table is not None and table.periodic:
        left = table.table_residual()
    elif declared:  # the residual is linear in the amplitude: one of σ = v2πp / 4 through tables of this stroke
        sigma = declared / 4.0
        unit = ScrewCompensation(sine=(sigma,) * 6, cosine=(0.0,) * 6, pitch=pitch).tabled(geometry.stroke)
        left = unit.table_residual()
    else:
        return budget
    return dataclasses.replace(budget, lead_periodic=4.0 * left)


def session_hours(setup: ReferenceSetup, data: SetupData, source: str) -> np.ndarray | None:
    """Each row's machine time from the session's mean time, (n,) h, where the set-up's drift model needs it (None:
    no drift model).

    Each leg's drift is r (t − t̄): the leg offsets are the legs' at the mean time, as without the model
    (:meth:`calib.estimation.use.UseConditions.after`), and uncorrelated with the rates. Taken to the session's end
    they would carry each rate's error over half the session, where the truth's datum at home takes up what the
    legs share of the drift.
    """
    if not setup.drift_model:
        return None
    if data.time is None or not np.ptp(data.time) > 0.0:
        raise MeasurementError(
            f"{source}: the set-up's drift model (drift_model = true) needs each row's machine time, and a session "
            "over time: the measurement file has no time_s column, or every row has one time"
        )
    time_s = np.asarray(data.time, dtype=float)
    return (time_s - time_s.mean()) / 3600.0


def _whitening(whitener: np.ndarray, priors: int) -> Callable[[np.ndarray], np.ndarray]:
    """Columns (n, e) of the readings, unwhitened, to rows of a set-up's whitened system: the priors' ``priors``
    rows below see none of them."""
    return lambda extra: np.vstack([np.linalg.solve(whitener, extra), np.zeros((priors, extra.shape[1]))])


def _bias(
    setup: ReferenceSetup, unknowns: int, shift: np.ndarray, at_use: np.ndarray | None, heat: np.ndarray | None
) -> MeasurementBias:
    """How the declared sources shifted a set-up's first ``unknowns`` unknowns (the lags' rows out): the lead's
    ``shift`` (none where the lead model estimates it), the joints' ``at_use`` and the legs' drift ``heat``, each
    (u, 6) from :func:`calib.estimation.adequacy.diagnose` (None: not given)."""
    lead = np.zeros((unknowns, 6)) if setup.lead_model else shift[:unknowns]
    return MeasurementBias(lead, *(None if extra is None else extra[:unknowns] for extra in (at_use, heat)))


def _statement(
    geometry: Geometry,
    setup: ReferenceSetup,
    names: Sequence[str],
    parameters: Sequence[str],
    covariance: np.ndarray,
    budget: ErrorBudget,
    workspace: Workspace,
    use: UseConditions,
    bias: MeasurementBias,
) -> PredictedAccuracy:
    """The statement of §17 from a set-up's covariance: the machine's parameters, and with the lead
    model the estimated lead scales (jointly, as the controller compensates them) instead of the declared lead
    (without it, the declared lead at use and as it shifted the fit); at ``use``, with ``bias`` over the unknowns
    ``names`` (:func:`_bias`)."""
    chosen = [*parameters, *screw_terms(setup)]
    keep = [names.index(name) for name in chosen]
    bias = bias.rows(keep)
    lead_sigma = 0.0 if setup.lead_model else budget.lead_sigma
    poses = workspace.poses(geometry)
    return predict_accuracy(
        geometry,
        covariance[np.ix_(keep, keep)],
        chosen,
        poses,
        lead_sigma,
        bias=bias,
        use=use,
        budget=budget,
        grid_per_axis=workspace.per_axis,
    )


# ---------------------------------------------------------------------- identification over a set-up
#: What a set-up's statement is: measured for one embedded set-up, a prediction for any other.
SETUP_CAVEAT = (
    "a prediction of the error model: docs/accuracy.md holds plate+square+gauge-blocks to it against the virtual "
    "machine (physics, the precision profile, 20 seeds) and gives plate+square's and plate+gauge-blocks' median "
    "ratio to the truth; a set-up file of your own is not measured there"
)


def identify_setup(
    model: Geometry,
    setup: ReferenceSetup,
    data: SetupData,
    budget: ErrorBudget | None,
    gauge: Sequence[str] | None,
    workspace: Workspace,
    max_nfev: int,
    tolerance: float,
    source: str | None,
    use: UseConditions | None = None,
    statics: Geometry | None = None,
) -> IdentificationResult:
    """Identify the machine, the mountings' balls, the squares and the held values from a set-up's data.

    Started from ``model`` and the set-up's nominal values; the equations'
    covariance is taken at the start (as the plate's fit does), the squares'
    squareness held to its certificate by a prior. Where the rows record each leg's last
    direction and a leg was approached both ways (:func:`calib.estimation.backlash.backlash_legs`),
    its lost motion is estimated as the plate's is: its lag an unknown bounded at 0, the leg offsets
    reported as q_off − β, the budget's backlash term out where every leg's is. Held to the plate's rules
    (:func:`calib.estimation.result.verdict`): every unknown determined, enough equations
    per unknown, converged, χ² and the signature tests consistent with the error model,
    the statement over ``workspace`` within ``tolerance`` (mm). The declared payload's forces are taken on
    ``statics`` (default ``model``). Call it through :func:`calib.estimation.identification.identify`, which
    gives the defaults and fits twice under a payload (its ``statics``).
    """
    from scipy.linalg import solve_triangular
    from scipy.optimize import least_squares

    from calib.machine.kinematics import forward_kinematics

    started = time.perf_counter()
    source = f"set-up {setup.name}" if source is None else source
    if len(data.dq) == 0:
        raise MeasurementError(f"{source}: no rows")
    setup.check_on(model)
    budget = modelled(setup, budget or ErrorBudget(lost_motion=0.0))
    gauge = structural_gauge_of(model) if gauge is None else tuple(gauge)
    parameters = tuple(name for name in model.parameter_names if name not in set(gauge))
    base = unknown_names(setup, parameters)  # the equations' own unknowns (reference_jacobian's columns)
    hours = session_hours(setup, data, source)
    names = (*base, *(DRIFT_RATES if hours is not None else ()))
    p, b, u = len(parameters), len(base), len(names)
    use = (use or UseConditions()).after(data.time)
    # the declared load taken off (its forces on ``statics``, default ``model``): the geometry is estimated rigid
    dq = rigid_readings(model if statics is None else statics, data.dq, use.payload)
    estimated = backlash_legs(data.directions)  # the lags β follow the set-up's unknowns
    lag = LostMotions(data.directions, estimated) if estimated else None
    if len(estimated) == 6:
        budget = dataclasses.replace(budget, lost_motion=0.0)
    columns = (*names, *lag_names(estimated))
    warnings = list(data.notes)
    both = data.directions is not None and np.any(data.directions > 0) and np.any(data.directions < 0)
    if both and len(estimated) < 6:  # approached both ways, but not every leg seen both ways enough
        warnings.append(one_sided(source, estimated))

    lead_columns = [names.index(name) for name in LEAD_SCALES] if setup.lead_model else []
    periodic_columns = [names.index(name) for name in PERIODIC_TERMS] if setup.periodic_model else []
    pitch = use.lead_pitch

    def nut(measured: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Each row's nut travel (n, 6) mm for the motors' ``measured``: the screws' terms at ``theta``."""
        travel = measured * (1.0 + theta[lead_columns]) if lead_columns else measured
        if periodic_columns:  # the solver's raw values: no ScrewCompensation (which would refuse a wild step)
            travel = travel + periodic_travel(measured, theta[periodic_columns[:6]], theta[periodic_columns[6:]], pitch)
        return travel

    last: list[np.ndarray | None] = [None]  # warm start: the parameters move little between evaluations
    motors: list[np.ndarray] = [dq]  # the motors' positions of the last rows unpacked, mm

    def unpack(theta: np.ndarray) -> tuple[Geometry, ReferenceSetup, SetupRows]:
        geometry = Geometry.from_parameters(theta[:p], model, parameters)
        current = with_unknowns(setup, dict(zip(names, theta[:u], strict=True)))
        measured = dq if lag is None else lag.extensions(dq, theta[u:])  # each leg's lag off its reading
        travel = nut(measured, theta)
        if hours is not None:  # each leg's drift, r (t − t̄): the offsets are the legs' at the mean time
            travel = travel + hours[:, None] * theta[b:u]
        result = forward_kinematics(geometry, travel, last[0], check_stroke=False)
        if not result.success:
            raise KinematicsError(f"forward kinematics of {geometry.name}: {result.message}")
        last[0] = result.poses
        motors[0] = measured
        return geometry, current, SetupRows(data.touch, data.level, result.poses, data.offsets)

    touches = [setup.touches[t] for t in data.touch]  # each row's, and the column of its held value:
    held = np.array([names.index(f"{t.reference}@{t.levels[lv]:g}") for t, lv in zip(touches, data.level, strict=True)])
    start = np.zeros(len(columns))
    start[:p] = model.parameters(parameters)
    for mounting in setup.mountings:
        for axis, name in enumerate(mounting.parameters):
            start[names.index(name)] = mounting.ball[axis]
    geometry, current, rows = unpack(start)
    values = reference_values(geometry, current, rows)
    for column in np.unique(held):
        start[column] = values[held == column].mean()
    offset_columns = [names.index(f"q_off{i}") for i in range(1, 7)]
    legs = reference_jacobian(geometry, current, rows, parameters)[0][:, offset_columns]
    _, world = contacts(geometry, current, rows)
    covariance = equation_covariance(current, rows, world, legs, budget)
    sigma = np.sqrt(np.diag(covariance))  # each equation's marginal σ, mm
    whitener = np.linalg.cholesky(covariance)
    prior_matrix, prior_targets = prior_rows(setup, names)
    if lag is not None:  # the priors see no lag
        prior_matrix = np.hstack([prior_matrix, np.zeros((len(prior_matrix), len(estimated)))])

    def misfit(theta: np.ndarray) -> np.ndarray:
        geometry, current, rows = unpack(theta)
        _, world = contacts(geometry, current, rows)
        return reference_values(geometry, current, rows) - certified_map(current, rows, world) - theta[held]

    def residuals(theta: np.ndarray) -> np.ndarray:
        white = solve_triangular(whitener, misfit(theta), lower=True)
        return np.concatenate([white, prior_matrix @ theta - prior_targets])

    def jac(theta: np.ndarray) -> np.ndarray:
        geometry, current, rows = unpack(theta)
        j, _ = reference_jacobian(geometry, current, rows, parameters, motors[0], pitch)  # the screws' at the motors
        if hours is not None:  # ∂h/∂r = ∂h/∂(the leg's length) (t − t̄), as its offset's
            j = np.hstack([j, j[:, offset_columns] * hours[:, None]])
        if lag is not None:  # ∂h/∂β = −s·∂h/∂(the nut's travel), (1 + lead) of the motor's
            offsets = j[:, [offset_columns[leg] for leg in estimated]]
            j = np.hstack(
                [j, lag.columns(offsets * (1.0 + theta[lead_columns])[estimated] if lead_columns else offsets)]
            )
        return np.vstack([solve_triangular(whitener, j, lower=True), prior_matrix])

    fit = FitContext(
        source=source,
        parameters=names,
        free=parameters,
        gauge=gauge,
        unknowns=len(columns),
        budget=budget,
        sigma=sigma[:, None],
        workspace=workspace,
        tolerance=tolerance,
        warnings=warnings,
        started=started,
        model=model,
        labels=lambda: setup_row_labels(setup, data.touch, data.level),
        remedy="add references or configurations (a length standard, a square), or relax --tolerance-um",
        setup=setup.name,
        units=tuple(unknown_unit(name) for name in names),
        use=use,
        priors=len(prior_matrix),
    )

    # the rank guard, before the solve (as the plate's identification does): what no row can move stays named
    rank, unobservable = setup_identifiability(setup, data, columns, jac(start))
    if unobservable:
        return _rank_refusal(fit, rank, unobservable)
    counted = f"{p} parameters and {u - p} unknowns of the set-up"
    if estimated:
        counted = f"{p} parameters, {u - p} unknowns of the set-up and {len(estimated)} lost motions"
    few = fit.too_few(counted, "over its references", rank)
    if few is not None:
        return few

    def within(theta: np.ndarray) -> np.ndarray:
        """The residuals, or NaN where a trial step leaves the workspace: the trust region shrinks and tries again."""
        try:
            return residuals(theta)
        except KinematicsError:
            return np.full(len(sigma) + len(prior_targets), np.nan)

    def solve(begin: np.ndarray, lower: np.ndarray):
        if np.all(np.isneginf(lower)):  # unbounded: Levenberg–Marquardt
            try:
                return least_squares(residuals, begin, jac=jac, method="lm", max_nfev=max_nfev, x_scale="jac")
            except KinematicsError:  # a step left the workspace, which MINPACK cannot step back from: the
                last[0] = None  # trust-region reflective method from the start, which takes a shorter step instead
        residuals(begin)  # where the start itself is outside the workspace, that is the data's: KinematicsError
        bounds = (lower, np.inf)  # a lag held at its bound, 0: trust-region reflective
        return least_squares(within, begin, jac=jac, bounds=bounds, method="trf", max_nfev=max_nfev, x_scale="jac")

    try:
        solution = solve_at_bound(solve, start, slice(u, None))
    except KinematicsError as error:
        message = f"{source}: the solver left the workspace ({error})"
        return fit.result(IdentificationStatus.NOT_CONVERGED, message, rank=rank)
    final = jac(solution.x)
    rank, unobservable = setup_identifiability(setup, data, columns, final)
    if unobservable:  # determined at the start, not at the solution
        return _rank_refusal(fit, rank, unobservable, " (at the solution)", nfev=solution.nfev)
    offsets = reference_jacobian(*unpack(solution.x), parameters)[0][:, offset_columns]
    found = diagnose(
        final,
        residuals(solution.x),
        _whitening(whitener, len(final) - len(offsets)),
        offsets,
        dq,  # the rows' legs with the declared load taken off, as the fit's own columns and the plate's
        data.time,
        1,
        budget,
        systematic_leg_errors(model, rows.poses),
        dof=fit.dof,
        joint_offset=fit.use.joint_offset,
        lead_tested=not setup.lead_model,
    )
    covariance = fit_covariance(final, 2.0 * float(solution.cost), found.null.mean)
    values, backlash, at_bound, transform = solution.x, {}, (), None
    if lag is not None:  # each leg's lost motion, and the leg offsets as an extending approach reaches them
        # its standard error holds the declared sources besides the noise: with the screws modelled, the lead, heat
        # and joints the fit leaves unmodelled move it more than the readings' noise does
        declared = found.declared @ found.declared.T
        backlash, at_bound = lost_motions(estimated, solution, covariance + declared, u)
        transform = to_reported(u, len(columns), [offset_columns[leg] for leg in estimated], u)
        values, covariance = transform @ solution.x, transform @ covariance @ transform.T
        if at_bound:
            fit.warnings.append(at_bound_note(at_bound))
    residual = misfit(solution.x)

    def assess(geometry: Geometry) -> dict[str, object]:
        shifts = [found.lead, found.at_use, found.heat]
        if transform is not None:
            shifts = [None if shift is None else transform @ shift for shift in shifts]
        left = tables_left(budget, geometry, fit.use.lead_pitch) if setup.periodic_model else budget
        bias = _bias(setup, u, *shifts)  # recorded: the ballbar plan draws the statement again from it
        accuracy = _statement(geometry, setup, names, parameters, covariance, left, workspace, fit.use, bias)
        return {"accuracy": accuracy, "signatures": found.tests, "bias": bias, "chi2_null": found.null}

    return fit.conclude(
        solution,
        solved=f"converged in {solution.nfev} evaluations",
        assess=assess,
        values=values,
        covariance=covariance,
        residuals=residual[:, None],
        normalised=(residual / sigma)[:, None],
        rank=rank,
        backlash=backlash,
        at_bound=at_bound,
    )


def setup_identifiability(
    setup: ReferenceSetup, data: SetupData, names: Sequence[str], jacobian: np.ndarray
) -> tuple[int, tuple[str, ...]]:
    """The rank of a set-up fit's whitened Jacobian (rows, then the priors' rows; (n + k, u)) and what it misses.

    Columns are scaled to unit norm first (mm, rad and lead scales alike), so the rank is
    :func:`calib.estimation.observability.numerical_rank`'s of the directions, not of the units. Returns the
    rank and, where it is short of ``len(names)``: each touch and level without rows, the unknowns
    no row moves, then every other undetermined combination by its dominant unknowns.
    """
    scale = np.linalg.norm(jacobian, axis=0)
    scaled = jacobian / np.where(scale > 0.0, scale, 1.0)
    rank, _ = numerical_rank(scaled)
    if rank == len(names):
        return rank, ()
    present = set(zip(np.asarray(data.touch).tolist(), np.asarray(data.level).tolist(), strict=True))
    missing = [(setup.touches[t], lv) for t, lv in setup_groups(setup) if (t, lv) not in present]
    said = [f"no rows of {touch.mounting} on {touch.reference} at {touch.levels[lv]:g} mm" for touch, lv in missing]
    still = scale <= RANK_TOLERANCE * scale.max()
    if still.any():
        said.append(f"no row moves {', '.join(name for name, zero in zip(names, still, strict=True) if zero)}")
    rest = np.linalg.svd(scaled, full_matrices=True)[2][rank:].T
    rest[still] = 0.0  # the unknowns named above: what is left are combinations of the others
    vectors, sizes, _ = np.linalg.svd(rest, full_matrices=False)
    for k in range(int(np.sum(sizes > 1e-6))):
        direction = NullDirection({name: float(w) for name, w in zip(names, vectors[:, k], strict=True)})
        terms = " ".join(f"{w:+.3f}·{n}" for n, w in direction.dominant())
        said.append(f"undetermined together (each unknown in units of its column's norm): {terms}")
    return rank, tuple(said)


def _rank_refusal(
    fit: FitContext, rank: int, unobservable: tuple[str, ...], where: str = "", **fields
) -> IdentificationResult:
    """A set-up fit's refusal for the unknowns its rows do not determine (:func:`setup_identifiability`)."""
    message = (
        f"{fit.source}: the rows cannot identify every unknown beyond the structural gauge {list(fit.gauge)}: "
        f"rank {rank} of {fit.unknowns}; " + "; ".join(unobservable) + "; add configurations (or a reference, "
        "a length standard) that determine them" + where
    )
    return fit.result(IdentificationStatus.RANK_DEFICIENT, message, rank=rank, unobservable=unobservable, **fields)
