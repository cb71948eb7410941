"""The sensing set-up and constraint planes: where calibration configurations may lie.

A constraint plane is the granite table at one height h (its top at z = h in
{W}, conventions §7), with the held coordinates of the constraint operator fixed at
the values of the plane's *reference configuration* (the touch-off at the
plane centre). A configuration on the plane is given by the free coordinates
F of the operator's frame (paper eq. 6); the other coordinates keep the
reference's values.

Indicator model shared by design, testbed and procedure: each contact ball is
a point fixed in {P} — the ball's contact point at the set-up's reference
reading (mid-travel). A reading r means the ball sits (r − r_ref) higher than
that point, along Z_P: the reading increases as the platform moves toward the
table (conventions §6).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from calib import defaults
from calib._checks import check_poses
from calib.errors import HexcalError
from calib.machine.geometry import DEFAULT_INDICATOR_RADIUS, Geometry
from calib.machine.kinematics import leg_vectors, point_positions, within_stroke
from calib.machine.rotation import TWIST_COORDINATES, rotation_matrix
from calib.setup.constraints import ConstraintOperator

#: A plate design's planes and configurations per plane when none are given, by constraint. C1: the paper's
#: 3 × 60. C3 holds each plane's tilt, and the platform joints' heights (P3z + P4z, with the leg offsets) are
#: told apart only by planes held at tilts of both signs: on the paper's 3 × 20 (tilts 0, +t about X, +t about
#: Y) that direction dominates the statement (146 µm median on the physics, 2.1× the truth); 5 planes cycle
#: ±t about both axes and, with the same 60 configurations (180 equations), state half that (docs/accuracy.md).
DEFAULT_PLANES = {"C1": 3, "C3": 5}
DEFAULT_PER_PLANE = {"C1": 60, "C3": 12}


def design_size(constraint: str, planes: int | None = None, per_plane: int | None = None) -> tuple[int, int]:
    """(planes, configurations per plane) of a plate design: as given, the constraint's default where 0 or None."""
    constraint = constraint.upper()
    return planes or DEFAULT_PLANES[constraint], per_plane or DEFAULT_PER_PLANE[constraint]


def by_constraint(defaults: dict[str, int]) -> str:
    """A default by constraint as help texts say it: ``"C1 3, C3 5"``."""
    return ", ".join(f"{constraint} {value}" for constraint, value in defaults.items())


#: Search box half-widths of free angles around the reference: Ω_x, Ω_y, Ω_z, rad.
ANGLE_SEARCH_HALF_WIDTH = (0.35, 0.35, 0.6)
#: Search box half-width of a free vertical position (operators that leave P_z free), mm.
HEIGHT_SEARCH_HALF_WIDTH = 200.0


