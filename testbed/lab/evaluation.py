"""A calibration against the truth: what only a virtual run can know.

The testbed knows the true machine; the calibration core must not. Everything
that compares an identification with the truth lives here: the truth seen in
the identification's frames and gauge, the true tool-point errors of a model,
and a run's :class:`calib.run.record.Evaluation`.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Sequence

import numpy as np

from calib import Geometry, forward_kinematics, inverse_kinematics, point_positions, rotation_matrix
from calib.acquisition.hardware import Machine, MoveRefused
from calib.checks.validation import workspace_moves
from calib.design import Design
from calib.estimation.accuracy import Move, predicted_displacement_errors
from calib.estimation.observability import BASE_ORIGIN
from calib.estimation.result import IdentificationResult
from calib.estimation.use import UseConditions
from calib.machine.statics import Payload
from calib.machine.workspace import Workspace
from calib.run.procedure import ProcedureSettings
from calib.run.record import Evaluation
from calib.run.statement import BallbarCircles, DisplacementErrors, ScrewErrors, ToolPointSummary, TrueAccuracy

from ..imperfections import Imperfections, LeadError
from .at_use import MachineState

#: The truth's grid at least, per axis (a coarser one misses what a part meets: issue 27).
TRUTH_GRID = 5


def with_extending_lag(truth: Geometry, lost_motion: float) -> Geometry:
    """The truth as an extending approach sees it: every leg offset short by half the lost motion."""
    return dataclasses.replace(truth, leg_offsets=truth.leg_offsets - 0.5 * lost_motion, notes=())


def express_in_gauge(truth: Geometry, model: Geometry, gauge: Sequence[str]) -> Geometry | None:
    """The true machine seen in the identification's frames: the gauge's parameters at the model's values.

    For the structural gauge: turn the table frame about Z_W so that the true
    base coordinate of the gauge (B2y, or one of the first base joint apart
    from B1) takes the model's value, then move the frame so that ᵂB_1 is the model's
    (neither changes a height). Other gauges have no such exact re-expression:
    returns ``None``.
    """
    turns = [name for name in gauge if name not in BASE_ORIGIN]
    if len(turns) > 1 or any(re.fullmatch(r"B[2-6][xy]", name) is None for name in turns):
        return None
    turned = truth
    if turns:  # a base joint's x or y coordinate fixes the turn about the table normal
        joint, axis = int(turns[0][1]) - 1, "xy".index(turns[0][2])
        bx, by = truth.base_joints[joint, :2]
        target = float(model.base_joints[joint, axis])
        # turned by θ the joint's angle is φ − θ; of the two angles whose coordinate is the target, the one
        # nearest the model's joint (the truth is near the model: θ is small)
        ratio = np.clip(target / math.hypot(bx, by), -1.0, 1.0)
        first = math.asin(ratio) if axis == 1 else math.acos(ratio)
        candidates = (first, math.pi - first) if axis == 1 else (first, -first)
        model_angle = math.atan2(model.base_joints[joint, 1], model.base_joints[joint, 0])
        chosen = min(candidates, key=lambda c: abs(math.remainder(c - model_angle, 2.0 * math.pi)))
        turned = truth.turned_about_table_normal(math.atan2(by, bx) - chosen)
        base = np.array(turned.base_joints)
        base[joint, axis] = target
        for follower, leader in turned.tied_base.items():  # a tied machine's shared joints stay one point
            base[follower] = base[leader]
        turned = dataclasses.replace(turned, base_joints=base)
    origin = np.where([name in gauge for name in BASE_ORIGIN], model.base_origin, turned.base_origin)
    return dataclasses.replace(turned, base_origin=origin, name=f"{truth.name}-in-gauge")


def true_displacement_errors(truth: Geometry, model: Geometry, moves: Sequence[Move]) -> np.ndarray:
    """|actual − commanded| displacement of the tool point (n,), mm, commanding with ``model``.

    ``truth`` must be expressed in the model's frames (the identification's gauge).
    """
    starts = np.array([m.start for m in moves])
    ends = np.array([m.end for m in moves])
    actual_start = forward_kinematics(truth, inverse_kinematics(model, starts), check_stroke=False).poses
    actual_end = forward_kinematics(truth, inverse_kinematics(model, ends), check_stroke=False).poses
    commanded = point_positions(ends, model.probe_ball) - point_positions(starts, model.probe_ball)
    actual = point_positions(actual_end, truth.probe_ball) - point_positions(actual_start, truth.probe_ball)
    return np.linalg.norm(actual - commanded, axis=1)


def frame_map(truth: Geometry, truth_in_gauge: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """R (3, 3) and t (3,) mm taking the true {W} to the identification's: x_gauge = R·x + t.

    :func:`express_in_gauge` moves the table frame rigidly; the base joints, the
    same in both, give the motion back (Kabsch, exact for a rigid motion).
    """
    source, target = truth.base_joints_world, truth_in_gauge.base_joints_world
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    u, _, vt = np.linalg.svd((target - target_mean).T @ (source - source_mean))
    R = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    return R, target_mean - R @ source_mean


@dataclasses.dataclass(frozen=True)
class ToolPointErrors:
    """A model's true tool-point errors over the working volume, measured on a virtual machine.

    Attributes
    ----------
    poses : (n, 6) ndarray, rad and mm
        The commanded poses (:class:`calib.machine.workspace.Workspace`; the first is home).
    errors : (n, 3) ndarray, mm
        Actual − commanded tool point in the identification's {W}, relative to
        home's (a part is cut from a datum); NaN where the move was refused.
    turns : (n, 3) ndarray, rad
        The platform's actual orientation against the commanded, as a rotation
        vector in the identification's {W}, relative to home's.
    axis_maxima : (n, 3) ndarray, mm, optional
        The largest |error| along each axis at each pose, where ``errors`` is the worst of several
        (directions, instants, points: :func:`testbed.lab.at_use.errors_at_use`).
    conditions : tuple, optional
        (grid per axis, directions, working period h, tool length mm, play compensated) the truth was taken under.
    """

    poses: np.ndarray
    errors: np.ndarray
    turns: np.ndarray
    axis_maxima: np.ndarray | None = None
    conditions: tuple[int, str, float, float, bool] = (0, "extending", 0.0, 0.0, False)

    def _reached(self) -> np.ndarray:
        return np.all(np.isfinite(self.errors), axis=1)

    def summary(self) -> ToolPointSummary | None:
        """Largest |error| per axis and in norm, the RMS norm, µm, and the count of poses reached (None: none)."""
        reached = self.errors[self._reached()]
        if len(reached) == 0:
            return None
        norm = np.linalg.norm(reached, axis=1)
        along = reached if self.axis_maxima is None else self.axis_maxima[self._reached()]
        x, y, z = (np.abs(along).max(axis=0) * 1e3).tolist()
        rms = float(np.sqrt(np.mean(norm**2)) * 1e3)
        return ToolPointSummary(x, y, z, float(norm.max() * 1e3), rms, float(len(reached)))

    def to_dict(self) -> dict[str, object]:
        """``accuracy.json`` of a virtual run: per pose, what the report plots against the prediction."""
        return {
            "poses": self.poses.tolist(),
            "errors_mm": np.where(np.isfinite(self.errors), self.errors, None).tolist(),
            "turns_rad": np.where(np.isfinite(self.turns), self.turns, None).tolist(),
        }

    def accuracy(self) -> TrueAccuracy | None:
        """The statement's true counterpart (None: no pose reached): the summary's largest errors, and the turn."""
        summary = self.summary()
        if summary is None:
            return None
        turn = float(np.linalg.norm(self.turns[self._reached()], axis=1).max() * 1e6)
        return TrueAccuracy(
            summary.norm_um, summary.x_um, summary.y_um, summary.z_um, turn, summary.poses, *self.conditions
        )


def tool_point_errors(
    machine: Machine,
    truth: Geometry,
    truth_in_gauge: Geometry,
    model: Geometry,
    poses: np.ndarray | None = None,
) -> ToolPointErrors:
    """Command ``machine`` (a virtual one, whose :meth:`pose` is the truth) with ``model`` over ``poses``.

    Every target is approached with each leg extending (from the unidirectional
    approach's overshoot below), the way the calibration's leg offsets are
    compared with the truth (:func:`with_extending_lag`); the tour starts at home.

    Parameters
    ----------
    machine : VirtualMachine
        A fresh one of the run's truth and imperfections.
    truth, truth_in_gauge : Geometry
        The true machine, and it seen in the identification's gauge (:func:`express_in_gauge`).
    model : Geometry
        The calibrated model that commands (its tool: the probe ball).
    poses : (n, 6) ndarray, optional
        Default: the default :class:`calib.machine.workspace.Workspace` of ``model``.
    """
    from scipy.spatial.transform import Rotation

    poses = Workspace().poses(model) if poses is None else np.asarray(poses, dtype=float)
    R, t = frame_map(truth, truth_in_gauge)
    overshoot = ProcedureSettings().overshoot
    commanded = point_positions(poses, model.probe_ball)
    actual, turns = np.full_like(commanded, np.nan), np.full_like(commanded, np.nan)
    for k, legs in enumerate(inverse_kinematics(model, poses)):
        try:
            machine.move_legs(np.array([legs - overshoot, legs]))
        except MoveRefused:
            continue
        reached = machine.pose()
        actual[k] = R @ point_positions(reached, truth.probe_ball) + t
        turned = R @ rotation_matrix(reached[:3]) @ rotation_matrix(poses[k, :3]).T
        turns[k] = Rotation.from_matrix(turned).as_rotvec()
    errors = actual - commanded
    if np.all(np.isfinite(turns[0])):
        home = Rotation.from_rotvec(turns[0])
        finite = np.all(np.isfinite(turns), axis=1)
        turns[finite] = (Rotation.from_rotvec(turns[finite]) * home.inv()).as_rotvec()
    return ToolPointErrors(poses=poses, errors=errors - errors[0], turns=turns)


def commanding_model(truth: Geometry, identification: IdentificationResult) -> Geometry | None:
    """The solved model as the controller commands with it (None: not solved).

    Under C3, which does not identify the tool point, the tool is preset: the model
    commands with the true probe ball.
    """
    commanding = identification.geometry
    if commanding is not None and not any(name.startswith("PE") for name in identification.parameters):
        commanding = dataclasses.replace(commanding, probe_ball=truth.probe_ball, notes=())
    return commanding


def volume_check(
    truth: Geometry,
    model: Geometry,
    identification: IdentificationResult,
    lost_motion: float,
    imperfections: Imperfections,
    state: MachineState,
    payload: Payload | None,
    use: UseConditions | None = None,
) -> ToolPointErrors | None:
    """The solved model commanding the true machine over its working volume, as a part meets it (None: not solved).

    ``model``: the design model (the identification's gauge takes its values); ``imperfections``: the run's
    machine's, ``state``: the thermal state its measuring left, ``payload``: what its legs carry (physics; None
    on the twin). On a grid at least as fine as the statement's and at least :data:`TRUTH_GRID` per axis, legs
    from either direction, over the statement's working period, at the probe ball and its tool
    (:func:`testbed.lab.at_use.errors_at_use`). Under C3 the tool is preset: the model commands with the true
    probe ball. A fit that estimated the screws (their lead, their periodic error) commands through the controller's
    compensation of them.
    ``use``: other conditions than the statement's (a study of one source: the calibration's own way, say).
    """
    from .at_use import errors_at_use

    truth_in_gauge = express_in_gauge(with_extending_lag(truth, lost_motion), model, identification.gauge)
    commanding = commanding_model(truth, identification)
    if commanding is None or truth_in_gauge is None:
        return None
    stated = identification.workspace
    workspace = dataclasses.replace(stated, per_axis=max(TRUTH_GRID, stated.per_axis))
    poses = workspace.poses(commanding)
    use = dataclasses.replace(identification.use, directions="either") if use is None else use
    screws = commanding.screw_table  # what the calibrated machine file hands the controller, as its tables apply it
    worst, maxima, turns = errors_at_use(
        truth, frame_map(truth, truth_in_gauge), imperfections, commanding, poses, use, state, payload, screws
    )
    played = commanding.play_compensation is not None
    conditions = (workspace.per_axis, use.directions, use.working_period_h, use.tool_length, played)
    return ToolPointErrors(poses=poses, errors=worst, turns=turns, axis_maxima=maxima, conditions=conditions)


def screw_errors(identification: IdentificationResult, lead: LeadError) -> ScrewErrors | None:
    """Each screw the fit estimated against the virtual machine's ``lead`` (None: the fit estimated none)."""
    leads, periodic = identification.lead_ppm(), identification.periodic_um()
    if leads is None and periodic is None:
        return None
    errors = {}
    if leads is not None:
        errors.update(lead_ppm=tuple(leads[0] - lead.scale_ppm), lead_sigma_ppm=tuple(leads[1]))
    if periodic is not None:  # as vectors (a, b) = A (cos φ, sin φ), µm; the σ the amplitude's
        amplitude, sigma, phase = periodic
        apart = np.abs(amplitude * np.exp(1j * phase) - lead.periodic_um * np.exp(1j * lead.phase_rad))
        errors.update(periodic_um=tuple(apart), periodic_sigma_um=tuple(sigma))
    return ScrewErrors(**{name: tuple(map(float, values)) for name, values in errors.items()})


