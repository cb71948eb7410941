"""Validation and accuracy: what a machine user gets from a calibrated model.

- :func:`validation_line` — the paper's Fig. 10 on a machine: with the probe
  ball at fixed X_W and Z_W, move 200 mm along Y_W commanding with a model; the
  indicator gives the height error along the line.
- :func:`workspace_moves` — moves of the tool point (the probe ball) over the
  workspace: ±100 mm along X, Y and Z from home, and a grid over the table.
  :mod:`calib.estimation.accuracy` predicts their errors from a covariance; the virtual
  lab (``testbed.lab``) measures them against the truth.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from calib.acquisition.hardware import DEFAULT_FEED_RATE, Machine
from calib.estimation.accuracy import Move
from calib.machine.geometry import Geometry
from calib.machine.kinematics import inverse_kinematics, point_positions
from calib.setup.constraints import C1
from calib.setup.planes import CalibrationSetup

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
            "heights_mm": self.heights.tolist(),
            "heights_um": (self.heights * 1e3).tolist(),
            "peak_to_valley_um": self.peak_to_valley * 1e3,
        }

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> ValidationResult:
        return cls(str(data["model"]), np.array(data["positions_mm"], dtype=float), np.array(data["heights_mm"]))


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
    reference: str | None = None,
) -> ValidationResult:
    """Run the paper's validation line on ``machine``, commanding with ``model``.

    The table is at ``height``, centred under the probe; the platform stays
    level; the ball moves from −length/2 to +length/2 along Y_W through the
    table centre. Every point is approached with each leg's last move
    extending (overshoot), so backlash acts alike along the line.
    ``reference``: a set-up's face-up reference to run it on instead (the plate of a set-up of
    references), placed at level ``height`` by the operator
    (:meth:`calib.acquisition.hardware.SetupMachine.place_reference`).
    """
    centre = setup.centre(model, C1)
    if reference is not None:  # the operator places the reference, then mounts the probe
        machine.place_reference(reference, height)
        machine.mount_indicators("probe")
    else:
        machine.mount_indicators("probe")
        machine.set_table(height, tuple(centre))
    offsets = np.linspace(-0.5 * length, 0.5 * length, points)
    balls = np.column_stack([np.full(points, centre[0]), centre[1] + offsets, np.full(points, height)])
    targets = inverse_kinematics(model, np.column_stack([np.zeros((points, 3)), balls - model.probe_ball]))
    readings = np.empty(points)
    for k, target in enumerate(targets):
        machine.move_legs(np.array([target - overshoot, target]), feed_rate)
        readings[k] = machine.read_indicators().values[0]
    machine.log_event(f"validation line commanded with {model.name}: P-V {np.ptp(readings) * 1e3:.1f} µm")
    return ValidationResult(model.name, offsets - offsets[0], -(readings - readings[0]))


# ---------------------------------------------------------------------- displacement accuracy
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
    half = setup.usable_half_extent() - 50.0  # moves end 50 mm inside where the balls may go
    start = point_positions(home, model.probe_ball)
    for x in np.linspace(-half[0], half[0], grid):
        for y in np.linspace(-half[1], half[1], grid):
            ball = np.r_[centre[0] + x, centre[1] + y, 0.0]
            if np.linalg.norm(ball - start) < MIN_MOVE:
                continue  # no move to speak of: its error is rounding, its prediction ~0
            end = np.r_[0.0, 0.0, 0.0, ball - model.probe_ball]
            moves.append(Move(f"table ({x:+.0f}, {y:+.0f}) mm", home, end))
    lower, upper = model.stroke
    return [m for m in moves if np.all((dq := inverse_kinematics(model, m.end)) >= lower) and np.all(dq <= upper)]