@dataclasses.dataclass(frozen=True)
class CalibrationSetup:
    """The sensing set-up: table, indicators and motion limits (mm, rad, degrees).

    Parameters
    ----------
    table_size : (2,) float, mm
        Table top extent along X_W and Y_W (paper: 500 × 500 mm²).
    table_centre : (2,) float or None, mm, in {W}
        Table centre; ``None``: under the contact balls' home position (conventions §7):
        the probe ball for C1, the centroid of the three indicator balls for C3.
    table_margin : float, mm
        Contact balls stay this far inside the table edges: room for the true
        machine to sit a few mm away from where the design model puts it.
    indicator_travel : float, mm
        Plunger travel (paper: 25 mm); readings run from 0 to this.
    indicator_noise : float, mm
        Standard deviation of an indicator reading (0.3 µm).
    indicator_resolution : float, mm
        Reading quantum (1 µm).
    joint_limit_deg : float, degrees
        Largest turn of a leg away from its home direction, seen from the base
        (ball joint) and from the platform (universal joint).
    stroke_margin : float, mm
        Encoder targets stay this far inside the stroke: room for the true
        machine's leg lengths to differ from the design's (the paper: ±5 mm).
    min_separation : float, mm
        Smallest distance between two configurations of one plane, in the
        operator frame's coordinates (angles scaled by 150 mm).
    """

    table_size: tuple[float, float] = defaults.default("table_size")
    table_centre: tuple[float, float] | None = None
    table_margin: float = 25.0
    indicator_travel: float = defaults.default("indicator_travel")
    indicator_noise: float = defaults.default("indicator_noise")
    indicator_resolution: float = defaults.default("indicator_resolution")
    joint_limit_deg: float = 30.0
    stroke_margin: float = 10.0
    min_separation: float = 2.0

    def __post_init__(self) -> None:
        for name in ("table_size", "indicator_travel", "joint_limit_deg"):
            value = min(self.table_size) if name == "table_size" else getattr(self, name)
            if not value > 0.0:
                raise HexcalError(f"CalibrationSetup.{name}: expected a positive value, got {value}")
        for name in ("table_margin", "indicator_noise", "indicator_resolution", "stroke_margin", "min_separation"):
            if not getattr(self, name) >= 0.0:
                raise HexcalError(f"CalibrationSetup.{name}: expected ≥ 0, got {getattr(self, name)}")

    @property
    def reference_reading(self) -> float:
        """Mid-travel reading, mm: where the contact-ball points of the machine file sit."""
        return 0.5 * self.indicator_travel

    def usable_half_extent(self) -> np.ndarray:
        """Half-widths (2,) of the table area the contact balls may use, mm: the table less its margin."""
        return 0.5 * np.asarray(self.table_size, dtype=float) - self.table_margin

    @property
    def measurement_sigma(self) -> float:
        """σ of one height equation, mm: noise and quantisation (resolution / √12) combined."""
        return math.hypot(self.indicator_noise, self.indicator_resolution / math.sqrt(12.0))

    def centre(self, geometry: Geometry, operator: ConstraintOperator) -> np.ndarray:
        """Table centre (2,) in {W}, mm."""
        if self.table_centre is not None:
            return np.asarray(self.table_centre, dtype=float)
        return point_positions(geometry.home_pose, operator.sensing_points(geometry)).mean(axis=0)[:2]

    def to_dict(self) -> dict[str, object]:
        data = dataclasses.asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in data.items() if v is not None}


@dataclasses.dataclass(frozen=True)
class ConstraintPlane:
    """One constraint plane: the table at ``table_height`` (mm, in {W}).

    ``held_tilt`` (Ω_x, Ω_y, rad) is the platform tilt the reference
    configuration holds when the operator holds the tilt (C3: three different
    set readings, conventions §8); ignored when the tilt is free (C1).
    """

    table_height: float
    held_tilt: tuple[float, float] = (0.0, 0.0)

    def to_dict(self) -> dict[str, object]:
        return {"table_height": self.table_height, "held_tilt": list(self.held_tilt)}


