"""Predicted accuracy of a calibrated machine: what its parameters' covariance says about the tool point.

The one place predictions of accuracy are made — the design's accuracy map,
the identification's report and the checks of a calibration all call these.
Errors are relative to a reference pose (home), as machining works from one:
what no move can show (the base's height over the table) drops out.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import scipy.linalg

from calib.estimation.equations import point_jacobian, pose_parameter_jacobian
from calib.estimation.use import (
    LEAD_PITCH,
    LEG_OFFSETS,
    UseConditions,
    leg_error_maps,
    use_errors,
    worst_directions,
)
from calib.machine.geometry import Geometry
from calib.machine.rotation import angular_velocity_map, rotation_matrix
from calib.setup.budget import ErrorBudget


@dataclasses.dataclass(frozen=True)
class Move:
    """A commanded move of the tool point from ``start`` to ``end`` (poses, rad and mm)."""

    name: str
    start: np.ndarray
    end: np.ndarray


def tool_sensitivity(
    model: Geometry, poses: np.ndarray, names: Sequence[str], point: np.ndarray | None = None
) -> np.ndarray:
    """∂(tool point in {W})/∂ρ (n, 3, p) with the encoder readings held; the tool point ``point`` (3,) in {P}
    (default the probe ball) is held to the probe ball, so the probe ball's offset moves it alike."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 6)
    names = tuple(names)
    point = model.probe_ball if point is None else point
    result = point_jacobian(poses, pose_parameter_jacobian(model, poses, names), point)
    probe = [k for k, name in enumerate(names) if name.startswith("PE")]
    if probe:  # the probe ball's offset in {P} turns with the platform
        result[:, :, probe] += rotation_matrix(poses[:, :3])[:, :, ["xyz".index(names[k][-1]) for k in probe]]
    return result


def predicted_displacement_errors(
    model: Geometry, covariance: np.ndarray, names: Sequence[str], moves: Sequence[Move]
) -> np.ndarray:
    """Predicted standard error (n,), mm, of the tool point's displacement (√ of the 3D variance)."""
    starts = np.array([m.start for m in moves])
    ends = np.array([m.end for m in moves])
    difference = tool_sensitivity(model, ends, names) - tool_sensitivity(model, starts, names)
    return np.sqrt(np.einsum("nap,pq,naq->n", difference, covariance, difference))


def probe_height_standard_errors(
    model: Geometry, covariance: np.ndarray, names: Sequence[str], poses: np.ndarray
) -> np.ndarray:
    """Predicted standard error (n,), mm, of the tool point's height at poses (n, 6), relative to home."""
    home = tool_sensitivity(model, np.array(model.home_pose)[None], names)[0, 2, :]
    difference = tool_sensitivity(model, poses, names)[:, 2, :] - home
    return np.sqrt(np.einsum("np,pq,nq->n", difference, covariance, difference))


# ---------------------------------------------------------------------- over the working volume
#: Draws of the parameters' errors behind a predicted accuracy statement.
PREDICTION_DRAWS = 400
#: The statement's percentile of the largest error over the volume.
PREDICTION_PERCENTILE = 95.0
#: The lead model's per-leg scales (:func:`volume_sensitivities`).
LEAD_SCALES = tuple(f"lead{i}" for i in range(1, 7))
#: Each leg's periodic screw error (mm): a = A cos φ, then b = A sin φ of a·sin(2πm/p) + b·(cos(2πm/p) − 1)
#: (:class:`calib.machine.screws.ScrewCompensation`; the set-ups' periodic model).
PERIODIC_TERMS = (*(f"lead_sin{i}" for i in range(1, 7)), *(f"lead_cos{i}" for i in range(1, 7)))


