"""The truth at use: where the calibrated machine really puts the tool, as a part meets it.

What a virtual run holds against its statement (:mod:`calib.estimation.use`): the
calibrated model commands the true machine at every pose of a grid over the working
volume, with each leg arriving from either direction (all 2⁶ combinations), over the
working period after the calibration (its start, middle and end), at the probe ball
and at a tool of the declared length. It is evaluated on the kinematic truth — the
screws' lead error, the play, the thermal growth, the joints that are not points —
plus the physics' static deflection under the payload (:func:`testbed.model.carried_payload`,
:mod:`calib.machine.statics`; the physics testbed settles there to 0.1 µm,
``tests/test_statics.py``), not by stepping the physics through every pose.

During the working period the machine keeps moving at :data:`USE_LEG_SPEED` (its
screws' heating tends to that speed's steady state), and the shop's ambient drift
and each leg's own drift go on.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from calib import Geometry, forward_kinematics, inverse_kinematics, point_positions, rotation_matrix
from calib.estimation.use import DIRECTION_PATTERNS, UseConditions
from calib.machine.screws import ScrewCompensation
from calib.machine.statics import Payload, leg_deflections

from ..imperfections import Imperfections, JointGeometry

#: The legs' mean speed during the working period, mm/s (the profiles' heating reference).
USE_LEG_SPEED = 10.0
#: The working period's instants the truth is taken at, as shares of it.
PERIOD_SHARES = (0.0, 0.5, 1.0)
#: Passes of the joints' and the load's correction at the pose they move the platform to.
REFINE = 3


@dataclasses.dataclass(frozen=True)
class MachineState:
    """The thermal state the calibration left: machine time (s) and each screw's heating (6,) µm."""

    time_s: float = 0.0
    heating_um: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(6))


def reached_poses(
    truth: Geometry,
    imperfections: Imperfections,
    motor: np.ndarray,
    retracting: np.ndarray,
    hours: np.ndarray,
    state: MachineState,
    payload: Payload | None,
    guess: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Where the true machine stands (N, 6) with its motors at ``motor`` (N, 6) mm from encoder zero, each leg
    arrived retracting where ``retracting`` (N, 6) is 1, ``hours`` (N,) into the working period; and whether the
    forward kinematics converged (N,)."""
    lead, lost = imperfections.lead, imperfections.backlash.lost_motion
    legs = lead.nut(motor) - np.where(retracting > 0, -0.5, 0.5) * lost  # the play: lagging the last direction
    thermal = imperfections.thermal
    if thermal.active:
        seconds = hours * 3600.0
        steady = thermal.heating_um_per_mm_s * USE_LEG_SPEED
        decay = np.exp(-seconds / thermal.time_constant_s)[:, None]
        heating = steady + (state.heating_um - steady) * decay
        legs = legs + thermal.growth(state.time_s + seconds, truth.leg_offsets + legs, heating)
    joints = imperfections.joints if imperfections.joints.active else None
    axes = JointGeometry.first_axes(truth) if joints is not None else None
    poses, converged = guess, np.ones(len(motor), dtype=bool)
    for _ in range(REFINE if joints is not None or payload is not None else 1):
        targets = legs.copy()
        if joints is not None:
            targets += joints.correction(truth, poses, axes)
        if payload is not None:
            targets -= leg_deflections(truth, poses, payload)
        result = forward_kinematics(truth, targets, poses, check_stroke=False)
        poses, converged = result.poses, result.converged
    return poses, converged


def errors_at_use(
    truth: Geometry,
    truth_in_gauge_map: tuple[np.ndarray, np.ndarray],
    imperfections: Imperfections,
    model: Geometry,
    poses: np.ndarray,
    use: UseConditions,
    state: MachineState,
    payload: Payload | None,
    screws: ScrewCompensation | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The worst error (n, 3) mm, the largest error along each axis (n, 3) mm and the worst turn (n, 3) rad of
    ``model`` commanding the truth at poses (n, 6), over the directions, the period and the two points.

    ``truth_in_gauge_map``: R, t taking the truth's {W} to the identification's (:func:`frame_map`);
    ``screws``: the controller's screw compensation (the motor that puts each nut where asked). Relative to the
    datum: home, every leg extending, at the period's start. NaN where the truth does not assemble.
    """
    from scipy.spatial.transform import Rotation

    R, t = truth_in_gauge_map
    poses = np.asarray(poses, dtype=float)
    n = len(poses)
    patterns = DIRECTION_PATTERNS if use.directions == "either" else DIRECTION_PATTERNS[:1]
    shares = PERIOD_SHARES if use.working_period_h > 0.0 else (0.0,)
    # every (pose, directions, instant): home, all extending, at the start first — the datum
    grid = np.array([(k, d, s) for k in range(n) for d in range(len(patterns)) for s in range(len(shares))])
    hours = np.array(shares)[grid[:, 2]] * use.working_period_h
    commanded = poses[grid[:, 0]]
    encoders = inverse_kinematics(model, poses)[grid[:, 0]]
    play = model.play_compensation
    if play is not None:  # the controller's compensation (LinuxCNC BACKLASH, positive latch): retracting, that shorter
        encoders = encoders - patterns[grid[:, 1]] * play
    motor = encoders if screws is None else screws.motor(encoders)
    reached, converged = reached_poses(
        truth, imperfections, motor, patterns[grid[:, 1]], hours, state, payload, commanded
    )
    points = use.tool_points(model)
    true_points = use.tool_points(truth)
    errors = np.stack(
        [
            point_positions(reached, true_points[j]) @ R.T + t - point_positions(commanded, points[j])
            for j in range(len(points))
        ],
        axis=1,
    )  # (N, points, 3)
    errors = errors - errors[:1]
    errors[~converged] = np.nan
    # the platform's actual orientation against the commanded, in the identification's {W}, relative to the datum's
    turned = Rotation.from_matrix(
        np.einsum("ij,njk,nlk->nil", R, rotation_matrix(reached[:, :3]), rotation_matrix(commanded[:, :3]))
    )
    turns = (turned * turned[0].inv()).as_rotvec()
    turns[~converged] = np.nan
    per_pose = errors.reshape(n, -1, 3)
    norms = np.linalg.norm(per_pose, axis=-1)
    worst = np.full((n, 3), np.nan)
    axis_maxima = np.full((n, 3), np.nan)
    turn_worst = np.full((n, 3), np.nan)
    turn_rows = turns.reshape(n, -1, 3)
    for k in range(n):
        if np.all(np.isfinite(norms[k])):
            worst[k] = per_pose[k, int(np.argmax(norms[k]))]
            axis_maxima[k] = np.abs(per_pose[k]).max(axis=0)
            turn_worst[k] = turn_rows[k, int(np.argmax(np.linalg.norm(turn_rows[k], axis=-1)))]
    return worst, axis_maxima, turn_worst
