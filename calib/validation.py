"""Validation and accuracy: what a machine user gets from a calibrated model.

- :func:`validation_line` — the paper's Fig. 10 on a machine: with the probe
  ball at fixed X_W and Z_W, move 200 mm along Y_W commanding with a model; the
  indicator gives the height error along the line.
- :func:`workspace_moves`, :func:`true_displacement_errors`,
  :func:`predicted_displacement_errors` — displacement errors of the tool point
  (the probe ball) for moves over the workspace: ±100 mm along X, Y and Z from
  home, and a grid over the table; true ones where the truth is known (the
  virtual machine), predicted ones from a covariance.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from .constraints import C1
from .equations import point_jacobian, pose_parameter_jacobian
from .geometry import Geometry, parameter_index
from .hardware import DEFAULT_FEED_RATE, Machine
from .kinematics import forward_kinematics, inverse_kinematics, point_positions
from .planes import CalibrationSetup
from .rotation import rotation_matrix

#: The paper's validation line: 200 mm along Y_W, sampled every 5 mm.
LINE_LENGTH, LINE_POINTS = 200.0, 41
#: Workspace moves shorter than this are left out of the accuracy figures, mm.
MIN_MOVE = 20.0


@dataclasses.dataclass(frozen=True)
class ValidationResult:
    """Height error along a validation line, commanded with one model.

    Attributes
    ----------
    model : str
        Name of the model that commanded the line.
    positions : (n,) ndarray, mm
        Position along Y_W from the line's start.
    heights : (n,) ndarray, mm
        Height of the probe ball relative to the first point, from the indicator
        (a reading above the first means the ball is lower).
    """

    model: str
    positions: np.ndarray
    heights: np.ndarray

    @property
    def peak_to_valley(self) -> float:
        """mm."""
        return float(np.ptp(self.heights))

    def to_dict(self) -> dict[str, object]:
        return {
            "model": self.model,
            "positions_mm": self.positions.tolist(),
            "heights_um": (self.heights * 1e3).tolist(),
            "peak_to_valley_um": self.peak_to_valley * 1e3,
        }


def validation_line(
    machine: Machine,
    model: Geometry,
    setup: CalibrationSetup,
    *,
    height: float = 0.0,
    length: float = LINE_LENGTH,
    points: int = LINE_POINTS,
    feed_rate: float = DEFAULT_FEED_RATE,
    overshoot: float = 0.05,
) -> ValidationResult:
    """Run the paper's validation line on ``machine``, commanding with ``model``.

    The table is at ``height``, centred under the probe; the platform stays
    level; the ball moves from −length/2 to +length/2 along Y_W through the
    table centre. Every point is approached with each leg's last move
    extending (overshoot), so backlash acts alike along the line.
    """
    centre = setup.centre(model, C1)
    machine.mount_indicators("probe")
    machine.set_table(height, tuple(centre))
    offsets = np.linspace(-0.5 * length, 0.5 * length, points)
    balls = np.column_stack([np.full(points, centre[0]), centre[1] + offsets, np.full(points, height)])
    poses = np.column_stack([np.zeros((points, 3)), balls - model.probe_ball])
    targets = inverse_kinematics(model, poses)
    readings = np.empty(points)
    for k, target in enumerate(targets):
        machine.move_legs(np.array([target - overshoot, target]), feed_rate)
        readings[k] = machine.read_indicators().values[0]
    machine.log_event(f"validation line commanded with {model.name}: P-V {np.ptp(readings) * 1e3:.1f} µm")
    return ValidationResult(model.name, offsets - offsets[0], -(readings - readings[0]))


# ---------------------------------------------------------------------- displacement accuracy
@dataclasses.dataclass(frozen=True)
class Move:
    """A commanded move of the tool point from ``start`` to ``end`` (poses, rad and mm)."""

    name: str
    start: np.ndarray
    end: np.ndarray


def workspace_moves(model: Geometry, setup: CalibrationSetup, grid: int = 5) -> list[Move]:
    """±100 mm along X_W, Y_W, Z_W from home, and a grid over the table, from home (level platform)."""
    home = np.array(model.home_pose)
    moves = []
    for axis, name in zip((3, 4, 5), "XYZ", strict=True):
        for sign in (-1.0, 1.0):
            end = home.copy()
            end[axis] += sign * 100.0
            moves.append(Move(f"{'+' if sign > 0 else '-'}100 mm {name}", home, end))
    centre = setup.centre(model, C1)
    half = 0.5 * np.asarray(setup.table_size) - setup.table_margin - 50.0
    start = point_positions(home, model.probe_ball)
    for x in np.linspace(-half[0], half[0], grid):
        for y in np.linspace(-half[1], half[1], grid):
            ball = np.r_[centre[0] + x, centre[1] + y, 0.0]
            if np.linalg.norm(ball - start) < MIN_MOVE:
                continue  # no move to speak of: its error is rounding, its prediction ~0
            end = np.r_[0.0, 0.0, 0.0, ball - model.probe_ball]
            moves.append(Move(f"table ({x:+.0f}, {y:+.0f}) mm", home, end))
    lower, upper = model.stroke
    return [
        m
        for m in moves
        if np.all((inverse_kinematics(model, m.end) >= lower) & (inverse_kinematics(model, m.end) <= upper))
    ]


def _probe_positions(machine: Geometry, poses: np.ndarray) -> np.ndarray:
    return point_positions(poses, machine.probe_ball)


def true_displacement_errors(truth: Geometry, model: Geometry, moves: Sequence[Move]) -> np.ndarray:
    """|actual − commanded| displacement of the tool point (n,), mm, commanding with ``model``.

    ``truth`` must be expressed in the model's frames (the identification's gauge).
    """
    starts = np.array([m.start for m in moves])
    ends = np.array([m.end for m in moves])
    actual_start = forward_kinematics(truth, inverse_kinematics(model, starts), check_stroke=False).poses
    actual_end = forward_kinematics(truth, inverse_kinematics(model, ends), check_stroke=False).poses
    commanded = _probe_positions(model, ends) - _probe_positions(model, starts)
    actual = _probe_positions(truth, actual_end) - _probe_positions(truth, actual_start)
    return np.linalg.norm(actual - commanded, axis=1)


def _tool_sensitivity(model: Geometry, poses: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """∂(tool point in {W})/∂ρ (n, 3, p) with the encoder readings held."""
    dx = pose_parameter_jacobian(model, poses, names)
    result = point_jacobian(poses, dx, model.probe_ball)
    columns = parameter_index(list(names))
    probe = [k for k, c in enumerate(columns) if names[k].startswith("PE")]
    if probe:
        R = rotation_matrix(poses[:, :3])
        for k in probe:
            result[:, :, k] += R[:, :, "xyz".index(names[k][-1])]
    return result


def predicted_displacement_errors(
    model: Geometry, covariance: np.ndarray, names: Sequence[str], moves: Sequence[Move]
) -> np.ndarray:
    """Predicted standard error (n,), mm, of the tool point's displacement (√ of the 3D variance)."""
    starts = np.array([m.start for m in moves])
    ends = np.array([m.end for m in moves])
    difference = _tool_sensitivity(model, ends, names) - _tool_sensitivity(model, starts, names)
    variance = np.einsum("nap,pq,naq->n", difference, covariance, difference)
    return np.sqrt(variance)


def probe_height_standard_errors(
    model: Geometry, covariance: np.ndarray, names: Sequence[str], poses: np.ndarray
) -> np.ndarray:
    """Predicted standard error (n,), mm, of the tool point's height at poses, relative to home."""
    sensitivity = _tool_sensitivity(model, poses, names)[:, 2, :]
    home = _tool_sensitivity(model, np.array(model.home_pose)[None], names)[0, 2, :]
    return np.sqrt(np.einsum("np,pq,nq->n", sensitivity - home, covariance, sensitivity - home))