def evaluate(
    truth: Geometry,
    design: Design | None,
    identification: IdentificationResult,
    lost_motion: float,
    approach_comparison: Sequence[dict] | None = None,
    volume: ToolPointErrors | None = None,
    ballbar: dict[str, BallbarCircles] | None = None,
    lead: LeadError | None = None,
) -> Evaluation:
    """A run's identification against its truth (the truth in its gauge, legs approached extending).

    ``volume``: the run's :func:`volume_check`, summarised into the evaluation;
    ``ballbar``: its circular tests (:func:`testbed.lab.ballbar.ballbar_check`); ``lead``: the virtual
    machine's screws, held against what the fit estimated of them (:func:`screw_errors`). ``design`` None: a
    set-up's run, whose parameters are the set-up's unknowns (the truth holds the machine's): the
    volume and the ballbar alone.
    """
    known = {
        "approach_comparison_twin": tuple(approach_comparison) if approach_comparison else None,
        "tool_point_error_um": volume.summary() if volume is not None else None,
        "accuracy_true": volume.accuracy() if volume is not None else None,
        "ballbar": dict(ballbar or {}),
        "screw_errors": screw_errors(identification, lead) if lead is not None else None,
    }
    if design is None:
        return Evaluation(**known)
    model = design.machine
    truth_in_gauge = express_in_gauge(with_extending_lag(truth, lost_motion), model, identification.gauge)
    if truth_in_gauge is None:  # no volume either: it is commanded in the gauge
        return Evaluation(**known)
    moves = workspace_moves(model, design.setup)
    design_um = float(true_displacement_errors(truth_in_gauge, model, moves).max() * 1e3)
    if identification.geometry is None:  # not solved: nothing to hold against the truth, nor a volume
        return Evaluation(displacement_error_um=DisplacementErrors(design_um), **known)
    names = identification.parameters
    true_values = truth_in_gauge.parameters(names)
    errors = identification.values - true_values
    sigma = identification.standard_errors
    calibrated = true_displacement_errors(truth_in_gauge, identification.geometry, moves)
    predicted = predicted_displacement_errors(identification.geometry, identification.covariance, names, moves)
    displacement = DisplacementErrors(design_um, float(calibrated.max() * 1e3))
    return Evaluation(
        true_values_mm=dict(zip(names, true_values.tolist(), strict=True)),
        parameter_errors_um=dict(zip(names, (errors * 1e3).tolist(), strict=True)),
        standard_errors_um=dict(zip(names, (sigma * 1e3).tolist(), strict=True)),
        q_off_error_um=tuple(float(errors[names.index(f"q_off{i}")] * 1e3) for i in range(1, 7)),
        max_param_error_um=float(np.abs(errors).max() * 1e3),
        max_param_error_sigma=float(np.abs(errors / sigma).max()),
        displacement_error_um=displacement,
        displacement_predicted_um=float(predicted.max() * 1e3),
        displacement_true_over_predicted=float(np.max(calibrated / np.maximum(predicted, 1e-12))),
        displacement_improvement=float(design_um / max(displacement.calibrated_um, 1e-9)),
        **known,
    )
