"""The ballbar: circular tests as ISO 230-4 evaluates them, for virtual and real traces alike.

A telescoping bar joins a ball fixed to the table (the centre) and a ball at the
tool point; the machine moves the tool point on a circle about the centre and the
bar records its length change. A trace is the radial deviation (bar length −
nominal radius) against the angle on the circle. This module commands the circle
(:func:`circle_poses`), reads and writes traces (:class:`BallbarTrace`, a
documented CSV), evaluates them (:func:`evaluate_trace`) and predicts the trace a
machine model would give when another model commands it (:func:`predicted_trace`).

Planes and angles: ``xy`` runs from +X_W toward +Y_W, ``yz`` from +Y_W toward
+Z_W, ``zx`` from +Z_W toward +X_W; θ = 0 on the first axis. ``ccw`` is θ
increasing, ``cw`` decreasing. The platform stays at one orientation along a circle: home's, or
a tilt (:func:`circle_poses`' ``orientation``; ISO 230-4 allows any plane and position).

Evaluation (ISO 230-4): the least-squares circle (centre and radius, fitted to
the deviations linearised about the nominal circle, exact to (offset²/R)); the
circular deviation G is the radial span of the trace about that centre. Its
diagnostics, from the second harmonic of the centred trace, d(θ) ≈ r + c₂·cos 2θ
+ s₂·sin 2θ: the axes' scale mismatch ε_a − ε_b = 2c₂/R (positive: the first
axis long), their squareness α = 2s₂/R (positive: the axes include less than
90°, the second leaning toward the first). What no harmonic up to the second
explains — reversal spikes, periodic errors — is the ``local`` deviation.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import os
from pathlib import Path

import numpy as np

from calib.errors import HexcalError
from calib.files import write_text_atomic
from calib.machine.geometry import Geometry
from calib.machine.kinematics import forward_kinematics, inverse_kinematics, point_positions

#: Plane name → (first axis, second axis) of {W}.
PLANES = {"xy": (0, 1), "yz": (1, 2), "zx": (2, 0)}
DIRECTIONS = ("ccw", "cw")
#: ISO 230-4's default test: radius, feed (mm/min) and points per circle of a virtual run.
DEFAULT_RADIUS, DEFAULT_FEED, DEFAULT_POINTS = 100.0, 1000.0, 360
#: The header keys of a trace file, in order (``# key: value`` lines before the columns).
HEADER_KEYS = ("plane", "radius_mm", "centre_mm", "direction", "feed_mm_per_min", "model")
#: The bar's measuring range (± mm about its length), a header key of its own: files written before it read
#: with :data:`DEFAULT_RANGE`.
RANGE_KEY = "range_mm"
#: A telescoping ballbar's usual measuring range, ± mm.
DEFAULT_RANGE = 1.0
COLUMNS = ("angle_deg", "deviation_um")
#: How a trace file writes a reading the bar could not take (beyond its measuring range).
OVER_RANGE = "over-range"
#: Radii (mm) a trace may have: ISO 230-4's bars are usually 50–600 mm long, with extensions longer; below
#: this range a trace is not a ballbar's in mm (the lower bound is above the usual bars in inches, 2–24 in, so
#: that such a trace shows; an inch radius of 25–39 would pass as mm).
RADIUS_RANGE = (25.0, 1000.0)
#: A deviation beyond the bar's range is no reading (the bar reads over range there); beyond this many times
#: the range it is a unit or scale error (1000× too large: nm written as µm), and the refusal says so.
SCALE_ERROR_FACTOR = 2.0


def check_radius(radius: float) -> None:
    """A ballbar's radius in mm (:data:`RADIUS_RANGE`); a radius in inches is named as such."""
    if not (math.isfinite(radius) and radius > 0.0):
        raise HexcalError(f"radius_mm {radius!r}: expected a positive length in mm")
    low, high = RADIUS_RANGE
    if low <= radius <= high:
        return
    message = (
        f"radius_mm {radius:g}: a ballbar's radius is {low:g}–{high:g} mm (ISO 230-4's bars are usually 50–600 mm long)"
    )
    if low <= radius * 25.4 <= high:
        message += (
            f"; {radius:g} × 25.4 = {radius * 25.4:.4g} mm: the trace looks written in inches — give radius_mm "
            "and centre_mm in mm and the deviations in µm"
        )
    raise HexcalError(message)