def volume_sensitivities(
    model: Geometry,
    poses: np.ndarray,
    names: Sequence[str],
    point: np.ndarray | None = None,
    pitch: float = LEAD_PITCH,
) -> tuple[np.ndarray, np.ndarray]:
    """∂(tool point)/∂ρ (n, 3, p) mm/mm and ∂(platform turn)/∂ρ (n, 3, p) rad/mm at poses, relative to the first
    (the tool point ``point`` in {P}, default the probe ball).

    Besides the machine's parameters, ``names`` may hold the lead scales ``lead1..6``
    (:mod:`calib.setup.references`' lead model; per unit scale): a leg's length error is its
    scale times its extension at the pose; and the periodic terms :data:`PERIODIC_TERMS` (per mm), at the
    screws' lead ``pitch`` (mm): sin(2πe/p) and cos(2πe/p) − 1 of the extension e.
    """
    from calib.machine.kinematics import inverse_kinematics

    names = tuple(names)
    leads = [k for k, name in enumerate(names) if name in LEAD_SCALES or name in PERIODIC_TERMS]
    geometric = [k for k in range(len(names)) if k not in leads]
    poses = np.asarray(poses, dtype=float)
    tool = np.zeros((len(poses), 3, len(names)))
    turn = np.zeros_like(tool)
    turn_map = angular_velocity_map(poses[:, :3])

    def sensitivities(chosen: list[str]) -> tuple[np.ndarray, np.ndarray]:
        turning = np.einsum("nij,njp->nip", turn_map, pose_parameter_jacobian(model, poses, chosen)[:, :3])
        return tool_sensitivity(model, poses, chosen, point), turning

    tool[:, :, geometric], turn[:, :, geometric] = sensitivities([names[k] for k in geometric])
    if leads:
        legs = [int(names[k][-1]) - 1 for k in leads]
        length = leg_error_columns(inverse_kinematics(model, poses), [names[k] for k in leads], pitch)[:, None]
        lead_tool, lead_turn = sensitivities([f"q_off{leg + 1}" for leg in legs])
        tool[:, :, leads], turn[:, :, leads] = lead_tool * length, lead_turn * length
    return tool - tool[:1], turn - turn[:1]


def leg_error_columns(extensions: np.ndarray, names: Sequence[str], pitch: float) -> np.ndarray:
    """Each screw term's leg length error (n, k), mm per unit, at extensions (n, 6) mm from encoder zero: a lead
    scale's ``lead<i>`` the extension, a periodic term's ``lead_sin<i>``, ``lead_cos<i>`` its sine and cosine − 1 at
    the screws' lead ``pitch``, mm."""
    columns = []
    for name in names:
        extension = extensions[:, int(name[-1]) - 1]
        if name.startswith("lead_sin"):
            columns.append(np.sin(2.0 * np.pi * extension / pitch))
        elif name.startswith("lead_cos"):
            columns.append(np.cos(2.0 * np.pi * extension / pitch) - 1.0)
        else:
            columns.append(extension)
    return np.column_stack(columns) if columns else np.zeros((len(extensions), 0))


