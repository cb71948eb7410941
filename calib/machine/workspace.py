"""Workspace summary: how far the platform can move from home within the leg stroke."""

from __future__ import annotations

import dataclasses

import numpy as np

from calib.errors import HexcalError
from calib.machine.geometry import Geometry, mounted_balls
from calib.machine.kinematics import inverse_kinematics, point_positions, probe_position, within_stroke
from calib.machine.rotation import TWIST_COORDINATES, angles_from_matrix, rotation_matrix

#: Search limits of the single-axis reach from home: rad for rotations, mm for positions.
_REACH_LIMITS = np.array([1.0, 1.0, 1.0, 2000.0, 2000.0, 2000.0])
_BISECTION_STEPS = 60
#: Largest batch of candidate poses drawn at once by :func:`sample_poses` (bounds memory).
_SAMPLE_BATCH = 65_536


@dataclasses.dataclass(frozen=True)
class WorkspaceSummary:
    """Reach of the platform from its home pose.

    Attributes
    ----------
    home_pose : (6,) ndarray, rad and mm
        Pose of {P} in {W} with every encoder at zero.
    probe_home : (3,) ndarray, mm
        The probe ball in {W} at home.
    reach : (6, 2) ndarray
        For each twist coordinate alone, the [lower, upper] displacement from
        home (rad or mm) at which the first leg reaches the end of its stroke.
    """

    home_pose: np.ndarray
    probe_home: np.ndarray
    reach: np.ndarray

    def to_dict(self) -> dict[str, object]:
        return {
            "home_pose": dict(zip(TWIST_COORDINATES, self.home_pose.tolist(), strict=True)),
            "probe_home_mm": self.probe_home.tolist(),
            "reach_from_home": {name: self.reach[k].tolist() for k, name in enumerate(TWIST_COORDINATES)},
        }


def _reach_along(geometry: Geometry, axis: int, sign: float) -> float:
    """Largest displacement along one twist coordinate from home that stays within the stroke."""
    direction = np.zeros(6)
    direction[axis] = sign

    def inside(distance: float) -> bool:
        dq = inverse_kinematics(geometry, geometry.home_pose + distance * direction)
        return bool(within_stroke(geometry, dq))

    low, high = 0.0, float(_REACH_LIMITS[axis])
    if inside(high):
        return high
    for _ in range(_BISECTION_STEPS):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if inside(middle) else (low, middle)
    return low


def workspace_summary(geometry: Geometry) -> WorkspaceSummary:
    """Home pose, probe position at home and single-axis reach within the stroke.

    Examples
    --------
    >>> summary = workspace_summary(Geometry.load("pmc-design"))
    >>> bool(summary.reach[5, 0] < 0.0 < summary.reach[5, 1])
    True
    """
    reach = np.array([[-_reach_along(geometry, axis, -1.0), _reach_along(geometry, axis, 1.0)] for axis in range(6)])
    return WorkspaceSummary(np.array(geometry.home_pose), probe_position(geometry, geometry.home_pose), reach)


#: Default half-widths of :func:`sample_poses` around home: rad, rad, rad, mm, mm, mm.
SAMPLE_HALF_WIDTHS = (0.2, 0.2, 0.4, 250.0, 280.0, 220.0)


