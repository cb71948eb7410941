"""Constraint references of any orientation, the mountings that touch them, and set-ups (conventions §19).

The paper's constraint operator, generalised: a *reference* is a plane with a
unit normal n in {W} (the plate, the faces of a granite square, an overhead
plate); a *mounting* is an indicator whose contact ball b sits fixed in {P}
with its plunger along a direction a in {P} (the vertical probe, a side
stylus). A configuration holds the reference's position under the contact:

    h = n · (p + R·(b + (r − r_ref)·a)) = η_level

one held value η per reference and level (a plate height, a face position).
Each mounting's ball is its own unknowns — the probe's is the machine file's
probe ball (PEx, PEy, PEz), any other mounting's ``{name}.x``, ``.y``, ``.z``. The
faces of a square placed by hand share its unknown turn about Z_W
(``{square}.turn``, rad); the square's own squareness enters as a prior of its
certified size (``{square}.squareness``, rad: the second face's normal leans
toward the first by it). The machine's turn about the table normal then has a
reference (the square) but no frame to be measured in: the structural gauge
(ᵂB₁, B2y) stays, and the square's turn is estimated against it.

This module is the numerical layer for any such set-up: the exact Jacobian of
the held quantities (:func:`reference_jacobian`), candidate configurations that
touch a reference (:func:`touching_poses`), and the observability and predicted
accuracy of a set-up under the error model (:func:`assess_setup`).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from calib import defaults
from calib.errors import HexcalError
from calib.estimation.accuracy import LEAD_SCALES, MeasurementBias, PredictedAccuracy, fitted_shift, predict_accuracy
from calib.estimation.adequacy import chi2_survival, error_columns
from calib.estimation.equations import KinematicsError, point_jacobian, pose_parameter_jacobian
from calib.estimation.observability import RANK_TOLERANCE, NullDirection, numerical_rank
from calib.machine.geometry import Geometry
from calib.machine.kinematics import inverse_kinematics, within_stroke
from calib.machine.rotation import rotation_matrix
from calib.machine.workspace import Workspace
from calib.setup.budget import TABLE_PV_SIGMAS, ErrorBudget, surface_covariance

PROBE = "probe"
_Z = np.array([0.0, 0.0, 1.0])


def _unit(vector, what: str) -> np.ndarray:
    try:
        vector = np.asarray(vector, dtype=float)
    except (TypeError, ValueError):
        raise HexcalError(f"{what}: expected a non-zero direction of 3 finite numbers, got {vector!r}") from None
    norm = float(np.linalg.norm(vector)) if vector.shape == (3,) else 0.0
    if not (math.isfinite(norm) and norm > 0.0):
        raise HexcalError(f"{what}: expected a non-zero direction of 3 finite numbers, got {vector.tolist()}")
    return vector / norm


def _number(value, what: str) -> float:
    """``value`` as a finite float, or a :class:`HexcalError` naming ``what`` (a file's string is no number)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise HexcalError(f"{what}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise HexcalError(f"{what}: expected a finite number, got {value!r}")
    return float(value)


def _flag(value, what: str) -> bool:
    if not isinstance(value, bool):
        raise HexcalError(f"{what}: expected true or false, got {value!r}")
    return value


@dataclasses.dataclass(frozen=True)
class Certificate:
    """A reference's calibration certificate: its surveyed map over a grid of its plane.

    Parameters
    ----------
    x, y : (nx,), (ny,) ndarray, mm
        Grid coordinates along the reference's plane axes (:meth:`Reference.plane_axes`), about ``origin``.
    deviations : (nx, ny) ndarray, mm
        The surface's deviation along the normal at each node (positive: standing out).
    uncertainty : float, mm
        1σ of each surveyed value: what is left of the map once it is subtracted.
    origin : (2,) ndarray, mm
        Where the grid's (0, 0) lies in the plane coordinates of {W}.

    The file (``certificate = "FILE.csv"`` in a set-up): ``# uncertainty_um: U`` and
    ``# origin_mm: X Y`` header lines, then ``x_mm,y_mm,deviation_um`` rows covering the grid.
    """

    x: np.ndarray
    y: np.ndarray
    deviations: np.ndarray
    uncertainty: float
    origin: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))

    def __post_init__(self) -> None:
        x, y = np.asarray(self.x, dtype=float), np.asarray(self.y, dtype=float)
        deviations = np.asarray(self.deviations, dtype=float)
        if x.ndim != 1 or y.ndim != 1 or len(x) < 2 or len(y) < 2 or deviations.shape != (len(x), len(y)):
            raise HexcalError(f"certificate: expected a grid of ≥ 2 × 2 nodes, got {deviations.shape}")
        if not (np.all(np.diff(x) > 0) and np.all(np.diff(y) > 0) and np.all(np.isfinite(deviations))):
            raise HexcalError("certificate: grid coordinates must increase and every deviation be a number")
        if not self.uncertainty >= 0.0:
            raise HexcalError(f"certificate: uncertainty must be ≥ 0 mm, got {self.uncertainty!r}")
        for name, value in (("x", x), ("y", y), ("deviations", deviations)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "origin", np.asarray(self.origin, dtype=float).reshape(2))

    @property
    def spacing(self) -> float:
        return float(max(np.diff(self.x).max(), np.diff(self.y).max()))

    def at(self, local: np.ndarray) -> np.ndarray:
        """The map (n,) mm at plane coordinates (n, 2) of {W} (bilinear; the edge's value beyond it)."""
        import scipy.interpolate

        local = np.atleast_2d(np.asarray(local, dtype=float)) - self.origin
        points = np.column_stack(
            [np.clip(local[:, 0], self.x[0], self.x[-1]), np.clip(local[:, 1], self.y[0], self.y[-1])]
        )
        return scipy.interpolate.RegularGridInterpolator((self.x, self.y), self.deviations)(points)

    def to_csv(self) -> str:
        lines = [
            f"# uncertainty_um: {self.uncertainty * 1e3:.6g}",
            f"# origin_mm: {self.origin[0]:.6f} {self.origin[1]:.6f}",
        ]
        lines.append("x_mm,y_mm,deviation_um")
        lines += [
            f"{x:.6g},{y:.6g},{d * 1e3:.6f}"
            for i, x in enumerate(self.x)
            for j, (y, d) in enumerate(zip(self.y, self.deviations[i], strict=True))
        ]
        return "\n".join(lines) + "\n"

    @classmethod
    def read(cls, path: str | Path) -> Certificate:
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as error:
            raise HexcalError(f"{path}: cannot read the certificate ({error.strerror})") from None
        header, rows = {}, []
        for line in text.splitlines():
            if line.startswith("#"):
                key, _, value = line[1:].partition(":")
                header[key.strip()] = value.strip()
            elif line.strip() and not line.startswith("x_mm"):
                rows.append(line.split(","))
        try:
            values = np.array(rows, dtype=float)
            uncertainty = float(header["uncertainty_um"]) * 1e-3
            origin = np.array(header.get("origin_mm", "0 0").split(), dtype=float)
            xs, ys = np.unique(values[:, 0]), np.unique(values[:, 1])
            grid = np.full((len(xs), len(ys)), np.nan)
            grid[np.searchsorted(xs, values[:, 0]), np.searchsorted(ys, values[:, 1])] = values[:, 2] * 1e-3
            return cls(xs, ys, grid, uncertainty, origin)
        except (KeyError, ValueError, IndexError) as error:
            raise HexcalError(
                f"{path}: expected '# uncertainty_um: U' and x_mm,y_mm,deviation_um rows over a full grid ({error})"
            ) from None
        except HexcalError as error:
            raise HexcalError(f"{path}: {error}") from None