def check_plane(plane: str) -> tuple[int, int]:
    if plane not in PLANES:
        raise HexcalError(f"plane: expected one of {', '.join(PLANES)}, got {plane!r}")
    return PLANES[plane]


@dataclasses.dataclass(frozen=True)
class BallbarTrace:
    """One circle of a ballbar test.

    Attributes
    ----------
    plane : {"xy", "yz", "zx"}
    radius : float, mm
        Nominal radius (the bar's calibrated length).
    centre : (3,) ndarray, mm, in {W}
        The circle's commanded centre.
    direction : {"ccw", "cw"}
    feed : float, mm/min
    model : str
        The machine model the controller commanded the circle with (a name or a machine file).
    angles : (n,) ndarray, rad
        θ of each reading, in the order recorded.
    deviations : (n,) ndarray, mm
        Bar length − nominal radius; NaN where the bar was over its range.
    measuring_range : float, mm
        The bar's range, ± about the nominal radius (``inf``: an ideal bar's, as :func:`predicted_trace`'s).
    """

    plane: str
    radius: float
    centre: np.ndarray
    direction: str
    feed: float
    model: str
    angles: np.ndarray
    deviations: np.ndarray
    measuring_range: float = DEFAULT_RANGE

    def __post_init__(self) -> None:
        check_plane(self.plane)
        if self.direction not in DIRECTIONS:
            raise HexcalError(f"direction: expected ccw or cw, got {self.direction!r}")
        check_radius(self.radius)
        if not self.measuring_range > 0.0:  # inf is an ideal bar's
            raise HexcalError(f"{RANGE_KEY} {self.measuring_range!r}: expected the bar's positive range, ± mm")
        centre = np.asarray(self.centre, dtype=float)
        if centre.shape != (3,) or not np.all(np.isfinite(centre)):
            raise HexcalError(f"centre: expected 3 finite coordinates in mm, got {self.centre!r}")
        angles, deviations = np.asarray(self.angles, dtype=float), np.asarray(self.deviations, dtype=float)
        if angles.ndim != 1 or angles.shape != deviations.shape or len(angles) < 8:
            raise HexcalError(f"trace: expected ≥ 8 (angle, deviation) pairs, got {len(angles)}")
        if not np.all(np.isfinite(angles)):
            raise HexcalError("trace: every angle must be a finite number")
        for name, value in (("centre", centre), ("angles", angles), ("deviations", deviations)):
            object.__setattr__(self, name, value)

    @property
    def over_range(self) -> np.ndarray:
        """(n,) bool: readings the bar could not take (beyond its measuring range)."""
        return ~np.isfinite(self.deviations)

    def to_csv(self) -> str:
        """The documented trace file: ``# key: value`` header lines, then ``angle_deg,deviation_um`` rows."""
        out = io.StringIO()
        values = {
            "plane": self.plane,
            "radius_mm": f"{self.radius:.6g}",
            "centre_mm": " ".join(f"{v:.6f}" for v in self.centre),
            "direction": self.direction,
            "feed_mm_per_min": f"{self.feed:.6g}",
            "model": self.model,
            RANGE_KEY: f"{self.measuring_range:.6g}",
        }
        out.writelines(f"# {key}: {values[key]}\n" for key in (*HEADER_KEYS, RANGE_KEY))
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(COLUMNS)
        for angle, deviation in zip(np.degrees(self.angles), self.deviations * 1e3, strict=True):
            writer.writerow([f"{angle:.6f}", OVER_RANGE if not math.isfinite(deviation) else f"{deviation:.4f}"])
        return out.getvalue()

    def save(self, path: str | os.PathLike[str]) -> Path:
        return write_text_atomic(Path(path), self.to_csv())