@dataclasses.dataclass(frozen=True)
class PredictedAccuracy:
    """What a calibration's covariance says of the tool point over the working volume, µm and µrad.

    Each of ``draws`` parameter errors from the covariance (and, with a lead
    scale σ, each leg's lead error at the pose) moves the tool point at every pose
    of the volume relative to home; per draw the largest 3-D error, per axis and
    of the platform's turn are taken, and their 95th percentiles stated.

    Attributes
    ----------
    max_um : float
        95th percentile over the draws of the largest 3-D tool-point error.
    median_um : float
        Its median.
    sigma_max_um : float
        The largest 1σ (√ of the 3-D variance) of a single pose.
    x_um, y_um, z_um : float
        95th percentiles of the largest error along each axis.
    orientation_urad : float
        95th percentile of the largest turn of the platform.
    poses, draws : int
    grid_per_axis : int
        The working volume's grid points per axis (0: not recorded, a run made before issue 27).
    directions : str
        How the legs arrive: ``"either"`` (every combination, a contour's) or ``"extending"`` (the
        calibration's approach alone).
    working_period_h : float
        The working period after the calibration the statement holds over.
    tool_length_mm : float
        The tool beyond the probe ball it holds at, besides the probe ball.
    one_way_max_um : float or None
        ``max_um`` were every leg to arrive extending, as the calibration approached (None: not stated apart):
        what compensating the play would leave.
    play_compensated : bool
        The controller compensates each leg's play by the calibrated lost motion: a retracting leg meets
        that estimate's error, not the lost motion.
    """

    max_um: float
    median_um: float
    sigma_max_um: float
    x_um: float
    y_um: float
    z_um: float
    orientation_urad: float
    poses: int
    draws: int
    grid_per_axis: int = 0
    directions: str = "extending"
    working_period_h: float = 0.0
    tool_length_mm: float = 0.0
    one_way_max_um: float | None = None
    play_compensated: bool = False

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class MeasurementBias:
    """How the systematic sources during the measurement — the lead, the joints, the heat — shift the fitted
    parameters (first order).

    A leg whose screw lead is off by a scale s_i is longer than read by s_i × its
    extension at every reading. The fit absorbs what of that it can into the
    parameters — ``lead`` · s — and the same screws are still off when the
    calibrated machine is used (conventions §17): the statement draws both from
    one s per draw.

    Attributes
    ----------
    lead : (p, 6) ndarray, mm per unit scale
        ∂θ̂/∂s_i of the statement's parameters.
    at_use : (p, 6) ndarray, optional
        ∂θ̂/∂ of each universal joint's axis offset (:func:`calib.estimation.use.systematic_leg_errors`).
    heat : (p, 6) ndarray, optional, mm per mm/h
        ∂θ̂/∂ of each leg's thermal drift rate while measuring (the rows' times about their mean): the same
        rates drift the legs at use (:func:`calib.estimation.use.use_errors`).
    """

    lead: np.ndarray
    at_use: np.ndarray | None = None
    heat: np.ndarray | None = None

    def rows(self, keep: Sequence[int]) -> MeasurementBias:
        """The shifts of the unknowns ``keep`` (indices) alone."""
        shifts = (self.lead, self.at_use, self.heat)
        return MeasurementBias(*(None if shift is None else shift[keep] for shift in shifts))


def fitted_shift(whitened_jacobian: np.ndarray, whitened_columns: np.ndarray) -> np.ndarray:
    """∂θ̂/∂β (u, e): a truth whose residuals hold ``columns`` · β more than the model's is fitted with its
    unknowns off by this times β (least squares, first order; both arguments whitened, (m, u) and (m, e))."""
    return scipy.linalg.lstsq(whitened_jacobian, whitened_columns, check_finite=False)[0]


def lead_sensitivities(
    model: Geometry,
    poses: np.ndarray,
    names: Sequence[str],
    bias: MeasurementBias | None = None,
    point: np.ndarray | None = None,
    pitch: float = LEAD_PITCH,
) -> tuple[np.ndarray, np.ndarray]:
    """∂(tool-point error)/∂s_i (n, 3, 6), mm, and ∂(platform turn)/∂s_i (n, 3, 6), rad, of each leg's lead scale.

    At use the true leg is longer than commanded by s_i × its extension (0 at home);
    with ``bias`` the fit also took some of the same lead into the parameters ``names``.
    Relative to poses[0], as :func:`volume_sensitivities`.
    """
    lead_tool, lead_turn = volume_sensitivities(model, poses, LEAD_SCALES, point)
    lead_tool, lead_turn = -lead_tool, -lead_turn  # the truth's leg is the longer one
    if bias is not None:
        tool, turn = volume_sensitivities(model, poses, names, point, pitch)
        lead_tool, lead_turn = lead_tool + tool @ bias.lead, lead_turn + turn @ bias.lead
    return lead_tool, lead_turn


