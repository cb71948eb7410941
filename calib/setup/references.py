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

This module holds what a set-up is: its references (with their certificates),
mountings, touches, squares and length standards, the set-up file, the embedded
set-ups (:data:`SETUPS`), and a set-up at a fit's values (:func:`with_unknowns`).
The equations over a set-up are :mod:`calib.estimation.reference_equations`, its
assessment and identification :mod:`calib.estimation.setup_fit`, its measurement
files :mod:`calib.acquisition.setup_measurements`.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

from calib import defaults
from calib.errors import HexcalError
from calib.machine.geometry import Geometry
from calib.machine.rotation import rotation_matrix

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
        points = np.clip(local, [self.x[0], self.y[0]], [self.x[-1], self.y[-1]])
        return scipy.interpolate.RegularGridInterpolator((self.x, self.y), self.deviations)(points)

    def to_csv(self) -> str:
        lines = [
            f"# uncertainty_um: {self.uncertainty * 1e3:.6g}",
            f"# origin_mm: {self.origin[0]:.6f} {self.origin[1]:.6f}",
            "x_mm,y_mm,deviation_um",
        ]
        lines += [
            f"{x:.6g},{y:.6g},{d * 1e3:.6f}"
            for x, row in zip(self.x, self.deviations, strict=True)
            for y, d in zip(self.y, row, strict=True)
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
    since a lead error common to all legs is an exact scale of the machine otherwise;
    ``periodic_model`` adds each leg's periodic screw error at the declared screw lead
    (``lead_sin1``..``lead_cos6``, :data:`calib.estimation.accuracy.PERIODIC_TERMS`), which
    the configurations' spread over each screw's turn determines without a standard;
    ``drift_model`` each leg's thermal drift over the session's machine time (``drift1``..``drift6``, mm/h,
    linear about the session's mean time), so that the legs' drift while measuring does not move the geometry and
    the leads (the leads are then the screws' at the session's mean temperature).
    """

    name: str
    description: str
    references: tuple[Reference, ...]
    mountings: tuple[Mounting, ...]
    touches: tuple[Touch, ...]
    squares: tuple[Square, ...] = ()
    standards: tuple[LengthStandard, ...] = ()
    lead_model: bool = False
    periodic_model: bool = False
    drift_model: bool = False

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
        carried = [mounting for mounting in self.mountings if mounting.ball is not None]  # the probe: the machine's
        for mounting in carried:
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
        for mounting in carried:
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

        def entry(table: str, item: dict) -> object:
            if "certificate" in item:  # a reference's surveyed map: a file beside the set-up file
                item = {**item, "certificate": Certificate.read(Path(source).parent / item["certificate"])}
            return SETUP_TABLES[table](**item)

        try:
            name, description = str(data.get("name", Path(source).stem)), str(data.get("description", ""))
            # the tables in the order of the set-up's fields
            tables = [tuple(entry(table, item) for item in _file_tables(data, table)) for table in SETUP_TABLES]
            models = (_flag(data.get(key, False), key) for key in MODEL_KEYS)
            return cls(name, description, *tables, *models)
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
#: A set-up file's flags, the models its fit adds (in the order of the set-up's fields).
MODEL_KEYS = ("lead_model", "periodic_model", "drift_model")
SETUP_FILE_KEYS = ("name", "description", *SETUP_TABLES, *MODEL_KEYS)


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


#: The plate read by one indicator or by three at once: set-up names of the constraint operators' runs. On the
#: command line ``--setup plate`` is ``--constraint C1`` and ``--setup plate-3`` is ``--constraint C3``: the same run.
PLATE_CONSTRAINTS: dict[str, str] = {"plate": "C1", "plate-3": "C3"}


def embedded_setup_text(name: str) -> str:
    """The set-up file of the embedded set-up ``name`` (:mod:`calib.setups`), as its text."""
    return resources.files("calib.setups").joinpath(f"{name}.toml").read_text(encoding="utf-8")


#: Embedded set-ups by name: the set-up files of :mod:`calib.setups`, in :data:`calib.defaults.EMBEDDED_SETUPS`' order.
SETUPS: dict[str, ReferenceSetup] = {
    name: ReferenceSetup.from_toml(embedded_setup_text(name), f"{name}.toml") for name in defaults.EMBEDDED_SETUPS
}


def with_unknowns(setup: ReferenceSetup, values: dict[str, float]) -> ReferenceSetup:
    """The set-up with its mounting balls and squares' turn and squareness at ``values``.

    ``values`` by the unknowns' names (:func:`calib.estimation.reference_equations.unknown_names`).
    """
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