def default_planes(
    operator: ConstraintOperator, count: int = 3, span: float = 100.0, tilt: float = 0.03
) -> list[ConstraintPlane]:
    """Planes at heights 0, +s, −s, +2s, … up to ±``span`` mm and, where the tilt is held, varied tilts.

    The first plane's table top is {W}'s X–Y plane (conventions §7). Held tilts cycle
    through (0, 0), (+t, 0), (0, +t), (−t, 0), (0, −t) rad.
    """
    if count < 1:
        raise HexcalError(f"planes: expected at least one constraint plane, got {count}")
    spacing = span / max(1, count // 2)
    heights = [0.0] + [spacing * ((k + 1) // 2) * (1 if k % 2 else -1) for k in range(1, count)]
    tilts = [(0.0, 0.0), (tilt, 0.0), (0.0, tilt), (-tilt, 0.0), (0.0, -tilt)]
    holds_tilt = operator.held[0] or operator.held[1]
    return [ConstraintPlane(h, tilts[k % len(tilts)] if holds_tilt else (0.0, 0.0)) for k, h in enumerate(heights)]


# ---------------------------------------------------------------------- frames
def frame_coordinates(geometry: Geometry, operator: ConstraintOperator, poses: np.ndarray) -> np.ndarray:
    """Twist coordinates (…, 6) of the operator's frame for poses of {P} (…, 6)."""
    poses = check_poses(poses)
    if operator.frame == "platform":
        return poses.copy()
    return np.concatenate([poses[..., :3], point_positions(poses, geometry.probe_ball)], axis=-1)


def poses_from_frame(geometry: Geometry, operator: ConstraintOperator, coordinates: np.ndarray) -> np.ndarray:
    """Poses of {P} (…, 6) from twist coordinates of the operator's frame (inverse of the above)."""
    coordinates = check_poses(coordinates, "coordinates")
    if operator.frame == "platform":
        return coordinates.copy()
    R = rotation_matrix(coordinates[..., :3])
    position = coordinates[..., 3:] - np.einsum("...jk,k->...j", R, geometry.probe_ball)
    return np.concatenate([coordinates[..., :3], position], axis=-1)


def reference_coordinates(
    geometry: Geometry, operator: ConstraintOperator, plane: ConstraintPlane, setup: CalibrationSetup
) -> np.ndarray:
    """The plane's reference configuration (6,) in the operator frame's coordinates.

    The contact balls' centroid is over the table centre at the table height,
    the platform has the plane's held tilt (or none) and Ω_z = 0.
    """
    tilt = plane.held_tilt if (operator.held[0] or operator.held[1]) else (0.0, 0.0)
    angles = np.array([tilt[0], tilt[1], 0.0])
    balls = operator.sensing_points(geometry) @ rotation_matrix(angles).T
    target = np.r_[setup.centre(geometry, operator), plane.table_height]
    return frame_coordinates(geometry, operator, np.r_[angles, target - balls.mean(axis=0)])


def set_readings(
    geometry: Geometry, operator: ConstraintOperator, plane: ConstraintPlane, setup: CalibrationSetup, poses: np.ndarray
) -> np.ndarray:
    """Indicator readings (…, m) at poses on a flat table at the plane's height, mm."""
    heights = point_positions(poses, operator.sensing_points(geometry))[..., 2]
    return setup.reference_reading + (plane.table_height - heights)


# ---------------------------------------------------------------------- reachability
@dataclasses.dataclass(frozen=True)
class Reachability:
    """Which poses a set-up can visit: stroke, joint angles and table."""

    geometry: Geometry
    operator: ConstraintOperator
    setup: CalibrationSetup

    def __post_init__(self) -> None:
        legs = leg_vectors(self.geometry, self.geometry.home_pose)
        home_units = legs / np.linalg.norm(legs, axis=-1, keepdims=True)
        R = rotation_matrix(self.geometry.home_pose[:3])
        object.__setattr__(self, "_home_base", home_units)
        object.__setattr__(self, "_home_platform", home_units @ R)  # Rᵀ u, row-wise
        object.__setattr__(self, "_table_centre", self.setup.centre(self.geometry, self.operator))

    def _legs(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """At poses (…, 6): the encoder targets (…, 6), each leg's turn (…, 6) from its home direction, seen from
        the base and from the platform, degrees, and R (…, 3, 3)."""
        R = rotation_matrix(poses[..., :3])
        legs = poses[..., None, 3:] + np.einsum("...jk,ik->...ij", R, self.geometry.platform_joints)
        legs -= self.geometry.base_joints_world
        lengths = np.linalg.norm(legs, axis=-1)
        units = legs / lengths[..., None]
        in_platform = np.einsum("...ij,...ki->...kj", R, units)  # Rᵀ u_k
        base = np.degrees(np.arccos(np.clip(np.einsum("...kj,kj->...k", units, self._home_base), -1.0, 1.0)))
        platform = np.einsum("...kj,kj->...k", in_platform, self._home_platform)
        return lengths - self.geometry.leg_offsets, base, np.degrees(np.arccos(np.clip(platform, -1.0, 1.0))), R

    def _on_table(self, poses: np.ndarray, R: np.ndarray) -> np.ndarray:
        points = self.operator.sensing_points(self.geometry)
        balls = poses[..., None, 3:5] + np.einsum("...jk,ik->...ij", R[..., :2, :], points)
        return np.all(np.abs(balls - self._table_centre) <= self.setup.usable_half_extent(), axis=(-1, -2))

    def reachable(self, poses: np.ndarray) -> np.ndarray:
        """True where a pose (…, 6) is within stroke and joint limits with its balls on the table."""
        poses = check_poses(poses)
        dq, base, platform, R = self._legs(poses)
        inside = within_stroke(self.geometry, dq, margin=self.setup.stroke_margin)
        limit = self.setup.joint_limit_deg
        angles_ok = np.all((base <= limit) & (platform <= limit), axis=-1)
        return inside & angles_ok & self._on_table(poses, R)

    def explain(self, pose: np.ndarray) -> list[str]:
        """Why a pose (6,) is not reachable: one phrase per violated limit (empty if reachable)."""
        pose = check_poses(pose).reshape(6)
        dq, base, platform, R = self._legs(pose)
        reasons = []
        if not within_stroke(self.geometry, dq, margin=self.setup.stroke_margin):
            reasons.append(
                f"encoder targets {np.round(dq, 1).tolist()} mm outside the stroke "
                f"{self.geometry.stroke.tolist()} mm (margin {self.setup.stroke_margin:g} mm)"
            )
        worst = max(base.max(), platform.max())
        if worst > self.setup.joint_limit_deg:
            reasons.append(f"a joint turns {worst:.1f}° for a limit of {self.setup.joint_limit_deg:g}°")
        if not self._on_table(pose, R):
            reasons.append(
                f"a contact ball falls off the {self.setup.table_size[0]:g} × {self.setup.table_size[1]:g} mm "
                f"table (margin {self.setup.table_margin:g} mm)"
            )
        return reasons


def free_indices(operator: ConstraintOperator, free: Sequence[str] | None) -> np.ndarray:
    """Indices of the free vector F among the twist coordinates; default: every free coordinate."""
    if free is None:
        return np.array([TWIST_COORDINATES.index(c) for c in operator.free_coordinates], dtype=int)
    free = list(free)
    if not free:
        raise HexcalError(f"free: the free vector is empty; expected a subset of {list(operator.free_coordinates)}")
    unknown = [c for c in free if c not in operator.free_coordinates]
    if unknown:
        raise HexcalError(
            f"free: {unknown} are not free under {operator.name}; expected a subset of "
            f"{list(operator.free_coordinates)}"
        )
    return np.array(sorted(TWIST_COORDINATES.index(c) for c in free), dtype=int)


def search_box(
    geometry: Geometry, operator: ConstraintOperator, setup: CalibrationSetup, free: np.ndarray, reference: np.ndarray
) -> np.ndarray:
    """Bounds (len(free), 2) of the free coordinates around the reference, rad and mm."""
    half = 0.5 * np.asarray(setup.table_size)
    lever = 0.0
    if operator.frame == "platform":
        # the platform origin may sit off the balls' centroid by the balls' spread
        lever = np.linalg.norm(operator.sensing_points(geometry)[:, :2], axis=1).max()
    widths = np.r_[ANGLE_SEARCH_HALF_WIDTH, half[0] + lever, half[1] + lever, HEIGHT_SEARCH_HALF_WIDTH]
    return np.column_stack([reference[free] - widths[free], reference[free] + widths[free]])


#: Angles count as this many mm when measuring separations between configurations.
SEPARATION_LEVER_MM = DEFAULT_INDICATOR_RADIUS