def sample_poses(
    geometry: Geometry,
    n: int,
    rng: np.random.Generator | int | None = None,
    half_widths: tuple[float, ...] = SAMPLE_HALF_WIDTHS,
    margin: float = 0.0,
) -> np.ndarray:
    """Poses drawn uniformly around home, kept where every leg is within the stroke.

    Parameters
    ----------
    geometry : Geometry
    n : int
        Number of poses.
    rng : numpy.random.Generator, int or None
    half_widths : 6 floats
        Box half-widths around the home pose, rad and mm.
    margin : float, mm
        Keep the encoder readings this far inside the stroke.

    Returns
    -------
    poses : (n, 6) ndarray, rad and mm

    Raises
    ------
    ValueError
        If the box holds almost no reachable pose.
    """
    rng = np.random.default_rng(rng)
    half_widths = np.asarray(half_widths, dtype=float)
    if half_widths.shape != (6,) or np.any(half_widths < 0.0):
        raise HexcalError(f"half_widths: expected 6 non-negative numbers, got {half_widths.tolist()}")
    kept: list[np.ndarray] = []
    count, drawn = 0, 0
    while count < n:
        batch = min(max(1024, 4 * (n - count)), _SAMPLE_BATCH)
        poses = geometry.home_pose + rng.uniform(-1.0, 1.0, (batch, 6)) * half_widths
        inside = within_stroke(geometry, inverse_kinematics(geometry, poses), margin)
        kept.append(poses[inside])
        count += int(inside.sum())
        drawn += batch
        if drawn > 1000 * max(n, 100) and count < n:
            raise HexcalError(
                f"sample_poses: only {count} of {drawn} poses drawn were within the stroke; "
                "shrink half_widths or the margin"
            )
    return np.concatenate(kept)[:n]


def reach_problems(geometry: Geometry, summary: WorkspaceSummary | None = None) -> list[str]:
    """What keeps the machine's sensing from ever touching the table (empty if nothing does).

    The table top of the first constraint plane is z = 0 in {W} (conventions §7). The
    probe ball (and the three indicator balls) must reach it by moving the
    platform straight up or down from home within the stroke; if they cannot,
    ``world.base_origin`` or the balls are almost certainly wrong.
    """
    summary = summary or workspace_summary(geometry)
    low, high = summary.reach[5]
    problems = []
    balls = {"probe.ball": mounted_balls(geometry, "probe"), "indicators.balls": mounted_balls(geometry, "fixture")}
    for name, points in balls.items():
        heights = point_positions(geometry.home_pose, points)[:, 2]
        lowest, highest = heights.min() + low, heights.max() + high
        if not lowest <= 0.0 <= highest:
            problems.append(
                f"{name}: at home the ball{'s are' if len(points) > 1 else ' is'} at z = "
                f"{', '.join(f'{h:.1f}' for h in heights)} mm in the table frame, and moving the platform "
                f"up or down within the stroke reaches only z {heights.min() + low:+.1f} … {heights.max() + high:+.1f}"
                " mm: it can never touch the table top (z = 0); check world.base_origin (B1 seen from the "
                "table) and the ball positions"
            )
    return problems


#: The working volume's defaults: grid points per axis; half-extents of the tool point's box about
#: its home position along X_W, Y_W, Z_W, mm (cut to the reach); the platform's tilt about X_W and
#: Y_W, rad (5-axis work); the margin kept inside the stroke, mm.
VOLUME_GRID, VOLUME_HALF_EXTENT, VOLUME_TILT, VOLUME_MARGIN = 5, (150.0, 150.0, 100.0), 0.1, 1.0


@dataclasses.dataclass(frozen=True)
class Workspace:
    """Where a calibration's accuracy is claimed: the tool point's box about home and the platform's tilt.

    Parameters
    ----------
    half_extent : 3 floats, mm
        ± along X_W, Y_W, Z_W about the tool point's home position (cut to the reach).
    tilt : float, rad
        The platform tilted by ± this about X_W and about Y_W, besides level.
    per_axis : int
        Grid points along each axis.
    """

    half_extent: tuple[float, float, float] = VOLUME_HALF_EXTENT
    tilt: float = VOLUME_TILT
    per_axis: int = VOLUME_GRID

    def __post_init__(self) -> None:
        object.__setattr__(self, "half_extent", tuple(float(v) for v in self.half_extent))
        volume_poses_checks(self.per_axis, np.asarray(self.half_extent), self.tilt)

    @classmethod
    def parse(cls, text: str) -> Workspace:
        """``"HX,HY,HZ"`` or ``"HX,HY,HZ,TILT"`` (mm, mm, mm, rad), as the command line takes it."""
        try:
            values = [float(v) for v in text.split(",")]
        except ValueError:
            values = []
        if len(values) not in (3, 4):
            raise HexcalError(f"--workspace {text!r}: expected HX,HY,HZ[,TILT] (mm and rad), e.g. 150,150,100,0.1")
        return cls(tuple(values[:3]), values[3] if len(values) == 4 else VOLUME_TILT)

    def poses(self, geometry: Geometry) -> np.ndarray:
        """The grid's poses for ``geometry`` (:func:`volume_poses`)."""
        return volume_poses(geometry, self.per_axis, self.half_extent, self.tilt)

    def to_dict(self) -> dict[str, object]:
        return {"half_extent_mm": list(self.half_extent), "tilt_rad": self.tilt, "grid_per_axis": self.per_axis}

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> Workspace:
        return cls(tuple(data["half_extent_mm"]), float(data["tilt_rad"]), int(data["grid_per_axis"]))


