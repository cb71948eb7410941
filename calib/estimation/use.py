"""The calibrated machine at use: what a part meets that the calibration's covariance does not hold.

A calibration determines the geometry from data taken one way, at one time, under
one load. A part is cut afterwards, with legs arriving from either direction, over
a working period, with a tool longer than the probe. The accuracy statement
(:func:`calib.estimation.accuracy.predict_accuracy`) adds, per draw and per pose,
each declared source the controller cannot compensate (conventions §17):

- **the screws' periodic error**: per leg a sine of the screw's lead as period,
  amplitude σ = v2πp / 4 (the class's peak-to-peak within one revolution at 2σ),
  random phase — the same screw at every pose;
- **the joints' pose-dependent part**: a universal joint whose axes miss each other
  by e (σ = ``joint_offset``) makes the point-joint leg e·√(1 − (u·a)²) longer than
  its actuator (u the leg's direction, a the joint's first axis): what of it the fit
  absorbed into the geometry is taken off (:class:`MeasurementBias` ``at_use``);
- **the lost motion as a contour meets it**: a leg arriving retracting is the lost
  motion longer than the extending approach the calibration's offsets hold; every
  combination of the six directions is taken at every pose, the worst kept. Where the
  controller compensates each leg's play by the calibrated lost motion
  (``compensate_play``, LinuxCNC's ``[JOINT_n] BACKLASH``), what a retracting leg
  meets is that estimate's error, drawn per leg from its standard error;
- **the thermal state over the working period**: the legs drift at the declared
  rate (σ, mm/h) from the middle of the measuring to the end of the period, the
  datum taken at its start — mostly alike (the shop's air and the screws' warming
  at a working speed reach every leg), each leg on its own by
  :data:`calib.setup.budget.THERMAL_OWN_SHARE` of it (their lengths and speeds differ);
  the same rates drifted the legs while measuring, and what of that the fit took into
  the geometry is taken off (:class:`MeasurementBias` ``heat``);
- **the payload's deflection**: each leg's force from the statics of the declared
  payload (:mod:`calib.machine.statics`) over its stiffness, at use, less what of
  it the fit absorbed while measuring under the same load.

Errors are the actual minus the commanded tool point, relative to home's (a part is
cut from a datum), at the probe ball and at a tool ``tool_length`` beyond it along
−Z_P.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from calib import defaults
from calib.errors import HexcalError
from calib.estimation.equations import point_jacobian, pose_parameter_jacobian
from calib.machine.geometry import Geometry
from calib.machine.kinematics import inverse_kinematics, leg_vectors
from calib.machine.rotation import angular_velocity_map, rotation_matrix
from calib.machine.statics import Payload, leg_deflections
from calib.setup.budget import THERMAL_OWN_SHARE

LEG_OFFSETS = tuple(f"q_off{i}" for i in range(1, 7))
#: The directions a contour's legs arrive from: every one of the 2⁶ combinations (1: retracting).
DIRECTION_PATTERNS = np.array(list(itertools.product((0.0, 1.0), repeat=6)))
#: Default working period after the calibration over which the statement holds, h.
WORKING_PERIOD_H = 1.0
#: Default length of the tool beyond the probe ball's centre, along −Z_P, mm.
TOOL_LENGTH = 100.0
#: Default screw lead (the periodic error's period), mm.
LEAD_PITCH = 10.0
#: Draws at a time when the directions are searched (memory: draws × rows × 64 × 3).
CHUNK = 25


@dataclasses.dataclass(frozen=True)
class UseConditions:
    """How the calibrated machine is used, and what is declared of it beyond the equations' error model.

    Parameters
    ----------
    working_period_h : float, h
        How long after the calibration the statement holds (its thermal state).
    tool_length : float, mm
        The tool's tip beyond the probe ball's centre along −Z_P: the statement holds at both.
    lost_motion : float, mm
        Each leg's lost motion on reversal (a contour meets it in either direction).
    lead_pitch : float, mm
        The screws' lead: the period of their periodic error.
    joint_offset : float, mm
        1σ of each universal joint's axis offset (0: point joints declared).
    payload : Payload, optional
        The masses the legs carry and their stiffness (None: rigid legs declared).
    elapsed_h : float, h
        Machine time from the middle of the measuring to the working period's start
        (set from the measurements' clock by the identification).
    directions : str
        ``"either"`` (a contour's legs, the statement's rule) or ``"extending"`` (the
        approach of the calibration only: what the statement held before issue 27).
    compensate_play : bool
        The controller compensates each leg's play by the lost motion the calibration
        estimated (the calibrated machine's ``[controller] backlash1…6``), where it estimated
        every leg's and ``lost_motion`` is declared; otherwise a retracting leg meets ``lost_motion`` in full.
    play_error : (6,) tuple of float or None, mm
        1σ of each leg's estimated lost motion, set by the identification when the play is
        compensated (None: not compensated).
    """

    working_period_h: float = WORKING_PERIOD_H
    tool_length: float = TOOL_LENGTH
    lost_motion: float = defaults.default("lost_motion")
    lead_pitch: float = LEAD_PITCH
    joint_offset: float = 0.0
    payload: Payload | None = None
    elapsed_h: float = 0.0
    directions: str = "either"
    compensate_play: bool = True
    play_error: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        for name in ("working_period_h", "tool_length", "lost_motion", "joint_offset", "elapsed_h"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
                raise HexcalError(f"UseConditions.{name}: expected a finite value ≥ 0, got {value!r}")
        if not self.lead_pitch > 0.0:
            raise HexcalError(f"UseConditions.lead_pitch: expected a screw lead > 0 mm, got {self.lead_pitch!r}")
        if self.directions not in ("either", "extending"):
            raise HexcalError(f"UseConditions.directions: expected 'either' or 'extending', got {self.directions!r}")
        if self.play_error is not None:
            error = tuple(float(v) for v in self.play_error)
            if len(error) != 6 or not all(math.isfinite(v) and v >= 0.0 for v in error):
                raise HexcalError(f"UseConditions.play_error: expected 6 finite σ ≥ 0 mm, got {self.play_error!r}")
            object.__setattr__(self, "play_error", error)

    @property
    def play_compensated(self) -> bool:
        """Whether the controller compensates each leg's play (its estimate's error is what is left)."""
        return self.compensate_play and self.play_error is not None

    def lost_at_use(self, draws: int, rng: np.random.Generator) -> np.ndarray:
        """What a retracting leg meets (draws, 6), mm, beside the extending approach the offsets hold: the
        compensation's error per draw where the play is compensated, the lost motion in full otherwise, none
        for the calibration's own approach."""
        if self.directions == "extending":
            return np.zeros((draws, 6))
        if self.play_compensated:
            return rng.standard_normal((draws, 6)) * np.array(self.play_error)
        return np.full((draws, 6), self.lost_motion)

    def with_play(self, backlash: dict[str, tuple[float, float]]) -> UseConditions:
        """These conditions with the fit's lost motions (``leg1``…: (value, standard error), mm): the play
        compensated where every leg's was estimated, ``compensate_play`` asks for it and play is declared (with
        none, a compensation would only add its estimate's error)."""
        names = [f"leg{leg}" for leg in range(1, 7)]
        if not (self.compensate_play and self.lost_motion > 0.0 and all(name in backlash for name in names)):
            return dataclasses.replace(self, play_error=None)
        return dataclasses.replace(self, play_error=tuple(backlash[name][1] for name in names))

    def tool_points(self, model: Geometry) -> np.ndarray:
        """The points (2, 3) in {P}, mm, where the statement holds: the probe ball and the tool's tip."""
        probe = np.asarray(model.probe_ball, dtype=float)
        return np.array([probe, probe - [0.0, 0.0, self.tool_length]])

    def after(self, time_s: np.ndarray | None) -> UseConditions:
        """These conditions after a measuring at machine times ``time_s`` (n,) s: ``elapsed_h`` from its middle
        (the mean time, which the fitted geometry holds) to its end (None: no clock, unchanged)."""
        if time_s is None or len(time_s) == 0:
            return self
        time_s = np.asarray(time_s, dtype=float)
        return dataclasses.replace(self, elapsed_h=float(time_s.max() - time_s.mean()) / 3600.0)

    def to_dict(self) -> dict[str, object]:
        data = dataclasses.asdict(self)
        data["payload"] = None if self.payload is None else self.payload.to_dict()
        return data

    @classmethod
    def from_dict(cls, data: dict[str, object] | None) -> UseConditions:
        if data is None:
            return cls()
        return cls(**{**data, "payload": Payload.from_dict(data.get("payload"))})


def predicted_play(
    legs: list[int], covariance: np.ndarray, first: int, use: UseConditions | None
) -> dict[str, tuple[float, float]]:
    """A design's lost motions as its fit would estimate them (``leg1``…: the declared lost motion, and twice the
    predicted σ of the lag β of each leg in ``legs``, columns ``first`` on of ``covariance``): what the statement
    takes as the controller's compensation (:meth:`UseConditions.with_play`)."""
    declared = (use or UseConditions()).lost_motion
    sigma = np.sqrt(np.diag(covariance)[first : first + len(legs)])
    return {f"leg{leg + 1}": (declared, 2.0 * float(s)) for leg, s in zip(legs, sigma, strict=True)}


def first_axes(geometry: Geometry) -> np.ndarray:
    """The universal joints' first axes (6, 3), unit, in {P}: perpendicular to the leg at home and to Z_P."""
    in_platform = leg_vectors(geometry, geometry.home_pose) @ rotation_matrix(geometry.home_pose[:3])  # Rᵀ (B − P)
    axes = np.cross(in_platform, [0.0, 0.0, 1.0])
    return axes / np.linalg.norm(axes, axis=1, keepdims=True)


def joint_factors(geometry: Geometry, poses: np.ndarray) -> np.ndarray:
    """√(1 − (u·a)²) (n, 6) at poses (n, 6): how much longer each point-joint leg is per mm of axis offset."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    legs = leg_vectors(geometry, poses)
    directions = legs / np.linalg.norm(legs, axis=-1, keepdims=True)
    axes = np.einsum("nij,kj->nki", rotation_matrix(poses[:, :3]), first_axes(geometry))
    return np.sqrt(np.clip(1.0 - np.sum(directions * axes, axis=-1) ** 2, 0.0, 1.0))


def systematic_leg_errors(model: Geometry, poses: np.ndarray) -> np.ndarray:
    """Each leg's length error (n, 6, 6), mm, at poses (n, 6) per mm of each universal joint's axis offset."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    errors = np.zeros((len(poses), 6, 6))
    errors[:, np.arange(6), np.arange(6)] = joint_factors(model, poses)
    return errors


def rigid_readings(model: Geometry, dq: np.ndarray, payload: Payload | None) -> np.ndarray:
    """Encoder readings (n, 6) mm as a rigid machine would give them: each leg's length under the declared
    ``payload`` (its deflection at the rows' poses by ``model`` taken off). The fit then estimates the geometry
    without the load in it (conventions §17); None: the readings as they are."""
    from calib.machine.kinematics import forward_kinematics

    dq = np.asarray(dq, dtype=float)
    if payload is None:
        return dq
    return dq - leg_deflections(model, forward_kinematics(model, dq, check_stroke=False).poses, payload)


def compliant_equivalent(
    model: Geometry, names: tuple[str, ...], payload: Payload, poses: np.ndarray, points: np.ndarray
) -> Geometry:
    """The point-joint machine (the parameters ``names`` of ``model`` moved) whose inverse kinematics best command
    ``model`` loaded by ``payload`` over ``poses`` (n, 6): what a controller without compliance (genhexkins)
    is given. Least squares on the tool points ``points`` (P, 3) in {P}: each leg's error IK(θ, x) −
    (IK(model, x) + deflection(x)) through ∂(point)/∂(leg), to first order (two Gauss-Newton steps; the load
    moves the legs by µm). Weighed at the tool, not the legs: a leg error the platform's lever turns into a large
    tool-point error counts as that (over the default volume: 6 µm left of a sag of 38, against 18 on the legs)."""
    names = tuple(name for name in names if name in model.parameter_names)
    maps = leg_error_maps(model, poses, points)[0]  # (P, n, 3, 6)
    target = inverse_kinematics(model, poses) + leg_deflections(model, poses, payload)
    values = model.parameters(names)
    step = 1e-4  # mm: the inverse kinematics is smooth; the columns' error is far below the µm of the load
    current = model
    for _ in range(2):
        base = inverse_kinematics(current, poses)
        columns = []
        for k in range(len(names)):
            moved = values.copy()
            moved[k] += step
            legs = (inverse_kinematics(Geometry.from_parameters(moved, model, names), poses) - base) / step
            columns.append(np.einsum("Pnai,ni->Pna", maps, legs).ravel())
        wanted = np.einsum("Pnai,ni->Pna", maps, target - base).ravel()
        values = values + np.linalg.lstsq(np.array(columns).T, wanted, rcond=None)[0]
        current = Geometry.from_parameters(values, model, names)
    return current


def deflection_left(
    model: Geometry, names: tuple[str, ...], payload: Payload, poses: np.ndarray, points: np.ndarray
) -> np.ndarray:
    """What of the load the compliant equivalent cannot take up: each leg's length error (n, 6) mm at poses,
    actual minus what ``model`` needs, when :func:`compliant_equivalent` commands ``model`` loaded."""
    commanding = compliant_equivalent(model, names, payload, poses, points)
    needed = inverse_kinematics(model, poses) + leg_deflections(model, poses, payload)
    return inverse_kinematics(commanding, poses) - needed


def leg_error_maps(model: Geometry, poses: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """∂(point)/∂(leg length) (P, n, 3, 6) of each point (P, 3) in {P} and ∂(turn)/∂(leg length) (n, 3, 6), rad/mm,
    absolute (not relative to home): a leg longer than its encoder says moves the platform so."""
    poses = np.asarray(poses, dtype=float)
    pose_jacobian = pose_parameter_jacobian(model, poses, LEG_OFFSETS)
    tool = np.stack([point_jacobian(poses, pose_jacobian, point) for point in points])
    turn = np.einsum("nij,njp->nip", angular_velocity_map(poses[:, :3]), pose_jacobian[:, :3])
    return tool, turn


def use_errors(
    model: Geometry,
    poses: np.ndarray,
    points: np.ndarray,
    use: UseConditions,
    periodic: float,
    drift: float,
    names: tuple[str, ...],
    parameter_maps: tuple[np.ndarray, np.ndarray],
    leg_maps: tuple[np.ndarray, np.ndarray],
    shift: np.ndarray | None,
    draws: int,
    rng: np.random.Generator,
    heat_shift: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The errors at use (draws, P, n, 3), mm, and turns (draws, n, 3), rad, of every source but the directions.

    ``periodic``: the screws' v2πp, mm; ``drift``: σ of each leg's thermal drift, mm/h;
    ``parameter_maps``: ∂(point)/∂ρ (P, n, 3, p) and ∂(turn)/∂ρ (n, 3, p), relative to home, of the
    statement's parameters ``names``; ``leg_maps``: :func:`leg_error_maps` at ``poses`` and ``points``;
    ``shift`` (p, 6): ∂θ̂/∂ of each joint's axis offset while measuring
    (:func:`systematic_leg_errors`), None where the fit did not give it (the joints then at use alone);
    ``heat_shift`` (p, 6): ∂θ̂/∂ of each leg's drift rate while measuring (mm per mm/h), likewise for the heat.
    """
    tool, turn = leg_maps
    extensions = inverse_kinematics(model, poses)  # (n, 6) encoder travel, mm
    # the joints: per draw an axis offset per leg, at use and as it moved the fit
    factors = rng.standard_normal((draws, 6)) * use.joint_offset
    legs = np.einsum("nis,ds->dni", systematic_leg_errors(model, poses), factors)  # (draws, n, 6)
    if use.payload is not None:  # the load the exported machine cannot take up (the fit's geometry is rigid)
        legs += deflection_left(model, names, use.payload, poses, points)[None]
    amplitude = rng.standard_normal((draws, 6)) * periodic / 4.0
    phase = rng.uniform(0.0, 2.0 * np.pi, (draws, 6))
    legs += amplitude[:, None] * np.sin(2.0 * np.pi * extensions[None] / use.lead_pitch + phase[:, None])
    hours = use.working_period_h + use.elapsed_h
    rates = (rng.standard_normal((draws, 1)) + rng.standard_normal((draws, 6)) * THERMAL_OWN_SHARE) * drift  # mm/h
    thermal = rates * hours
    errors = np.einsum("pnai,dni->dpna", tool, legs)
    turns = np.einsum("nai,dni->dna", turn, legs)
    errors, turns = errors - errors[:, :, :1], turns - turns[:, :1]  # the datum: a part is cut from home's
    # the legs' drift since the middle of the measuring (the fitted geometry's state), to the period's end, none
    # of it taken off at home: at least what the truth's datum at the period's start leaves (conventions §17)
    errors += np.einsum("pnai,di->dpna", tool, thermal)
    turns += np.einsum("nai,di->dna", turn, thermal)
    # the fit, measuring the same joints and heat, moved the geometry: it commands with that
    moved = (0.0 if shift is None else factors @ shift.T) + (0.0 if heat_shift is None else rates @ heat_shift.T)
    if shift is not None or heat_shift is not None:  # (draws, p)
        errors -= np.einsum("pnaq,dq->dpna", parameter_maps[0], moved)
        turns -= np.einsum("naq,dq->dna", parameter_maps[1], moved)
    return errors, turns


def worst_directions(errors: np.ndarray, play_maps: np.ndarray, lost: np.ndarray) -> np.ndarray:
    """The largest error norm (draws, rows) over every combination of the legs' arriving directions.

    ``errors`` (draws, rows, 3) mm; ``play_maps`` (rows, 3, 6): ∂(point)/∂(leg length) at each row (home's
    row: the datum, taken extending, has none); ``lost`` (draws, 6) mm: what a retracting leg meets
    (:meth:`UseConditions.lost_at_use`).
    """
    rows = len(play_maps)
    columns = play_maps.reshape(rows * 3, 6).T  # (6, rows·3): one matrix product per chunk (BLAS)
    largest = np.empty(errors.shape[:2])
    for start in range(0, len(errors), CHUNK):
        stop = min(start + CHUNK, len(errors))
        patterns = DIRECTION_PATTERNS[None] * lost[start:stop, None, :]  # (chunk, 64, 6)
        total = (patterns @ columns).reshape(stop - start, len(DIRECTION_PATTERNS), rows, 3)
        total += errors[start:stop, None]
        # the largest norm is the root of the largest square: one root per (draw, row)
        largest[start:stop] = np.sqrt(np.einsum("dkra,dkra->dkr", total, total).max(axis=1))
    return largest