@dataclasses.dataclass(frozen=True)
class StatementDraws:
    """The statement's draws of the calibrated machine's errors at poses, before any statistic is taken of them.

    Attributes
    ----------
    errors : (draws, P, n, 3) ndarray, mm
        At each point P (the probe ball; with use conditions, the tool too) and pose, relative to poses[0]:
        the commanded minus the actual without use conditions (its sign is a draw's), the actual minus the
        commanded with them — every leg arriving extending.
    turns : (draws, n, 3) ndarray, rad
        The platform's turn, likewise.
    variance : (P, n) ndarray, mm²
        The covariance's and the lead's share of each point's 3-D variance.
    lost : (draws, 6) ndarray or None, mm
        What a leg arriving retracting meets (:meth:`UseConditions.lost_at_use`; None without use conditions).
    play_maps : (P, n, 3, 6) ndarray or None, mm/mm
        ∂(point)/∂(leg length) (:func:`calib.estimation.use.leg_error_maps`): a leg's lost motion moves a point so.
    """

    errors: np.ndarray
    turns: np.ndarray
    variance: np.ndarray
    lost: np.ndarray | None = None
    play_maps: np.ndarray | None = None


def statement_draws(
    model: Geometry,
    covariance: np.ndarray,
    names: Sequence[str],
    poses: np.ndarray,
    lead_sigma: float = 0.0,
    draws: int = PREDICTION_DRAWS,
    rng: np.random.Generator | int | None = 0,
    *,
    bias: MeasurementBias | None = None,
    use: UseConditions | None = None,
    budget: ErrorBudget | None = None,
) -> StatementDraws:
    """The draws the accuracy statement is taken of (:func:`predict_accuracy`, which documents the arguments),
    at any poses (n, 6) — a working volume's grid, a circular test's path —, poses[0] the reference."""
    rng = np.random.default_rng(rng)
    poses = np.asarray(poses, dtype=float)
    points = [model.probe_ball] if use is None else list(use.tool_points(model))
    pitch = LEAD_PITCH if use is None else use.lead_pitch
    maps = [volume_sensitivities(model, poses, names, point, pitch) for point in points]
    tool, turn = np.stack([m[0] for m in maps]), maps[0][1]  # (P, n, 3, p), (n, 3, p)
    factor = np.linalg.cholesky(covariance + 1e-30 * np.eye(len(covariance)))
    samples = rng.standard_normal((draws, len(covariance))) @ factor.T  # (draws, p)
    # every error as a linear map of independent unit normals: the covariance's and each leg's lead
    tool_maps = [np.einsum("Pnap,pq->Pnaq", tool, factor)]
    errors = np.einsum("Pnap,dp->dPna", tool, samples)
    turns = np.einsum("nap,dp->dna", turn, samples)
    if lead_sigma > 0.0:
        leads = [lead_sensitivities(model, poses, names, bias, point, pitch) for point in points]
        lead_tool, lead_turn = np.stack([m[0] for m in leads]), leads[0][1]
        scales = rng.standard_normal((draws, 6)) * lead_sigma
        errors += np.einsum("Pnai,di->dPna", lead_tool, scales)
        turns += np.einsum("nai,di->dna", lead_turn, scales)
        tool_maps.append(lead_tool * lead_sigma)
    variance = sum(np.einsum("Pnaq,Pnaq->Pn", m, m) for m in tool_maps)
    if use is None:
        return StatementDraws(errors, turns, variance)
    # the errors above as actual − commanded (their sign is a draw's), with the sources at use
    budget = budget or ErrorBudget()
    shift, heat = (None, None) if bias is None else (bias.at_use, bias.heat)
    legs = leg_error_maps(model, poses, np.array(points))
    extra, extra_turns = use_errors(
        model,
        poses,
        np.array(points),
        use,
        budget.lead_periodic,
        budget.thermal_drift,
        tuple(names),
        (tool, turn),
        legs,
        shift,
        draws,
        rng,
        heat,
    )
    return StatementDraws(extra - errors, extra_turns - turns, variance, use.lost_at_use(draws, rng), legs[0])