def volume_poses_checks(per_axis: int, half_extent: np.ndarray, tilt: float) -> None:
    """Raise a :class:`HexcalError` naming what of a working volume is not usable."""
    if int(per_axis) != per_axis or per_axis < 2:
        raise HexcalError(f"per_axis: expected an integer ≥ 2, got {per_axis!r}")
    if half_extent.shape != (3,) or not np.all(half_extent >= 0.0):
        raise HexcalError(f"half_extent: expected 3 non-negative lengths (mm), got {half_extent.tolist()}")
    if not 0.0 <= tilt < np.pi / 2:
        raise HexcalError(f"tilt: expected 0 ≤ tilt < π/2 rad, got {tilt!r}")


def volume_poses(
    geometry: Geometry,
    per_axis: int = VOLUME_GRID,
    half_extent: tuple[float, float, float] = VOLUME_HALF_EXTENT,
    tilt: float = VOLUME_TILT,
    margin: float = VOLUME_MARGIN,
) -> np.ndarray:
    """Poses whose tool points fill the working volume, level and tilted: where accuracy is claimed.

    The tool point (the probe ball) runs over a ``per_axis``³ grid of the box
    ±``half_extent`` about its home position, each half-extent cut to the
    single-axis reach from home; at each point the platform is level (home
    orientation) and tilted by ±``tilt`` about X_W and about Y_W, the tool point
    held. Poses beyond the stroke (less ``margin``) are dropped. The first pose is home.

    Parameters
    ----------
    geometry : Geometry
    per_axis : int
        Grid points per axis (≥ 2).
    half_extent : 3 floats, mm
    tilt : float, rad
    margin : float, mm

    Returns
    -------
    poses : (n, 6) ndarray, rad and mm, in {W}

    Examples
    --------
    >>> poses = volume_poses(Geometry.load("pmc-design"))
    >>> bool(np.allclose(poses[0], Geometry.load("pmc-design").home_pose)), len(poses) > 50
    (True, True)
    """
    half_extent = np.asarray(half_extent, dtype=float)
    volume_poses_checks(per_axis, half_extent, tilt)
    home = np.array(geometry.home_pose)
    reach = workspace_summary(geometry).reach[3:]
    low, high = np.maximum(reach[:, 0], -half_extent), np.minimum(reach[:, 1], half_extent)
    axes = [np.linspace(a, b, int(per_axis)) for a, b in zip(low, high, strict=True)]
    offsets = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    tool_home = point_positions(home, geometry.probe_ball)
    R_home = rotation_matrix(home[:3])
    c, s = np.cos(tilt), np.sin(tilt)
    tilts = [np.eye(3)]
    for sign in (1.0, -1.0):
        tilts.append(np.array([[1, 0, 0], [0, c, -sign * s], [0, sign * s, c]]))  # about X_W
        tilts.append(np.array([[c, 0, sign * s], [0, 1, 0], [-sign * s, 0, c]]))  # about Y_W
    poses = [home]
    for R_tilt in tilts:
        R = R_tilt @ R_home
        angles = angles_from_matrix(R)
        for offset in offsets:
            poses.append(np.r_[angles, tool_home + offset - R @ geometry.probe_ball])
    poses = np.array(poses)
    keep = within_stroke(geometry, inverse_kinematics(geometry, poses), margin)
    keep[0] = True
    return poses[keep]