@dataclasses.dataclass(frozen=True)
class Reference:
    """A reference plane.

    Parameters
    ----------
    name : str
    normal : (3,) array_like, in {W}
        Unit normal, pointing out of the material toward the contact ball.
    flatness : float, mm
        Peak to valley of its surface (its map enters the error model as a correlated field).
    side : float, mm
        Its smaller side (the field's correlation lengths; the contacts stay within ±side/2).
    square : str, optional
        The square whose face it is (faces of one square share its turn about Z_W).
    second_face : bool
        The square's second face: its normal leans toward the first by the squareness.
    certificate : Certificate, optional
        Its surveyed map: subtracted from the held quantities, and its uncertainty (not the
        flatness) is the field left in the error model.
    """

    name: str
    normal: np.ndarray
    flatness: float = defaults.default("flatness")
    side: float = dataclasses.field(default_factory=lambda: min(defaults.SENSING.table_size))
    square: str | None = None
    second_face: bool = False
    certificate: Certificate | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "normal", _unit(self.normal, f"reference {self.name!r} normal"))
        flatness = _number(self.flatness, f"reference {self.name!r} flatness")
        side = _number(self.side, f"reference {self.name!r} side")
        if not (flatness >= 0.0 and side > 0.0):
            raise HexcalError(f"reference {self.name!r}: expected flatness ≥ 0 and side > 0 mm")
        object.__setattr__(self, "second_face", _flag(self.second_face, f"reference {self.name!r} second_face"))

    def plane_axes(self) -> np.ndarray:
        """Two orthonormal directions (2, 3) in the plane: where on it a contact lies."""
        helper = _Z if abs(self.normal[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        first = np.cross(helper, self.normal)
        first /= np.linalg.norm(first)
        return np.array([first, np.cross(self.normal, first)])


@dataclasses.dataclass(frozen=True)
class Mounting:
    """An indicator mounted on the platform.

    Parameters
    ----------
    name : str
        ``"probe"`` is the machine file's probe ball (its PE parameters); any other
        mounting's ball is its own three unknowns.
    axis : (3,) array_like, in {P}
        The plunger's direction: the contact moves along it as the reading grows.
    ball : (3,) array_like, mm, in {P}, optional
        Nominal ball position of a mounting other than the probe.
    """

    name: str
    axis: np.ndarray
    ball: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "axis", _unit(self.axis, f"mounting {self.name!r} axis"))
        if (self.ball is None) != (self.name == PROBE):
            raise HexcalError(f"mounting {self.name!r}: the probe takes the machine's ball, any other gives its own")
        if self.ball is not None:
            try:
                ball = np.asarray(self.ball, dtype=float)
            except (TypeError, ValueError):
                ball = np.full(1, np.nan)
            if ball.shape != (3,) or not np.all(np.isfinite(ball)):
                raise HexcalError(f"mounting {self.name!r} ball: expected 3 finite numbers (mm in {{P}})")
            object.__setattr__(self, "ball", ball)

    @property
    def parameters(self) -> tuple[str, ...]:
        return () if self.name == PROBE else tuple(f"{self.name}.{axis}" for axis in "xyz")

    def ball_in(self, geometry: Geometry) -> np.ndarray:
        return geometry.probe_ball if self.name == PROBE else self.ball


@dataclasses.dataclass(frozen=True)
class Touch:
    """A block of configurations: ``mounting`` touching ``reference`` at each of ``levels``.

    ``levels`` are mm along the reference's normal from where the mounting touches it
    at the machine's home pose (a plate's heights; a face: 0).
    """

    reference: str
    mounting: str
    levels: tuple[float, ...] = (0.0,)
    per_level: int = 60

    def __post_init__(self) -> None:
        what = f"touch of {self.reference!r} by {self.mounting!r}"
        levels = self.levels if isinstance(self.levels, list | tuple) else [self.levels]
        object.__setattr__(self, "levels", tuple(_number(level, f"{what}: levels") for level in levels))
        if isinstance(self.per_level, bool) or not isinstance(self.per_level, int | np.integer):
            raise HexcalError(f"{what}: per_level: expected a whole number ≥ 1, got {self.per_level!r}")


@dataclasses.dataclass(frozen=True)
class Square:
    """A granite square placed by hand: its certified squareness (mm over ``length``)."""

    name: str
    squareness: float = 2e-3
    length: float = 300.0

    def __post_init__(self) -> None:
        for field in ("squareness", "length"):
            if not _number(getattr(self, field), f"square {self.name!r} {field}") > 0.0:
                raise HexcalError(f"square {self.name!r} {field}: expected > 0 mm, got {getattr(self, field)!r}")

    @property
    def squareness_rad(self) -> float:
        return self.squareness / self.length


@dataclasses.dataclass(frozen=True)
class LengthStandard:
    """A known separation of two levels of one reference (gauge blocks under the plate, a step on a square).

    Parameters
    ----------
    reference : str
    lower, upper : float, mm
        The two levels (as a touch gives them).
    uncertainty : float, mm
        1σ of the separation as set up (the blocks' grade and their seating).
    """

    reference: str
    lower: float
    upper: float
    uncertainty: float = 1e-3

    def __post_init__(self) -> None:
        for field in ("lower", "upper", "uncertainty"):
            value = _number(getattr(self, field), f"length standard on {self.reference!r} {field}")
            object.__setattr__(self, field, value)

    @property
    def separation(self) -> float:
        return self.upper - self.lower

    def held_names(self) -> tuple[str, str]:
        return f"{self.reference}@{self.lower:g}", f"{self.reference}@{self.upper:g}"


#: Why a mounting's ball must lie within the platform's joint radius plus its longest leg of its centre.
REACH_RULE = "no tool reaches farther from the platform than the legs that carry it"
#: A reference faces the platform when its normal is within 60° of Z_P at home (|n · Z_P| ≥ cos 60°).
FACING_PLATFORM = 0.5


@dataclasses.dataclass(frozen=True)
class ReferenceSetup:
    """References, mountings, squares and the touches that make a calibration's data.

    ``standards`` are known separations of levels; ``lead_model`` adds each leg's lead
    scale (``lead1``..``lead6``) to the unknowns — determined only with a length standard,
    since a lead error common to all legs is an exact scale of the machine otherwise.
    """

    name: str
    description: str
    references: tuple[Reference, ...]
    mountings: tuple[Mounting, ...]
    touches: tuple[Touch, ...]
    squares: tuple[Square, ...] = ()
    standards: tuple[LengthStandard, ...] = ()
    lead_model: bool = False

    def __post_init__(self) -> None:
        for kind, items in (("reference", self.references), ("mounting", self.mountings)):
            names = [item.name for item in items]
            if len(set(names)) != len(names):
                raise HexcalError(f"set-up {self.name!r}: {kind} names repeat: {names}")
        squares = {square.name for square in self.squares}
        for reference in self.references:
            if reference.square is not None and reference.square not in squares:
                raise HexcalError(f"set-up {self.name!r}: reference {reference.name!r} names no square of the set-up")
        held = {f"{t.reference}@{level:g}" for t in self.touches for level in t.levels}
        for standard in self.standards:
            if not set(standard.held_names()) <= held or not standard.uncertainty > 0.0:
                raise HexcalError(
                    f"set-up {self.name!r}: length standard {standard}: both levels must be touched, uncertainty > 0"
                )
        for touch in self.touches:
            self.reference(touch.reference)
            self.mounting(touch.mounting)
            if int(touch.per_level) != touch.per_level or touch.per_level < 1 or not touch.levels:
                raise HexcalError(f"set-up {self.name!r}: touch {touch}: expected levels and per_level ≥ 1")

    def check_on(self, geometry: Geometry) -> None:
        """Refuse a set-up whose balls cannot be on ``geometry``'s platform (conventions §19).

        Three rules, each from the machine itself:

        - a mounting's ball lies within the platform's joint radius plus its longest leg
          (:data:`REACH_RULE`) of the platform's centre (the joints' mean, in {P});
        - a ball touching a reference that faces the platform (its normal within 60° of Z_P at
          home) lies on the reference's side of the platform: n · (b − centre) < 0 with n in {P} at
          home, since n points from the reference's material toward the ball and the platform is
          beyond the ball (a plate under a hanging platform: the ball below; a plate above a
          standing one: the ball above);
        - a mounting's ball lies on the machine's tool side, the side of the platform along Z_P
          where the machine's probe ball is (hanging: below, −Z_P; standing: above), where the
          machine's probe is more than 1 mm off the joints' plane.

        Raises
        ------
        HexcalError
            Naming the mounting (and the reference), where its ball is and the bound it breaks.
        """
        joints = np.asarray(geometry.platform_joints, dtype=float)
        centre = joints.mean(axis=0)
        radius = float(np.linalg.norm(joints - centre, axis=1).max())
        leg = float(np.max(geometry.leg_offsets) + np.max(geometry.stroke))
        for mounting in self.mountings:
            if mounting.ball is None:
                continue
            distance = float(np.linalg.norm(mounting.ball - centre))
            if distance > radius + leg:
                raise HexcalError(
                    f"set-up {self.name!r}: mounting {mounting.name!r}: its ball {mounting.ball.tolist()} mm in "
                    f"{{P}} is {distance:.0f} mm from the platform's centre, farther than machine '{geometry.name}' "
                    f"can carry it (at most {radius + leg:.0f} mm: {REACH_RULE}: the platform's joint radius "
                    f"{radius:.0f} mm plus its longest leg {leg:.0f} mm); check the ball's units (mm) and frame "
                    "({P}: P1 at the origin, Z_P along the platform's axis)"
                )
        turn = rotation_matrix(np.asarray(geometry.home_pose, dtype=float)[:3])
        for touch in self.touches:
            reference, mounting = self.reference(touch.reference), self.mounting(touch.mounting)
            normal = turn.T @ reference.normal  # the reference's normal seen from the platform at home
            if abs(normal[2]) < FACING_PLATFORM:
                continue  # a face beside the platform: the tool side below says where its ball may be
            beyond = float(normal @ (mounting.ball_in(geometry) - centre))
            if beyond >= 0.0:
                ball = "the machine's probe ball" if mounting.name == PROBE else f"mounting {mounting.name!r}'s ball"
                raise HexcalError(
                    f"set-up {self.name!r}: {touch.mounting} on {touch.reference}: the reference's normal "
                    f"{reference.normal.round(6).tolist()} points from its material toward the ball, so the ball "
                    f"must lie between the platform and the reference, but {ball} is {beyond:.0f} mm on the other "
                    f"side of the platform's centre along it (at home, in {{P}}): the platform would be inside the "
                    "reference; check the normal's sign and the ball's Z_P"
                )
        height = float(geometry.probe_ball[2] - centre[2])
        if abs(height) < 1.0:
            return  # a probe in the joints' plane: the machine says nothing of its tool side
        side = "−Z_P, below" if height < 0.0 else "+Z_P, above"
        for mounting in self.mountings:
            if mounting.ball is None:
                continue
            along = float(mounting.ball[2] - centre[2])
            if along * height <= 0.0:
                raise HexcalError(
                    f"set-up {self.name!r}: mounting {mounting.name!r}: its ball is {along:+.0f} mm along Z_P from "
                    f"the platform's joints, but the tool side of machine '{geometry.name}' is "
                    f"{side} the platform (its probe ball at {height:+.0f} mm): a ball on the other side of the "
                    "platform cannot reach a reference; check the sign of the ball's z"
                )

    def reference(self, name: str) -> Reference:
        for reference in self.references:
            if reference.name == name:
                return reference
        raise HexcalError(f"set-up {self.name!r}: no reference {name!r} (has {[r.name for r in self.references]})")

    def mounting(self, name: str) -> Mounting:
        for mounting in self.mountings:
            if mounting.name == name:
                return mounting
        raise HexcalError(f"set-up {self.name!r}: no mounting {name!r} (has {[m.name for m in self.mountings]})")

    @classmethod
    def from_toml(cls, text: str, source: str = "setup.toml") -> ReferenceSetup:
        """A set-up file (conventions §19). Unknown or missing keys are errors naming the file, table and key."""
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as error:
            raise HexcalError(f"{source}: not a TOML file ({error})") from None
        unknown = sorted(set(data) - set(SETUP_FILE_KEYS))
        if unknown:
            raise HexcalError(
                f"{source}: unknown key(s) {', '.join(repr(k) for k in unknown)} at the top level; expected some of "
                f"{', '.join(SETUP_FILE_KEYS)}"
            )
        try:
            return cls(
                name=str(data.get("name", Path(source).stem)),
                description=str(data.get("description", "")),
                references=tuple(
                    Reference(**{**item, "certificate": Certificate.read(Path(source).parent / item["certificate"])})
                    if "certificate" in item
                    else Reference(**item)
                    for item in _file_tables(data, "reference")
                ),
                mountings=tuple(Mounting(**item) for item in _file_tables(data, "mounting")),
                touches=tuple(Touch(**item) for item in _file_tables(data, "touch")),
                squares=tuple(Square(**item) for item in _file_tables(data, "square")),
                standards=tuple(LengthStandard(**item) for item in _file_tables(data, "standard")),
                lead_model=_flag(data.get("lead_model", False), "lead_model"),
            )
        except HexcalError as error:
            raise HexcalError(f"{source}: {error}") from None

    @classmethod
    def load(cls, name_or_path: str) -> ReferenceSetup:
        """An embedded set-up by name (:data:`SETUPS`), or a set-up file."""
        from calib.files import resolve_name

        named = resolve_name(name_or_path, SETUPS, "set-up")
        if isinstance(named, str):
            return SETUPS[named]
        return cls.from_toml(named.read_text(), str(named))


#: A set-up file's top-level keys (conventions §19): its arrays of tables by their classes, then the plain keys.
SETUP_TABLES: dict[str, type] = {
    "reference": Reference,
    "mounting": Mounting,
    "touch": Touch,
    "square": Square,
    "standard": LengthStandard,
}
SETUP_FILE_KEYS = ("name", "description", *SETUP_TABLES, "lead_model")


def _file_tables(data: dict, table: str) -> list[dict]:
    """The ``[[table]]`` entries of a set-up file, each with only its class's keys and all it requires."""
    entries = data.get(table, [])
    if not isinstance(entries, list) or not all(isinstance(entry, dict) for entry in entries):
        raise HexcalError(f"'{table}' must be an array of tables, [[{table}]]")
    fields = dataclasses.fields(SETUP_TABLES[table])
    expected = [field.name for field in fields]
    required = [f.name for f in fields if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    for number, entry in enumerate(entries, start=1):
        label = f"[[{table}]] {entry['name']!r}" if isinstance(entry.get("name"), str) else f"[[{table}]] {number}"
        unknown = [key for key in entry if key not in expected]
        if unknown:
            raise HexcalError(
                f"{label}: unknown key(s) {', '.join(repr(k) for k in unknown)}; expected some of {', '.join(expected)}"
            )
        missing = [key for key in required if key not in entry]
        if missing:
            raise HexcalError(
                f"{label}: missing key(s) {', '.join(repr(k) for k in missing)} (required: {', '.join(required)})"
            )
    return entries


def _plate() -> ReferenceSetup:
    return ReferenceSetup(
        name="plate",
        description="the paper's: a granite plate (5 µm P-V) under the probe, 3 heights × 60",
        references=(Reference("plate", _Z),),
        mountings=(Mounting(PROBE, _Z),),
        touches=(Touch("plate", PROBE, (0.0, 100.0, -100.0), 60),),
    )


def _plate_and_square() -> ReferenceSetup:
    plate = _plate()
    # a granite cube square on the plate: faces ⊥X and ⊥Y, 300 mm, 2 µm P-V, squareness 2 µm / 300 mm;
    # a horizontal side stylus 150 mm off the spindle axis, re-mounted for each face
    return dataclasses.replace(
        plate,
        name="plate+square",
        description="the plate, and the two vertical faces of a granite square touched by a side stylus, 60 each",
        references=(
            *plate.references,
            Reference("square-x", (-1.0, 0.0, 0.0), flatness=2e-3, side=300.0, square="square"),
            Reference("square-y", (0.0, -1.0, 0.0), flatness=2e-3, side=300.0, square="square", second_face=True),
        ),
        mountings=(
            *plate.mountings,
            Mounting("stylus-x", (1.0, 0.0, 0.0), ball=(278.18, 53.49, -551.11)),
            Mounting("stylus-y", (0.0, 1.0, 0.0), ball=(128.18, 203.49, -551.11)),
        ),
        touches=(*plate.touches, Touch("square-x", "stylus-x", (0.0,), 60), Touch("square-y", "stylus-y", (0.0,), 60)),
        squares=(Square("square"),),
    )


#: 1σ of a 100 mm gauge-block stack as set up: ISO 3650 grade 0 (±0.30 µm limit deviation at 75–100 mm,
#: 0.17 µm as a uniform 1σ) and its seating under a plate or against a square (≈ 0.25 µm), in quadrature.
GAUGE_STACK_SD = 0.3e-3


def _plate_and_gauge_blocks() -> ReferenceSetup:
    plate = _plate()
    # the plate set at its heights on gauge-block stacks: the separations known to 0.3 µm fix the
    # machine's scale, and each leg's lead scale is an unknown
    return dataclasses.replace(
        plate,
        name="plate+gauge-blocks",
        description="the plate at 0, +100 and −100 mm set on gauge-block stacks (separations known to 0.3 µm), "
        "each leg's lead scale identified",
        standards=(
            LengthStandard("plate", 0.0, 100.0, GAUGE_STACK_SD),
            LengthStandard("plate", -100.0, 0.0, GAUGE_STACK_SD),
        ),
        lead_model=True,
    )


def _plate_square_and_gauge_blocks() -> ReferenceSetup:
    square, blocks = _plate_and_square(), _plate_and_gauge_blocks()
    # the plate on its stacks, and the square set against a stop (an angle plate clamped to the plate),
    # then moved 100 mm along each face's normal by a stack between the stop and the square: a length
    # standard in X and in Y, which a leg's lead needs (heights alone see it mostly through the geometry)
    faces = tuple(dataclasses.replace(touch, levels=(0.0, 100.0), per_level=40) for touch in square.touches[1:])
    return dataclasses.replace(
        square,
        name="plate+square+gauge-blocks",
        description="the plate on gauge-block stacks at 0, +100 and −100 mm, and the square's two faces, each at "
        "0 and moved 100 mm along its normal on a stack (separations known to 0.3 µm), each leg's lead identified",
        touches=(square.touches[0], *faces),
        standards=(
            *blocks.standards,
            *(LengthStandard(touch.reference, 0.0, 100.0, GAUGE_STACK_SD) for touch in faces),
        ),
        lead_model=True,
    )


#: Embedded set-ups by name.
SETUPS: dict[str, ReferenceSetup] = {
    setup.name: setup
    for setup in (_plate(), _plate_and_square(), _plate_and_gauge_blocks(), _plate_square_and_gauge_blocks())
}


# ---------------------------------------------------------------------- rows and the Jacobian
@dataclasses.dataclass(frozen=True)
class SetupRows:
    """Configurations of a set-up: which touch and level each row is, and its pose.

    Attributes
    ----------
    touch : (n,) ndarray of int
        Index into ``setup.touches``.
    level : (n,) ndarray of int
        Index into that touch's levels.
    poses : (n, 6) ndarray, rad and mm
    offsets : (n,) ndarray, mm, optional
        Each contact's offset along its plunger from the ball, r − r_ref (default 0).
    """

    touch: np.ndarray
    level: np.ndarray
    poses: np.ndarray
    offsets: np.ndarray | None = None


def unknown_names(setup: ReferenceSetup, parameters: Sequence[str]) -> tuple[str, ...]:
    """The columns of :func:`reference_jacobian`: parameters, mounting balls, squares, held values."""
    balls = [name for touch in setup.touches for name in setup.mounting(touch.mounting).parameters]
    squares = [f"{square.name}.{what}" for square in setup.squares for what in ("turn", "squareness")]
    held = [f"{t.reference}@{level:g}" for t in setup.touches for level in t.levels]
    lead = LEAD_SCALES if setup.lead_model else ()
    return (*parameters, *lead, *dict.fromkeys(balls), *squares, *dict.fromkeys(held))


def _contacts(geometry: Geometry, setup: ReferenceSetup, rows: SetupRows) -> tuple[np.ndarray, np.ndarray]:
    """Contact points in {P} (n, 3) (the balls, moved along the plunger by the offsets) and in {W} (n, 3)."""
    mountings = [setup.mounting(setup.touches[t].mounting) for t in rows.touch]
    balls = np.array([m.ball_in(geometry) for m in mountings])
    if rows.offsets is not None:
        balls = balls + np.asarray(rows.offsets, dtype=float)[:, None] * np.array([m.axis for m in mountings])
    R = rotation_matrix(rows.poses[:, :3])
    return balls, rows.poses[:, 3:] + np.einsum("nij,nj->ni", R, balls)


def reference_jacobian(
    geometry: Geometry, setup: ReferenceSetup, rows: SetupRows, parameters: Sequence[str] | None = None
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Exact ∂h/∂(unknowns) (n, u) of the held quantities, the encoder readings held, and the columns' names.

    At the set-up's references as given (:func:`with_unknowns` puts a fit's square
    turn and squareness into their normals); ``parameters`` are the machine's (any of the 39).
    """
    parameters = geometry.parameter_names if parameters is None else tuple(parameters)
    names = unknown_names(setup, parameters)
    column = {name: j for j, name in enumerate(names)}
    n = len(rows.poses)
    normals = np.array([setup.reference(setup.touches[t].reference).normal for t in rows.touch])
    balls, world = _contacts(geometry, setup, rows)
    dx = pose_parameter_jacobian(geometry, rows.poses, parameters)
    ball_jacobian = point_jacobian(rows.poses, dx, balls)  # one contact point per row
    R = rotation_matrix(rows.poses[:, :3])
    out = np.zeros((n, len(names)))
    out[:, : len(parameters)] = np.einsum("ni,nip->np", normals, ball_jacobian)
    for k, t in enumerate(rows.touch):
        touch = setup.touches[t]
        mounting, reference = setup.mounting(touch.mounting), setup.reference(touch.reference)
        across = normals[k] @ R[k]  # ∂h/∂b for a ball fixed in {P}
        if mounting.name == PROBE:
            for j, name in enumerate(parameters):
                if name.startswith("PE"):
                    out[k, j] += across["xyz".index(name[2])]
        else:
            for axis, name in enumerate(mounting.parameters):
                out[k, column[name]] = across[axis]
        if reference.square is not None:
            out[k, column[f"{reference.square}.turn"]] = np.cross(_Z, normals[k]) @ world[k]
            if reference.second_face:
                first = next(r for r in setup.references if r.square == reference.square and not r.second_face)
                out[k, column[f"{reference.square}.squareness"]] = first.normal @ world[k]
        out[k, column[f"{touch.reference}@{touch.levels[rows.level[k]]:g}"]] = -1.0
    if setup.lead_model:  # a leg's length error s·Δq moves h as its offset does, times its extension
        offsets = pose_parameter_jacobian(geometry, rows.poses, [f"q_off{leg}" for leg in range(1, 7)])
        legs = np.einsum("ni,nip->np", normals, point_jacobian(rows.poses, offsets, balls))
        extension = inverse_kinematics(geometry, rows.poses)
        out[:, [column[name] for name in LEAD_SCALES]] = legs * extension
    return out, names


def reference_values(geometry: Geometry, setup: ReferenceSetup, rows: SetupRows) -> np.ndarray:
    """The held quantities h (n,) mm at the rows' poses: n · contact, at the nominal references."""
    normals = np.array([setup.reference(setup.touches[t].reference).normal for t in rows.touch])
    return np.einsum("ni,ni->n", normals, _contacts(geometry, setup, rows)[1])


# ---------------------------------------------------------------------- configurations
def touching_poses(
    geometry: Geometry,
    setup: ReferenceSetup,
    touch_index: int,
    level_index: int,
    count: int,
    rng: np.random.Generator | int | None = None,
    tilt: float = 0.1,
    margin: float = 1.0,
) -> np.ndarray:
    """``count`` poses (count, 6) in the stroke whose mounting touches the reference at the level, within its side.

    Poses are drawn around home (turns within ±``tilt`` about every axis, the
    contact over the reference's ±side/2), then moved along the normal onto it.
    """
    rng = np.random.default_rng(rng)
    touch = setup.touches[touch_index]
    reference, mounting = setup.reference(touch.reference), setup.mounting(touch.mounting)
    ball = mounting.ball_in(geometry)
    home = np.asarray(geometry.home_pose, dtype=float)
    home_contact = home[3:] + rotation_matrix(home[:3]) @ ball
    target = reference.normal @ home_contact + touch.levels[level_index]
    axes = reference.plane_axes()
    found: list[np.ndarray] = []
    for _ in range(200):
        poses = np.tile(home, (4 * count, 1))
        poses[:, :3] += rng.uniform(-tilt, tilt, (4 * count, 3))
        spread = rng.uniform(-0.5, 0.5, (4 * count, 2)) * reference.side
        contacts = home_contact + spread @ axes
        R = rotation_matrix(poses[:, :3])
        poses[:, 3:] = contacts - np.einsum("nij,j->ni", R, ball)
        # onto the reference: move along its normal until n·contact is the level's
        poses[:, 3:] += (target - contacts @ reference.normal)[:, None] * reference.normal
        legs = inverse_kinematics(geometry, poses)
        inside = within_stroke(geometry, legs, margin)
        found += list(poses[inside])
        if len(found) >= count:
            return np.array(found[:count])
    raise HexcalError(
        f"set-up {setup.name!r}: {touch.mounting} cannot touch {touch.reference} at level "
        f"{touch.levels[level_index]:g} mm within the stroke: move the reference or the mounting"
    )


def setup_rows(geometry: Geometry, setup: ReferenceSetup, rng: np.random.Generator | int | None = 0) -> SetupRows:
    """Every touch's configurations, drawn (:func:`touching_poses`); a design would choose among candidates."""
    rng = np.random.default_rng(rng)
    touch, level, poses = [], [], []
    for t, block in enumerate(setup.touches):
        for lv in range(len(block.levels)):
            drawn = touching_poses(geometry, setup, t, lv, block.per_level, rng)
            touch += [t] * len(drawn)
            level += [lv] * len(drawn)
            poses.append(drawn)
    return SetupRows(np.array(touch), np.array(level), np.vstack(poses))


# ---------------------------------------------------------------------- assessment
@dataclasses.dataclass(frozen=True)
class SetupAssessment:
    """What a set-up's data can determine, under the error model.

    Attributes
    ----------
    setup : str
    equations, unknowns, rank : int
        Rows, columns (gauge removed) and the numerical rank of the whitened Jacobian.
    null_space : (u, d) ndarray
        Orthonormal basis of the undetermined directions (d = unknowns − rank).
    names : tuple of str
        The columns.
    accuracy : PredictedAccuracy or None
        The statement over the working volume (full rank only).
    covariance : (u, u) ndarray or None
        Of the unknowns (full rank only), in their units (mm, rad, lead scales).
    """

    setup: str
    equations: int
    unknowns: int
    rank: int
    null_space: np.ndarray
    names: tuple[str, ...]
    accuracy: PredictedAccuracy | None
    covariance: np.ndarray | None = None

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
) -> SetupAssessment:
    """Rank, null space and the predicted accuracy of a set-up's data (generalised least squares).

    The equations' covariance: each reading's independent part (indicator, encoder,
    backlash, periodic lead, through ∂h/∂q) and each reference's map as its own
    correlated field over its plane (flatness, side); the squares' squareness as a
    prior of its certified size. The accuracy is the statement of conventions §17.
    The default budget is the default sensing's with the backlash term out (the
    identification estimates each leg's lost motion where the data show both directions).
    """
    setup.check_on(geometry)
    budget = budget or ErrorBudget(lost_motion=0.0)  # lost motions estimated, as the identification does
    workspace = workspace or Workspace()
    gauge = structural_gauge_of(geometry) if gauge is None else tuple(gauge)
    parameters = tuple(name for name in geometry.parameter_names if name not in set(gauge))
    jacobian, names = reference_jacobian(geometry, setup, rows, parameters)
    legs = jacobian[:, [names.index(f"q_off{i}") for i in range(1, 7)]]
    _, world = _contacts(geometry, setup, rows)
    covariance = _equation_covariance(setup, rows, world, legs, budget)
    whitener = np.linalg.cholesky(covariance)
    whitened = np.linalg.solve(whitener, jacobian)
    whitened = np.vstack([whitened, _prior_rows(setup, names)[0]])
    rank, _ = numerical_rank(whitened)
    _, _, vt = np.linalg.svd(whitened, full_matrices=True)
    null = vt[rank:].T
    accuracy, full = None, None
    if rank == len(names):
        full = np.linalg.inv(whitened.T @ whitened)
        bias = _lead_bias(setup, names, parameters, whitened, whitener, legs, inverse_kinematics(geometry, rows.poses))
        accuracy = _statement(geometry, setup, names, parameters, full, budget, workspace, bias)
    return SetupAssessment(setup.name, len(rows.poses), len(names), rank, null, names, accuracy, full)


def _statement(
    geometry: Geometry,
    setup: ReferenceSetup,
    names: Sequence[str],
    parameters: Sequence[str],
    covariance: np.ndarray,
    budget: ErrorBudget,
    workspace: Workspace,
    bias: MeasurementBias | None = None,
) -> PredictedAccuracy:
    """The statement of §17 from a set-up's covariance: the machine's parameters, and with the lead
    model the estimated lead scales (jointly, as the controller compensates them) instead of the declared lead
    (without it, the declared lead at use and as it shifted the fit, ``bias``)."""
    chosen = [*parameters, *(LEAD_SCALES if setup.lead_model else ())]
    keep = [names.index(name) for name in chosen]
    return predict_accuracy(
        geometry,
        covariance[np.ix_(keep, keep)],
        chosen,
        workspace.poses(geometry),
        lead_sigma=0.0 if setup.lead_model else budget.lead_sigma,
        bias=bias,
    )


def _lead_bias(
    setup: ReferenceSetup,
    names: Sequence[str],
    parameters: Sequence[str],
    whitened: np.ndarray,
    whitener: np.ndarray,
    offsets: np.ndarray,
    extensions: np.ndarray,
) -> MeasurementBias | None:
    """How the legs' lead during the measurement shifts a set-up's fit (none with the lead model, which
    estimates it). ``whitened``: the fit's whitened Jacobian with its prior rows below; ``offsets`` (n, 6):
    the readings' unwhitened derivatives by the leg offsets; ``extensions`` (n, 6), mm: the encoder readings."""
    if setup.lead_model:
        return None
    lead = np.linalg.solve(whitener, error_columns(offsets, extensions, None, 1)["lead"])
    lead = np.vstack([lead, np.zeros((len(whitened) - len(lead), lead.shape[1]))])  # the priors see no lead
    shift = fitted_shift(whitened, lead)
    return MeasurementBias(shift[[list(names).index(name) for name in parameters]])


def design_rows(geometry: Geometry, setup: ReferenceSetup, rng: np.random.Generator | int | None = 0) -> SetupRows:
    """The configurations of a set-up: one design over all its references (:func:`calib.design.mixed.design_setup`:
    greedy QR, then condition-number augmentation, among candidates that include the plate's C1 design)."""
    from calib.design.mixed import design_setup

    return design_setup(geometry, setup, rng).rows


# ---------------------------------------------------------------------- identification over a set-up
@dataclasses.dataclass(frozen=True)
class SetupData:
    """What was measured over a set-up: per row its touch and level, encoder readings and contact offset.

    Attributes
    ----------
    touch, level : (n,) ndarray of int
    dq : (n, 6) ndarray, mm
        Encoder readings.
    offsets : (n,) ndarray, mm
        The indicator's reading less its reference reading, r − r_ref.
    time : (n,) ndarray, s, optional
        Machine time of each row, where the measuring kept it.
    """

    touch: np.ndarray
    level: np.ndarray
    dq: np.ndarray
    offsets: np.ndarray
    time: np.ndarray | None = None


def setup_verdict(fit: SetupFit, tolerance: float):
    """The first rule a set-up's fit broke (an :class:`calib.estimation.identification.IdentificationStatus`) and why.

    The plate's rules (conventions §17): every unknown determined by the rows (rank, with the
    fit's ``unobservable`` named), more equations than unknowns, the solver converged, χ²
    consistent with the error budget (p ≥ ``ADEQUACY_P``), the predicted ``max_um`` within
    ``tolerance`` (mm).
    """
    from calib.estimation.identification import ADEQUACY_P, IdentificationStatus

    if fit.unobservable:
        return IdentificationStatus.RANK_DEFICIENT, fit.message
    if fit.dof <= 0:
        return IdentificationStatus.TOO_FEW_EQUATIONS, (
            f"{fit.dof + len(fit.names)} equations for {len(fit.names)} unknowns: add configurations"
        )
    if not fit.converged or fit.geometry is None:
        return IdentificationStatus.NOT_CONVERGED, fit.message
    p = chi2_survival(fit.chi2, fit.dof)
    if p < ADEQUACY_P:
        return IdentificationStatus.MODEL_INADEQUATE, (
            f"{fit.message}; p = {p:.2g}: the data do not fit the model within the error budget — check the "
            "references (flatness, certificates), the mountings and the declared sensing"
        )
    if fit.accuracy is not None and fit.accuracy.max_um > tolerance * 1e3:
        return IdentificationStatus.OVER_TOLERANCE, (
            f"{fit.message}; predicted accuracy over the working volume {fit.accuracy.max_um:.3g} µm exceeds "
            f"the tolerance {tolerance * 1e3:g} µm: add references or configurations"
        )
    return IdentificationStatus.OK, fit.message + (
        f"; predicted accuracy over the working volume {fit.accuracy.max_um:.3g} µm" if fit.accuracy else ""
    )


def setup_groups(setup: ReferenceSetup) -> list[tuple[int, int]]:
    """The (touch, level) groups of a set-up in its order: a set-up measurement file's ``plane`` column."""
    return [(t, lv) for t, touch in enumerate(setup.touches) for lv in range(len(touch.levels))]


def save_setup_measurements(
    path: str | Path, setup: ReferenceSetup, data: SetupData, travel: float, time: np.ndarray | None = None
) -> Path:
    """A set-up's data as a measurement file (conventions §19): ``plane`` its (touch, level) group, the
    reading at mid-travel plus the offset, each row's ``reference`` and ``mounting``."""
    from calib.acquisition.measurements import MeasurementWriter

    groups = setup_groups(setup)
    counters: dict[int, int] = {}
    with MeasurementWriter(path, 1, directions=False, time=time is not None, setup=True) as writer:
        for k, (t, lv) in enumerate(zip(data.touch.tolist(), data.level.tolist(), strict=True)):
            group = groups.index((t, lv))
            config = counters.get(group, 0)
            counters[group] = config + 1
            touch = setup.touches[t]
            writer.append(
                group,
                config,
                data.dq[k],
                [0.5 * travel + data.offsets[k]],
                time=None if time is None else float(time[k]),
                reference=touch.reference,
                mounting=touch.mounting,
            )
    return Path(path)


def read_setup_measurements(path: str | Path, setup: ReferenceSetup, travel: float) -> SetupData:
    """A set-up measurement file's rows as :class:`SetupData` (offsets from mid-travel); errors name the row."""
    from calib.acquisition.measurements import read_measurements

    measured = read_measurements(path)
    if measured.reference is None:
        raise HexcalError(
            f"{path}: no reference,mounting columns: a plate's measurement file (identify it without --setup)"
        )
    if measured.readings.shape[1] != 1:
        raise HexcalError(f"{path}: a set-up's rows hold one reading each (ind1), got {measured.readings.shape[1]}")
    groups = setup_groups(setup)
    touch, level = [], []
    for row, (group, reference, mounting) in enumerate(
        zip(measured.plane.tolist(), measured.reference, measured.mounting, strict=True), start=1
    ):
        if not 0 <= group < len(groups):
            raise HexcalError(
                f"{path}: row {row}: plane {group} is not a (touch, level) group of set-up {setup.name!r} "
                f"(0..{len(groups) - 1})"
            )
        t, lv = groups[group]
        expected = setup.touches[t]
        if (reference, mounting) != (expected.reference, expected.mounting):
            raise HexcalError(
                f"{path}: row {row}: plane {group} of set-up {setup.name!r} is {expected.mounting} on "
                f"{expected.reference} at {expected.levels[lv]:g} mm, but the row says {mounting} on {reference}"
            )
        touch.append(t)
        level.append(lv)
    return SetupData(np.array(touch), np.array(level), measured.dq, measured.readings[:, 0] - 0.5 * travel)


def with_unknowns(setup: ReferenceSetup, values: dict[str, float]) -> ReferenceSetup:
    """The set-up with its mounting balls and squares' turn and squareness at ``values`` (:func:`unknown_names`)."""
    mountings = tuple(
        dataclasses.replace(m, ball=np.array([values[name] for name in m.parameters])) if m.parameters else m
        for m in setup.mountings
    )
    references = []
    for reference in setup.references:
        normal = reference.normal
        if reference.square is not None:
            turn = values.get(f"{reference.square}.turn", 0.0)
            if reference.second_face:
                first = next(r for r in setup.references if r.square == reference.square and not r.second_face)
                normal = normal + values.get(f"{reference.square}.squareness", 0.0) * first.normal
            c, s = math.cos(turn), math.sin(turn)
            normal = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ normal
        references.append(dataclasses.replace(reference, normal=normal))
    return dataclasses.replace(setup, mountings=mountings, references=tuple(references))


def _equation_covariance(
    setup: ReferenceSetup, rows: SetupRows, world: np.ndarray, legs: np.ndarray, budget: ErrorBudget
) -> np.ndarray:
    """The equations' covariance (n, n), mm²: independent parts, and each reference's map over its plane."""
    covariance = np.diag(budget.independent_sigmas(legs[:, None, :]).reshape(-1) ** 2)
    for reference in setup.references:  # a reference's map is the same under all its touches and levels
        touches = [t for t, touch in enumerate(setup.touches) if touch.reference == reference.name]
        mine = np.flatnonzero(np.isin(rows.touch, touches))
        points = world[mine] @ reference.plane_axes().T
        covariance[np.ix_(mine, mine)] += reference_field(reference, points)
    return covariance


def reference_field(reference: Reference, points: np.ndarray) -> np.ndarray:
    """Covariance (n, n) mm² of what a reference's surface leaves in the readings at plane points (n, 2).

    Its map (flatness, side); with a certificate, what the survey leaves: σ = its
    uncertainty, correlated over a few grid spacings (the interpolation between nodes).
    """
    if reference.certificate is None:
        return surface_covariance(points, reference.flatness, reference.side)
    certificate = reference.certificate
    return surface_covariance(points, certificate.uncertainty * TABLE_PV_SIGMAS, certificate.spacing / 0.12)


def certified_map(setup: ReferenceSetup, rows: SetupRows, world: np.ndarray) -> np.ndarray:
    """The certificates' map (n,) mm under each row's contact (0 where its reference has none)."""
    values = np.zeros(len(world))
    for t, touch in enumerate(setup.touches):
        reference = setup.reference(touch.reference)
        if reference.certificate is not None:
            mine = rows.touch == t
            values[mine] = reference.certificate.at(world[mine] @ reference.plane_axes().T)
    return values


def _prior_rows(setup: ReferenceSetup, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Whitened prior equations A·θ = b (rows, u) and (rows,): squares' squareness, length standards."""
    rows, targets = [], []
    for square in setup.squares:
        row = np.zeros(len(names))
        row[names.index(f"{square.name}.squareness")] = 2.0 / square.squareness_rad  # certified value as 2σ
        rows.append(row)
        targets.append(0.0)
    for standard in setup.standards:
        lower, upper = (names.index(name) for name in standard.held_names())
        row = np.zeros(len(names))
        row[upper], row[lower] = 1.0 / standard.uncertainty, -1.0 / standard.uncertainty
        rows.append(row)
        targets.append(standard.separation / standard.uncertainty)
    return np.array(rows).reshape(-1, len(names)), np.array(targets)


@dataclasses.dataclass(frozen=True)
class SetupFit:
    """A set-up's identification (generalised least squares under the error model).

    Attributes
    ----------
    converged : bool
    message : str
    names : tuple of str
        The unknowns (:func:`unknown_names`).
    values : (u,) ndarray
    covariance : (u, u) ndarray
    geometry : Geometry or None
        The calibrated machine (converged fits).
    chi2 : float
    dof : int
    accuracy : PredictedAccuracy or None
    rank : int or None
        Of the whitened Jacobian with the priors, columns scaled (None: not reached).
    unobservable : tuple of str
        What the rows cannot determine (rank deficiency): touches and levels without rows, the
        unknowns nothing moves, other undetermined combinations.
    """

    converged: bool
    message: str
    names: tuple[str, ...]
    values: np.ndarray
    covariance: np.ndarray
    geometry: Geometry | None
    chi2: float
    dof: int
    accuracy: PredictedAccuracy | None
    rank: int | None = None
    unobservable: tuple[str, ...] = ()

    def lead_ppm(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Each leg's identified lead scale and its 1σ, ppm (the lead model only)."""
        if LEAD_SCALES[0] not in self.names:
            return None
        columns = [self.names.index(name) for name in LEAD_SCALES]
        return self.values[columns] * 1e6, np.sqrt(np.diag(self.covariance)[columns]) * 1e6


STRUCTURAL_GAUGE = ("W_B1x", "W_B1y", "W_B1z", "B2y")


def structural_gauge_of(geometry: Geometry) -> tuple[str, ...]:
    """A set-up's structural gauge for ``geometry``: ᵂB_1, and for the turn about the table normal a coordinate
    of the first base joint apart from B1 (B2y for the default machine; base joints shared in pairs move it on)."""
    base = np.asarray(geometry.base_joints, dtype=float)
    for i in range(1, len(base)):
        x, y = base[i, :2]
        if math.hypot(x, y) >= 1.0:  # mm: a joint this far from B1 in the table plane shows the turn
            return ("W_B1x", "W_B1y", "W_B1z", f"B{i + 1}{'y' if abs(x) >= abs(y) else 'x'}")
    raise HexcalError(f"machine '{geometry.name}': every base joint is above B1: the turn about the table normal")


#: What every set-up statement is, until docs/setups.md finds it honest in every case.
SETUP_CAVEAT = (
    "a prediction of the error model, not a measured claim: docs/setups.md holds it against the virtual lab "
    "per set-up (beyond the plate it is not yet honest in every run)"
)


def identify_setup(
    model: Geometry,
    setup: ReferenceSetup,
    data: SetupData,
    budget: ErrorBudget | None = None,
    gauge: Sequence[str] | None = None,
    workspace: Workspace | None = None,
    max_nfev: int = 100,
) -> SetupFit:
    """Identify the machine, the mountings' balls, the squares and the held values from a set-up's data.

    Started from ``model`` and the set-up's nominal values; the equations'
    covariance is taken at the start (as :func:`calib.estimation.identification.identify`
    does), the squares' squareness held to its certificate by a prior.
    """
    import scipy.optimize

    from calib.machine.kinematics import forward_kinematics

    setup.check_on(model)
    budget = budget or ErrorBudget(lost_motion=0.0)
    workspace = workspace or Workspace()
    gauge = structural_gauge_of(model) if gauge is None else tuple(gauge)
    parameters = tuple(name for name in model.parameter_names if name not in set(gauge))
    names = unknown_names(setup, parameters)
    p = len(parameters)
    dq = np.asarray(data.dq, dtype=float)

    lead_columns = [names.index(name) for name in LEAD_SCALES] if setup.lead_model else []

    last: list[np.ndarray | None] = [None]  # warm start: the parameters move little between evaluations

    def unpack(theta: np.ndarray) -> tuple[Geometry, ReferenceSetup, SetupRows]:
        geometry = Geometry.from_parameters(theta[:p], model, parameters)
        current = with_unknowns(setup, dict(zip(names, theta, strict=True)))
        extension = dq * (1.0 + theta[lead_columns]) if lead_columns else dq  # the nut's travel for the motor's
        result = forward_kinematics(geometry, extension, last[0], check_stroke=False)
        if not result.success:
            raise KinematicsError(f"forward kinematics of {geometry.name}: {result.message}")
        last[0] = result.poses
        return geometry, current, SetupRows(data.touch, data.level, result.poses, data.offsets)

    held_column = np.array(
        [
            names.index(f"{setup.touches[t].reference}@{setup.touches[t].levels[lv]:g}")
            for t, lv in zip(data.touch, data.level, strict=True)
        ]
    )
    start = np.zeros(len(names))
    start[:p] = model.parameters(parameters)
    for mounting in setup.mountings:
        for axis, name in enumerate(mounting.parameters):
            start[names.index(name)] = mounting.ball[axis]
    geometry, current, rows = unpack(start)
    values = reference_values(geometry, current, rows)
    for column in np.unique(held_column):
        start[column] = values[held_column == column].mean()
    jacobian, _ = reference_jacobian(geometry, current, rows, parameters)
    legs = jacobian[:, [names.index(f"q_off{i}") for i in range(1, 7)]]
    _, world = _contacts(geometry, current, rows)
    whitener = np.linalg.cholesky(_equation_covariance(current, rows, world, legs, budget))
    prior_matrix, prior_targets = _prior_rows(setup, names)

    def residuals(theta: np.ndarray) -> np.ndarray:
        geometry, current, rows = unpack(theta)
        _, world = _contacts(geometry, current, rows)
        r = reference_values(geometry, current, rows) - certified_map(current, rows, world) - theta[held_column]
        white = scipy.linalg.solve_triangular(whitener, r, lower=True)
        return np.concatenate([white, prior_matrix @ theta - prior_targets])

    def jac(theta: np.ndarray) -> np.ndarray:
        geometry, current, rows = unpack(theta)
        j, _ = reference_jacobian(geometry, current, rows, parameters)
        if lead_columns:  # at the nut's travel: the extension seen by the lead columns is the motor's
            j[:, lead_columns] /= 1.0 + theta[lead_columns]
        white = scipy.linalg.solve_triangular(whitener, j, lower=True)
        return np.vstack([white, prior_matrix])

    nothing = np.full((len(names), len(names)), np.nan)
    dof = len(data.dq) - len(names)
    # the rank guard, before the solve (as the plate's identification does): what no row can move stays named
    rank, unobservable = setup_identifiability(setup, data, names, jac(start))
    if unobservable:
        message = _rank_message(setup, gauge, rank, names, unobservable)
        return SetupFit(False, message, names, start, nothing, None, math.nan, dof, None, rank, unobservable)
    try:
        solution = scipy.optimize.least_squares(
            residuals, start, jac=jac, method="lm", max_nfev=max_nfev, x_scale="jac"
        )
    except KinematicsError as error:
        message = f"set-up {setup.name}: the solver left the workspace ({error})"
        return SetupFit(False, message, names, start, nothing, None, math.nan, dof, None, rank)
    converged = bool(solution.status > 0)
    final = jac(solution.x)
    chi2 = 2.0 * float(solution.cost)
    rank, unobservable = setup_identifiability(setup, data, names, final)
    if unobservable:  # determined at the start, not at the solution
        message = _rank_message(setup, gauge, rank, names, unobservable) + " (at the solution)"
        return SetupFit(False, message, names, solution.x, nothing, None, chi2, dof, None, rank, unobservable)
    covariance = np.linalg.inv(final.T @ final)
    geometry = dataclasses.replace(
        Geometry.from_parameters(solution.x[:p], model, parameters), name=f"{model.name}-calibrated"
    )
    accuracy = None
    if converged:
        raw, _ = reference_jacobian(*unpack(solution.x), parameters)
        offsets = raw[:, [names.index(f"q_off{i}") for i in range(1, 7)]]
        bias = _lead_bias(setup, names, parameters, final, whitener, offsets, data.dq)
        accuracy = _statement(geometry, setup, names, parameters, covariance, budget, workspace, bias)
    state = "converged" if converged else "not converged"
    message = f"set-up {setup.name}: {state} ({solution.message}); χ² = {chi2:.4g} for ν = {dof}"
    return SetupFit(
        converged, message, names, solution.x, covariance, geometry if converged else None, chi2, dof, accuracy, rank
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
    said = []
    present = set(zip(np.asarray(data.touch).tolist(), np.asarray(data.level).tolist(), strict=True))
    for t, lv in setup_groups(setup):
        if (t, lv) not in present:
            touch = setup.touches[t]
            said.append(f"no rows of {touch.mounting} on {touch.reference} at {touch.levels[lv]:g} mm")
    still = scale <= RANK_TOLERANCE * scale.max()
    if still.any():
        said.append(f"no row moves {', '.join(name for name, zero in zip(names, still, strict=True) if zero)}")
    _, _, vt = np.linalg.svd(scaled, full_matrices=True)
    rest = vt[rank:].T
    rest[still] = 0.0  # the unknowns named above: what is left are combinations of the others
    vectors, sizes, _ = np.linalg.svd(rest, full_matrices=False)
    for k in range(int(np.sum(sizes > 1e-6))):
        direction = NullDirection({name: float(w) for name, w in zip(names, vectors[:, k], strict=True)})
        terms = " ".join(f"{w:+.3f}·{n}" for n, w in direction.dominant())
        said.append(f"undetermined together (each unknown in units of its column's norm): {terms}")
    return rank, tuple(said)


def _rank_message(setup: ReferenceSetup, gauge: Sequence[str], rank: int, names, unobservable) -> str:
    return (
        f"set-up {setup.name}: the rows cannot identify every unknown beyond the structural gauge {list(gauge)}: "
        f"rank {rank} of {len(names)}; " + "; ".join(unobservable) + "; add configurations (or a reference, a "
        "length standard) that determine them"
    )