def read_trace(path: str | os.PathLike[str]) -> BallbarTrace:
    """Read a trace file (:meth:`BallbarTrace.to_csv`); every problem is a :class:`HexcalError` naming the file.

    A trace that cannot be a ballbar's in mm and µm is refused by line: a radius outside
    :data:`RADIUS_RANGE` (in inches, said so), a deviation beyond the bar's range (``range_mm``,
    default :data:`DEFAULT_RANGE`) — a bar reads ``over-range`` there, and far beyond it the column
    is scaled — and a cell that is no number (blank, NaN), which is no over-range reading either.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise HexcalError(f"{path}: cannot read the ballbar trace ({error.strerror})") from None
    header, where, rows = {}, {}, []  # header key → value, → its line; (line, cells) of each row
    for number, line in enumerate(text.splitlines(), start=1):
        if line.startswith("#"):
            key, colon, value = line[1:].partition(":")
            if not colon:
                raise HexcalError(f"{path}:{number}: expected a header line '# key: value', got {line!r}")
            header[key.strip()], where[key.strip()] = value.strip(), number
        elif line.strip():
            rows.append((number, [cell.strip() for cell in line.split(",")]))
    missing = [key for key in HEADER_KEYS if key not in header]
    if missing:
        raise HexcalError(
            f"{path}: the header lacks {', '.join(missing)} (expected '# key: value' lines for "
            f"{', '.join(HEADER_KEYS)})"
        )
    if not rows or tuple(rows[0][1]) != COLUMNS:
        raise HexcalError(f"{path}: expected the column line {','.join(COLUMNS)} after the header")

    def number_of(key: str, unit: str) -> float:
        try:
            value = float(header[key])
        except ValueError:
            value = math.nan
        if math.isnan(value):
            raise HexcalError(f"{path}:{where[key]}: {key} {header[key]!r}: expected a number ({unit})")
        return value

    radius, feed = number_of("radius_mm", "mm"), number_of("feed_mm_per_min", "mm/min")
    try:
        check_radius(radius)
    except HexcalError as error:
        raise HexcalError(f"{path}:{where['radius_mm']}: {error}") from None
    try:
        centre = np.array([float(v) for v in header["centre_mm"].split()])
    except ValueError:
        raise HexcalError(f"{path}:{where['centre_mm']}: centre_mm: expected 3 numbers (mm)") from None
    bar_range, stated = DEFAULT_RANGE, RANGE_KEY in header
    if stated:
        bar_range = number_of(RANGE_KEY, "± mm, the bar's measuring range")
        if not bar_range > 0.0:
            raise HexcalError(f"{path}:{where[RANGE_KEY]}: {RANGE_KEY} {bar_range:g}: expected the bar's range, > 0 mm")
    angles, deviations = [], []
    for number, row in rows[1:]:
        if len(row) != 2:
            raise HexcalError(
                f"{path}:{number}: expected angle_deg,deviation_um (numbers, or '{OVER_RANGE}'), got {','.join(row)!r}"
            )
        angles.append(math.radians(_finite_cell(path, number, "angle_deg", row[0], "degrees")))
        if row[1] == OVER_RANGE:
            deviations.append(math.nan)
            continue
        deviation = _finite_cell(
            path, number, "deviation_um", row[1], f"µm, or '{OVER_RANGE}' where the bar could not read"
        )
        if abs(deviation) * 1e-3 > bar_range:
            raise HexcalError(f"{path}:{number}: " + _beyond_range(row[1], abs(deviation) * 1e-3, bar_range, stated))
        deviations.append(deviation * 1e-3)
    angles, deviations = np.array(angles), np.array(deviations)
    try:
        return BallbarTrace(
            header["plane"], radius, centre, header["direction"], feed, header["model"], angles, deviations, bar_range
        )
    except HexcalError as error:
        raise HexcalError(f"{path}: {error}") from None


def _finite_cell(path: Path, number: int, column: str, cell: str, expected: str) -> float:
    """A cell's finite number; a blank, NaN or infinite one is malformed (over range is written as such)."""
    try:
        value = float(cell)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise HexcalError(f"{path}:{number}: {column} {cell!r}: expected a finite number of {expected}")
    return value


def _beyond_range(cell: str, deviation: float, bar_range: float, stated: bool) -> str:
    """Why a reading ``deviation`` mm beyond the bar's ± ``bar_range`` mm cannot be one."""
    source = f"header {RANGE_KEY}" if stated else f"the default: the trace has no '# {RANGE_KEY}:' line"
    if deviation > SCALE_ERROR_FACTOR * bar_range:
        return (
            f"deviation_um {cell} is {deviation / bar_range:.3g}× the bar's ±{bar_range:g} mm measuring range "
            f"({source}): no bar reads that — a unit or scale error (the column is in µm; "
            f"÷ 1000 it would be {deviation:.4g} µm: nm written as µm?)"
        )
    return (
        f"deviation_um {cell} is beyond the bar's ±{bar_range:g} mm measuring range ({source}): a bar reads "
        f"'{OVER_RANGE}' there, not a number; if the bar's range is larger, state it with '# {RANGE_KEY}: R'"
    )