def predict_accuracy(
    model: Geometry,
    covariance: np.ndarray,
    names: Sequence[str],
    poses: np.ndarray,
    lead_sigma: float = 0.0,
    draws: int = PREDICTION_DRAWS,
    rng: np.random.Generator | int | None = 0,
    *,
    bias: MeasurementBias | None = None,
    use: UseConditions | None = None,
    budget: ErrorBudget | None = None,
    grid_per_axis: int = 0,
) -> PredictedAccuracy:
    """The accuracy statement of a calibrated ``model`` over ``poses`` (the first is the reference, home).

    Parameters
    ----------
    model : Geometry
        The calibrated machine.
    covariance : (p, p) ndarray, mm²
        Of the parameters ``names``.
    poses : (n, 6) ndarray, rad and mm
        The working volume (:class:`calib.machine.workspace.Workspace`); poses[0] is the reference.
    lead_sigma : float
        σ of each leg's lead scale (dimensionless, :attr:`ErrorBudget.lead_sigma`): its
        error at a pose is the scale times the leg's extension there; 0 leaves it out.
    rng : numpy.random.Generator, int or None
        The draws' randomness (seeded by default: the same statement for the same inputs).
    bias : MeasurementBias, optional
        How the lead (and the systematic sources at use) during the measurement shifted the fit:
        each draw's lead scales then shift its parameters too, and the same scales act at use.
    use : UseConditions, optional
        The machine at use (:mod:`calib.estimation.use`): with it the statement holds at the probe
        ball and the tool, with every declared source at use (``budget``: the screws' periodic
        error and the thermal drift); without it, at the probe ball for the calibration's approach.
    grid_per_axis : int
        The working volume's grid, as recorded with the statement.
    """
    drawn = statement_draws(model, covariance, names, poses, lead_sigma, draws, rng, bias=bias, use=use, budget=budget)
    errors, turns = drawn.errors, drawn.turns
    if use is None:
        largest = np.linalg.norm(errors, axis=-1).max(axis=(1, 2))
    else:  # every combination of the legs' directions at every pose
        play = drawn.play_maps.reshape(-1, 3, 6)
        largest = worst_directions(errors.reshape(draws, -1, 3), play, drawn.lost).max(axis=1)
        one_way = float(np.percentile(np.linalg.norm(errors, axis=-1).max(axis=(1, 2)), PREDICTION_PERCENTILE) * 1e3)
    per_axis = np.abs(errors).max(axis=(1, 2))  # (draws, 3)
    q = PREDICTION_PERCENTILE
    largest_um = [np.percentile(largest, q) * 1e3, np.median(largest) * 1e3, np.sqrt(drawn.variance.max()) * 1e3]
    per_axis_um = [np.percentile(per_axis[:, axis], q) * 1e3 for axis in range(3)]
    turned_urad = np.percentile(np.linalg.norm(turns, axis=2).max(axis=1), q) * 1e6
    conditions = (
        (grid_per_axis, "extending", 0.0, 0.0, None, False)
        if use is None
        else (grid_per_axis, use.directions, use.working_period_h, use.tool_length, one_way, use.play_compensated)
    )
    return PredictedAccuracy(*map(float, [*largest_um, *per_axis_um, turned_urad]), len(poses), draws, *conditions)


def per_axis_sigma(model: Geometry, covariance: np.ndarray, names: Sequence[str], poses: np.ndarray) -> np.ndarray:
    """Predicted 1σ (n, 3), mm, of the tool point along X_W, Y_W, Z_W at poses, relative to the first."""
    tool, _ = volume_sensitivities(model, np.asarray(poses, dtype=float), names)
    return np.sqrt(np.einsum("nap,pq,naq->na", tool, covariance, tool))


def uniform_lead_effect(model: Geometry, poses: np.ndarray, scale: float) -> float:
    """Largest tool-point move (mm) over poses, relative to the first, if every leg's lead is off by ``scale``.

    No plate-based residual sees such a scale: what it does over the working volume is an assumption
    the accuracy statement states (from the declared lead accuracy).
    """
    from calib.machine.kinematics import inverse_kinematics

    poses = np.asarray(poses, dtype=float)
    tool, _ = volume_sensitivities(model, poses, LEG_OFFSETS)
    return float(np.linalg.norm(np.einsum("nai,ni->na", tool, inverse_kinematics(model, poses) * scale), axis=1).max())