@dataclasses.dataclass(frozen=True)
class CircularTest:
    """The evaluation of one trace (µm, ppm, µrad as the names say).

    Attributes
    ----------
    circular_deviation_um : float
        G: the radial span of the trace about its least-squares centre.
    radius_error_um : float
        Least-squares radius − nominal.
    centre_offset_um : (2,) tuple
        Least-squares centre − commanded, along the plane's two axes.
    scale_mismatch_ppm : float
        ε_first − ε_second from the trace's elliptic shape.
    squareness_urad : float
        α from its elliptic shape (positive: the axes include less than 90°).
    local_um : float
        Largest deviation left after the harmonics up to the second (reversal spikes, periodic errors).
    points, over_range : int
    """

    circular_deviation_um: float
    radius_error_um: float
    centre_offset_um: tuple[float, float]
    scale_mismatch_ppm: float
    squareness_urad: float
    local_um: float
    points: int
    over_range: int

    def to_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self)


def _harmonics(angles: np.ndarray, order: int) -> np.ndarray:
    columns = [np.ones_like(angles)]
    for k in range(1, order + 1):
        columns += [np.cos(k * angles), np.sin(k * angles)]
    return np.column_stack(columns)


def evaluate_trace(trace: BallbarTrace) -> CircularTest | None:
    """ISO 230-4's evaluation of ``trace`` (module docstring); ``None`` if the bar was over range anywhere."""
    if trace.over_range.any():
        return None
    theta, d = trace.angles, trace.deviations
    basis = _harmonics(theta, 1)
    (radius_error, a, b), *_ = np.linalg.lstsq(basis, d, rcond=None)
    centred = d - basis[:, 1:] @ np.array([a, b])
    second = _harmonics(theta, 2)
    coefficients, *_ = np.linalg.lstsq(second, d, rcond=None)
    local = d - second @ coefficients
    c2, s2 = coefficients[3], coefficients[4]
    return CircularTest(
        circular_deviation_um=float(np.ptp(centred) * 1e3),
        radius_error_um=float(radius_error * 1e3),
        centre_offset_um=(float(a * 1e3), float(b * 1e3)),
        scale_mismatch_ppm=float(2.0 * c2 / trace.radius * 1e6),
        squareness_urad=float(2.0 * s2 / trace.radius * 1e6),
        local_um=float(np.abs(local).max() * 1e3),
        points=len(theta),
        over_range=0,
    )


def circle_angles(direction: str, points: int = DEFAULT_POINTS) -> np.ndarray:
    """θ (points + 1,) rad of one full circle from θ = 0, in the direction of travel."""
    if direction not in DIRECTIONS:
        raise HexcalError(f"direction: expected ccw or cw, got {direction!r}")
    if int(points) != points or points < 8:
        raise HexcalError(f"points: expected an integer ≥ 8, got {points!r}")
    sweep = np.linspace(0.0, 2.0 * np.pi, int(points) + 1)
    return sweep if direction == "ccw" else -sweep


def circle_poses(
    model: Geometry,
    plane: str,
    radius: float,
    angles: np.ndarray,
    centre: np.ndarray | None = None,
    orientation: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Poses (n, 6) whose tool point (the probe ball) runs the circle, and the centre used (3,) mm.

    ``centre`` defaults to the tool point at the model's home pose; ``orientation`` (3,) rad, the
    platform's (a pose's first three coordinates) held along the whole circle, to home's (level).
    """
    first, second = check_plane(plane)
    home = np.asarray(model.home_pose, dtype=float)
    tool_home = point_positions(home[None], model.probe_ball)[0]
    centre = tool_home if centre is None else np.asarray(centre, dtype=float)
    points = np.tile(centre, (len(angles), 1))
    points[:, first] += radius * np.cos(angles)
    points[:, second] += radius * np.sin(angles)
    if orientation is None:
        poses = np.tile(home, (len(angles), 1))
        poses[:, 3:] += points - tool_home
        return poses, centre
    orientation = np.asarray(orientation, dtype=float)
    if orientation.shape != (3,) or not np.all(np.isfinite(orientation)):
        raise HexcalError(f"orientation: expected 3 finite angles in rad, got {orientation!r}")
    held = point_positions(np.r_[orientation, 0.0, 0.0, 0.0][None], model.probe_ball)[0]  # R · probe ball
    poses = np.column_stack([np.tile(orientation, (len(angles), 1)), points - held])
    return poses, centre


#: The plane's G-code select and the arc words of its two axes (LinuxCNC: G2/G3 by the right hand about the
#: plane's normal, +Z for G17, +Y for G18 (Z→X), +X for G19 (Y→Z): ccw, θ increasing, is G3 in each).
GCODE_PLANES = {"xy": ("G17", "IJ"), "zx": ("G18", "KI"), "yz": ("G19", "JK")}


def circle_gcode(
    model: Geometry,
    plane: str,
    centre: np.ndarray,
    radius: float,
    direction: str,
    orientation: np.ndarray | None,
    feed: float,
    comments: tuple[str, ...] | list[str] = (),
) -> str:
    """LinuxCNC G-code (mm) of a circle commanded with ``model``: to its centre (where the centre ball is set),
    to its start (θ = 0) with the platform's orientation as genhexkins' A B C (degrees), the full circle at
    ``feed`` mm/min. The controlled point is the probe ball (the machine exported with ``--controlled-point
    probe``): X Y Z are the probe ball's in the table frame {W}."""
    from calib.machine.linuxcnc import controlled_at_probe, linuxcnc_pose

    select, words = GCODE_PLANES[plane]
    angles = circle_angles(direction, 8)[:1]
    (start,), centre = circle_poses(model, plane, radius, angles, centre, orientation)
    (at_centre,), _ = circle_poses(model, plane, 0.0, angles, centre, orientation)
    at_centre, at_start = linuxcnc_pose(controlled_at_probe(model), np.vstack([at_centre, start]))
    offset = dict(zip("IJK", at_centre[:3] - at_start[:3], strict=True))  # the arc's centre from its start

    def words_of(values: np.ndarray, letters: str) -> str:
        return " ".join(f"{letter}{value:.4f}" for letter, value in zip(letters, values, strict=True))

    header = [
        *comments,
        f"plane {plane}, radius {radius:g} mm, {direction}",
        "the controlled point is the probe ball: export the machine with",
        "hexcal export linuxcnc --controlled-point probe (X Y Z: the probe ball in the table frame)",
        f"trace header: plane {plane}, radius_mm {radius:g}, centre_mm {' '.join(f'{v:.6f}' for v in centre)}, "
        f"direction {direction}",
    ]
    arc = "G3" if direction == "ccw" else "G2"
    lines = [f"({line.replace('(', '[').replace(')', ']')})" for line in header]  # G-code comments do not nest
    return "\n".join(
        [
            *lines,
            f"G21 G90 {select}",
            f"G0 {words_of(at_centre, 'XYZABC')} (the circle's centre)",
            "M0 (set the centre ball where the tool point is, then remove the setting tool)",
            f"G0 {words_of(at_start, 'XYZABC')} (the start point, theta 0)",
            "M0 (mount the bar, start its capture)",
            f"{arc} {words_of(at_start[:3], 'XYZ')} {' '.join(f'{w}{offset[w]:.4f}' for w in words)} F{feed:g}",
            "M2",
            "",
        ]
    )


def radial_deviations(tool_points: np.ndarray, centre_ball: np.ndarray, radius: float) -> np.ndarray:
    """What an ideal bar reads (n,), mm: |tool point − centre ball| − nominal radius."""
    return np.linalg.norm(np.asarray(tool_points) - np.asarray(centre_ball), axis=1) - radius


def predicted_trace(
    commanded: Geometry,
    actual: Geometry,
    plane: str,
    direction: str,
    radius: float = DEFAULT_RADIUS,
    centre: np.ndarray | None = None,
    angles: np.ndarray | None = None,
    feed: float = DEFAULT_FEED,
) -> BallbarTrace:
    """The trace an ideal bar would record if ``actual`` were the machine and ``commanded`` drove it.

    The centre ball sits where the machine puts the tool point when commanded to
    the centre (the usual set-up: the centre cup located with the machine).
    """
    angles = circle_angles(direction) if angles is None else np.asarray(angles, dtype=float)
    poses, centre = circle_poses(commanded, plane, radius, angles, centre)
    centre_pose, _ = circle_poses(commanded, plane, 0.0, np.zeros(1), centre)
    legs = inverse_kinematics(commanded, np.vstack([centre_pose, poses]))
    reached = forward_kinematics(actual, legs, check_stroke=False).poses
    tools = point_positions(reached, actual.probe_ball)
    deviations = radial_deviations(tools[1:], tools[0], radius)
    return BallbarTrace(plane, radius, centre, direction, feed, commanded.name, angles, deviations, math.inf)
