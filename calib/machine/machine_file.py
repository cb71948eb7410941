"""Machine files (TOML): reading them with every problem named, the checks and canonical frames of their joints,
writing them, and where they are (the embedded machines live in :mod:`calib.machines`).

A machine file is read into :class:`MachineFields`, the values a :class:`~calib.machine.geometry.Geometry` is
built from (:meth:`Geometry.from_toml <calib.machine.geometry.Geometry.from_toml>` builds it), and written from
them; one reading reports every problem it finds (:class:`MachineFileError`), each naming the field and what was
expected. Joints given in other frames reach the canonical ones of conventions §2 here (:func:`canonical_joints`).
Below :mod:`~calib.machine.geometry`: nothing here imports it.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path

import numpy as np

from calib import _toml
from calib.errors import HexcalError
from calib.files import resolve_name
from calib.machine.parameters import DEFAULT_FRAME_JOINTS, N_LEGS
from calib.machine.rotation import pose_of_attached_frame

#: Joints closer than this are taken as coincident, mm.
COINCIDENT_JOINT_DISTANCE = 1e-3
#: Coordinates smaller than this count as the zeros of the canonical frames, mm.
CANONICAL_TOLERANCE = 1e-9


class MachineFileError(HexcalError):
    """A machine file that cannot be read, with the field and what was expected.

    It holds every problem found (``problems``), one line each in its message.
    """

    def __init__(self, *problems: str) -> None:
        self.problems = tuple(problems)
        super().__init__("\n".join(self.problems))

    def within(self, source: str) -> MachineFileError:
        """The same problems, each prefixed with the file they are in."""
        return MachineFileError(*(f"{source}: {problem}" for problem in self.problems))


@dataclasses.dataclass
class _Problems:
    """Collects every problem of a machine file, so that one reading reports them all."""

    found: list[str] = dataclasses.field(default_factory=list)

    def check(self, function, *args):
        """``function(*args)``, or ``None`` with its problems noted."""
        try:
            return function(*args)
        except MachineFileError as error:
            self.found.extend(error.problems)
            return None

    def raise_any(self) -> None:
        if self.found:
            raise MachineFileError(*self.found)


@dataclasses.dataclass(frozen=True)
class MachineFields:
    """What a machine file holds: the arguments of :meth:`Geometry.from_joints
    <calib.machine.geometry.Geometry.from_joints>` (joints in the file's frames), then the user's platform frame
    (4, 4) or ``None``, the controller's settings and whether shared joints are tied."""

    name: str
    base_joints: np.ndarray
    platform_joints: np.ndarray
    leg_offsets: np.ndarray
    stroke: np.ndarray
    base_origin: np.ndarray
    probe_ball: np.ndarray
    indicator_balls: np.ndarray | None
    reference_pose: np.ndarray | None
    frame_joints: tuple[int, int] | None
    user_frame: np.ndarray | None
    controller: tuple[tuple[str, float], ...]
    tied: bool


# ---------------------------------------------------------------------- the joints: canonical frames, layout
def canonical_platform_frame(platform: np.ndarray, frame_joints: tuple[int, int] = DEFAULT_FRAME_JOINTS) -> np.ndarray:
    """Rotation whose columns are X_P, Y_P, Z_P of the canonical {P}, in the input frame.

    X_P points from P_1 toward the first of ``frame_joints`` and the second lies in the
    X_P–Y_P plane. Of the two such frames, the one whose Z_P agrees with the input's z
    axis is taken, so that a platform written "up" stays up.
    """
    toward, plane = frame_joints
    x_axis = platform[toward] - platform[0]
    x_axis /= np.linalg.norm(x_axis)
    normal = np.cross(x_axis, platform[plane] - platform[0])
    if (length := np.linalg.norm(normal)) < COINCIDENT_JOINT_DISTANCE:
        raise MachineFileError(
            f"platform.joints: P1, P{toward + 1} and P{plane + 1} are collinear, so the platform frame {{P}} is "
            "undefined"
        )
    z_axis = normal / length
    if z_axis[2] < 0.0:
        z_axis = -z_axis
    y_axis = np.cross(z_axis, x_axis)
    return np.column_stack([x_axis, y_axis, z_axis])


def choose_frame_joints(platform: np.ndarray) -> tuple[int, int]:
    """The platform joints that define {P} (0-based): P2 and P6 unless one shares P1's joint or the three are
    collinear (a 3-3 machine's pairs); then the first joint apart from P1, and the last one off their line.

    Raises
    ------
    MachineFileError
        If every platform joint lies on one line through P1.
    """
    platform = np.asarray(platform, dtype=float)

    def spread(toward: int, plane: int) -> float:
        axis = platform[toward] - platform[0]
        if (length := np.linalg.norm(axis)) < COINCIDENT_JOINT_DISTANCE:
            return 0.0
        return float(np.linalg.norm(np.cross(axis / length, platform[plane] - platform[0])))

    # the first pair tried is DEFAULT_FRAME_JOINTS (P2, P6); spread() is 0 for a joint on P1: it is passed over
    for toward in range(1, N_LEGS):
        for plane in range(N_LEGS - 1, 0, -1):
            if plane != toward and spread(toward, plane) >= COINCIDENT_JOINT_DISTANCE:
                return toward, plane
    raise MachineFileError("platform.joints: every joint lies on one line through P1: the platform frame is undefined")


def canonical_joints(
    base_joints: np.ndarray,
    platform_joints: np.ndarray,
    base_origin: np.ndarray,
    probe_ball: np.ndarray,
    indicator_balls: np.ndarray | None,
    reference_pose: np.ndarray | None,
    frame_joints: tuple[int, int] | None,
) -> dict[str, object]:
    """Joints given in any platform frame and any base origin, re-expressed in the canonical frames as
    :meth:`Geometry.from_joints <calib.machine.geometry.Geometry.from_joints>` says: its fields by name (the
    arguments', then ``user_frame``, the input's platform frame in {P} or ``None``, and ``notes``, what changed)."""
    base, platform, origin, probe = (
        np.array(a, dtype=float) for a in (base_joints, platform_joints, base_origin, probe_ball)
    )
    balls = None if indicator_balls is None else np.array(indicator_balls, dtype=float)
    notes: list[str] = []
    user_frame = None

    if np.any(np.abs(base[0]) > CANONICAL_TOLERANCE):
        shift = base[0].copy()
        base, origin = base - shift, origin + shift
        notes.append(
            f"base joints shifted by {_fmt(-shift)} mm so that B1 is the origin of {{B}}; "
            f"base_origin became {_fmt(origin)} mm"
        )
    base[0] = 0.0

    toward, plane = frame_joints = choose_frame_joints(platform) if frame_joints is None else frame_joints
    if frame_joints != DEFAULT_FRAME_JOINTS:
        notes.append(
            f"P1 shares its joint with P2 or P6, or the three are collinear: {{P}} is defined by P1, "
            f"P{toward + 1} (X_P) and P{plane + 1} (the X_P-Y_P plane), and the parameters are named for it"
        )
    off_canonical = max(
        np.abs(platform[0]).max(), abs(platform[toward, 1]), abs(platform[toward, 2]), abs(platform[plane, 2])
    )
    if off_canonical > CANONICAL_TOLERANCE or platform[toward, 0] <= 0.0:
        frame = canonical_platform_frame(platform, frame_joints)
        offset = platform[0].copy()
        platform, probe = (platform - offset) @ frame, (probe - offset) @ frame
        if balls is not None:
            balls = (balls - offset) @ frame
        if reference_pose is not None:
            reference_pose = pose_of_attached_frame(np.asarray(reference_pose, dtype=float), frame, offset)
        user_frame = np.eye(4)
        user_frame[:3, :3], user_frame[:3, 3] = frame.T, -frame.T @ offset
        angle = math.degrees(math.acos(np.clip((np.trace(frame) - 1.0) / 2.0, -1.0, 1.0)))
        notes.append(
            "platform joints re-expressed in the canonical {P} (P1 at the origin, X_P toward "
            f"P{toward + 1}, P{plane + 1} in the X_P-Y_P plane): shifted by {_fmt(-offset)} mm and turned by "
            f"{angle:.6g} deg; the probe and indicator balls moved with them"
        )
    platform[0] = 0.0
    platform[toward, 1:] = 0.0
    platform[plane, 2] = 0.0
    return {
        "base_joints": base,
        "platform_joints": platform,
        "base_origin": origin,
        "probe_ball": probe,
        "indicator_balls": balls,
        "notes": tuple(notes),
        "reference_pose": reference_pose,
        "user_frame": user_frame,
        "frame_joints": frame_joints,
    }


def _fmt(vector: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in vector) + "]"


def coincident_pairs(points: np.ndarray) -> list[tuple[int, int]]:
    """Index pairs (a < b) of points closer than :data:`COINCIDENT_JOINT_DISTANCE`."""
    distance = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    i, j = np.triu_indices(len(points), k=1)
    close = distance[i, j] < COINCIDENT_JOINT_DISTANCE
    return [(int(a), int(b)) for a, b in zip(i[close], j[close], strict=True)]


def _coincident(points: np.ndarray, field: str, label: str) -> list[str]:
    return [
        f"{field}: {label}{a + 1} and {label}{b + 1} coincide (distance "
        f"{np.linalg.norm(points[a] - points[b]):.3g} mm, expected at least {COINCIDENT_JOINT_DISTANCE} mm)"
        for a, b in coincident_pairs(points)
    ]


def joint_followers(points: np.ndarray) -> dict[int, int]:
    """Each point (0-based) that coincides with an earlier one, and the first of its group."""
    leaders: dict[int, int] = {}
    for a, b in coincident_pairs(np.asarray(points, dtype=float)):
        leaders.setdefault(b, leaders.get(a, a))
    return leaders


def check_joint_layout(
    base: np.ndarray,
    platform: np.ndarray,
    offsets: np.ndarray,
    stroke: np.ndarray,
    balls: np.ndarray | None,
    frame_joints: tuple[int, int] | None = None,
) -> None:
    """Joints that make a machine, in any frames: no leg twice, a platform frame, apart indicator balls, positive
    leg lengths over the stroke; raises :class:`MachineFileError` with every problem, named by its field."""
    # legs may share a joint at one end (3-3 and 6-3 machines), not at both: that would be one leg twice
    both = set(coincident_pairs(base)) & set(coincident_pairs(platform))
    found = [
        f"legs {a + 1} and {b + 1}: join the same base joint and the same platform joint (one leg twice)"
        for a, b in sorted(both)
    ]
    problems = _Problems(found)  # the list it fills
    if frame_joints is None:
        problems.check(choose_frame_joints, platform)
    else:
        problems.check(canonical_platform_frame, platform, frame_joints)
    if balls is not None:
        found += _coincident(balls, "indicators.balls", "ball ")
    for k in np.flatnonzero(offsets <= 0.0):
        found.append(f"legs.offset[{k}]: expected a positive leg length in mm, got {offsets[k]}")
    if not stroke[0] < stroke[1]:
        found.append(f"legs.stroke: expected [lower, upper] with lower < upper, got {stroke.tolist()}")
    elif np.any(offsets > 0.0) and np.any(offsets + stroke[0] <= 0.0):
        found.append(f"legs.stroke: the lower end {stroke[0]} mm makes a leg length ≤ 0 (offsets {offsets.tolist()})")
    problems.raise_any()


#: The controller's play compensation per leg, mm (:attr:`calib.machine.geometry.Geometry.play_compensation`).
PLAY_KEYS = tuple(f"backlash{leg}" for leg in range(1, 7))
#: The controller's screw-lead compensation per leg, ppm of the travel from encoder zero
#: (:attr:`calib.machine.geometry.Geometry.screw_compensation`).
LEAD_KEYS = tuple(f"lead{leg}" for leg in range(1, 7))
#: The controller's compensation of each leg's periodic screw error, µm: a = A cos φ and b = A sin φ at the screws'
#: lead ``lead_pitch`` (mm) (:class:`calib.machine.screws.ScrewCompensation`).
PERIODIC_KEYS = (*(f"lead_sin{leg}" for leg in range(1, 7)), *(f"lead_cos{leg}" for leg in range(1, 7)), "lead_pitch")
#: A lead scale beyond this, ppm (1 %), is no screw's.
LEAD_LIMIT_PPM = 1e4


def controller_unit(key: str) -> str:
    """The unit of a ``[controller]`` setting."""
    if key in LEAD_KEYS:
        return "ppm"
    return "µm" if key in PERIODIC_KEYS[:-1] else "mm"


def check_controller(settings: object) -> tuple[tuple[str, float], ...]:
    """(key, value) pairs with string keys and finite values, in the given order."""
    pairs = tuple(settings.items()) if isinstance(settings, Mapping) else tuple(settings)
    for key, value in pairs:
        unit = controller_unit(key)
        if not isinstance(key, str) or not isinstance(value, int | float) or not math.isfinite(value):
            raise HexcalError(f"controller.{key}: expected a finite number ({unit}), got {value!r}")
        if key in PLAY_KEYS and not 0.0 <= value < 1.0:
            raise HexcalError(f"controller.{key}: expected a leg's lost motion, 0 ≤ mm < 1, got {value!r}")
        if key in LEAD_KEYS and not abs(value) < LEAD_LIMIT_PPM:
            raise HexcalError(
                f"controller.{key}: expected a leg's lead scale, |ppm| < {LEAD_LIMIT_PPM:g}, got {value!r}"
            )
        if key == PERIODIC_KEYS[-1] and not value > 0.0:
            raise HexcalError(f"controller.{key}: expected the screws' lead, mm > 0, got {value!r}")
    whats = ((PLAY_KEYS, "the play"), (LEAD_KEYS, "the lead"), (PERIODIC_KEYS, "the periodic error"))
    for keys, what in whats:
        missing = [key for key in keys if key not in dict(pairs)]
        if 0 < len(missing) < len(keys):
            raise HexcalError(
                f"controller: {', '.join(missing)} missing: {what} is compensated on every leg or on none"
            )
    found = dict(pairs)
    if PERIODIC_KEYS[0] in found:  # the amplitude against the lead: a screw's (ScrewCompensation checks it)
        from calib.machine.screws import ScrewCompensation

        terms = [found[key] * 1e-3 for key in PERIODIC_KEYS[:12]]
        try:
            ScrewCompensation(None, terms[:6], terms[6:], found[PERIODIC_KEYS[12]])
        except HexcalError as error:
            raise HexcalError(f"controller: {error}") from None
    return tuple((key, float(value)) for key, value in pairs)


def check_user_frame(frame: object) -> np.ndarray:
    """A rigid transform (4, 4): orthonormal, right-handed rotation, finite translation."""
    matrix = np.asarray(frame, dtype=float)
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise HexcalError(f"Geometry.user_frame: expected a finite (4, 4) transform, got shape {matrix.shape}")
    rotation = matrix[:3, :3]
    if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9) or np.linalg.det(rotation) < 0.0:
        raise HexcalError(
            "platform.user_frame_axes: expected three orthonormal, right-handed axes (rows X_U, Y_U, Z_U in {P})"
        )
    return matrix


# ---------------------------------------------------------------------- reading
#: The keys of each table of a machine file.
_TABLE_KEYS = {
    "base": {"joints"},
    "platform": {"joints", "user_frame_origin", "user_frame_axes", "frame_joints"},
    "legs": {"offset", "stroke", "shared_joints"},
    "world": {"base_origin"},
    "probe": {"ball"},
    "indicators": {"balls"},
    "assembly": {"reference_pose"},
}
_TOP_LEVEL = {"name", "description", *_TABLE_KEYS, "controller"}
_OPTIONAL_TABLES = ("indicators", "assembly")


def _number(value: object, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MachineFileError(f"{field}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise MachineFileError(f"{field}: expected a finite number, got {value!r}")
    return float(value)


def _vector(value: object, field: str, length: int) -> np.ndarray:
    if not isinstance(value, list) or len(value) != length:
        got = f"{len(value)} entries" if isinstance(value, list) else repr(value)
        raise MachineFileError(f"{field}: expected a list of {length} numbers, got {got}")
    return np.array([_number(v, f"{field}[{k}]") for k, v in enumerate(value)])


def _matrix(value: object, field: str, rows: int) -> np.ndarray:
    if not isinstance(value, list) or len(value) != rows:
        got = f"{len(value)} rows" if isinstance(value, list) else repr(value)
        raise MachineFileError(f"{field}: expected {rows} rows of 3 numbers ({rows} × 3), got {got}")
    return np.array([_vector(row, f"{field}[{k}]", 3) for k, row in enumerate(value)])


def _table(data: Mapping[str, object], key: str, required: bool = True) -> Mapping[str, object] | None:
    if key not in data:
        if required:
            raise MachineFileError(f"[{key}]: table is missing")
        return None
    value = data[key]
    if not isinstance(value, dict):
        raise MachineFileError(f"[{key}]: expected a table, got {value!r}")
    return value


def _unknown_keys(table: Mapping[str, object], table_name: str) -> None:
    allowed = _TABLE_KEYS[table_name]
    if unknown := sorted(set(table) - allowed):
        raise MachineFileError(f"[{table_name}]: unknown key(s) {unknown}; expected {sorted(allowed)}")


def _entry(table: Mapping[str, object], table_name: str, key: str) -> object:
    if key not in table:
        raise MachineFileError(f"{table_name}.{key}: missing")
    return table[key]


def _frame_joints(value: object) -> tuple[int, int]:
    """``[platform] frame_joints = [a, b]``: two different legs of 2…6 → 0-based."""
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(v, int) and 2 <= v <= N_LEGS for v in value)
        or value[0] == value[1]
    ):
        raise MachineFileError(
            f"platform.frame_joints: expected two different legs of 2…6 (X_P toward the first, the second in the "
            f"X_P-Y_P plane), got {value!r}"
        )
    return value[0] - 1, value[1] - 1


def _controller_table(data: Mapping[str, object]) -> tuple[tuple[str, float], ...]:
    table = data.get("controller", {})
    if not isinstance(table, Mapping):
        raise MachineFileError(f"[controller]: expected a table of numbers, got {table!r}")
    try:
        return check_controller(table)
    except HexcalError as error:
        raise MachineFileError(str(error)) from None


def _fields_from_mapping(data: Mapping[str, object], default_name: str) -> MachineFields:
    problems = _Problems()
    if unknown := sorted(set(data) - _TOP_LEVEL):
        problems.found.append(f"unknown table(s) or key(s) {unknown}; expected {sorted(_TOP_LEVEL)}")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        problems.found.append(f"name: expected a non-empty string, got {name!r}")
    tables = {key: problems.check(_table, data, key, key not in _OPTIONAL_TABLES) for key in _TABLE_KEYS}
    controller = problems.check(_controller_table, data)
    for table_name, table in tables.items():
        if table is not None:
            problems.check(_unknown_keys, table, table_name)

    def field(table: str, key: str, parse, rows: int):
        if tables[table] is None:  # missing or malformed: already noted (the indicators are optional)
            return None
        value = problems.check(_entry, tables[table], table, key)
        return None if value is None else problems.check(parse, value, f"{table}.{key}", rows)

    base = field("base", "joints", _matrix, N_LEGS)
    platform = field("platform", "joints", _matrix, N_LEGS)
    offsets = field("legs", "offset", _vector, N_LEGS)
    stroke = field("legs", "stroke", _vector, 2)
    origin = field("world", "base_origin", _vector, 3)
    ball = field("probe", "ball", _vector, 3)
    balls = field("indicators", "balls", _matrix, 3)
    pose = field("assembly", "reference_pose", _vector, 6)
    legs_table, platform_table = tables["legs"] or {}, tables["platform"] or {}
    mode = legs_table.get("shared_joints", "separate")
    if mode not in ("tied", "separate"):
        problems.found.append(f'legs.shared_joints: expected "tied" or "separate", got {mode!r}')
    tied = mode == "tied"
    frame_joints = (
        problems.check(_frame_joints, platform_table["frame_joints"]) if "frame_joints" in platform_table else None
    )
    user_frame = None
    if ("user_frame_origin" in platform_table) != ("user_frame_axes" in platform_table):
        problems.found.append("[platform]: user_frame_origin and user_frame_axes go together")
    elif "user_frame_origin" in platform_table:
        origin_u = field("platform", "user_frame_origin", _vector, 3)
        axes_u = field("platform", "user_frame_axes", _matrix, 3)
        if origin_u is not None and axes_u is not None:
            user_frame = np.eye(4)
            user_frame[:3, :3], user_frame[:3, 3] = np.asarray(axes_u).T, origin_u
    if all(value is not None for value in (base, platform, offsets, stroke)):
        problems.check(check_joint_layout, base, platform, offsets, stroke, balls, frame_joints)
    problems.raise_any()
    return MachineFields(
        name, base, platform, offsets, stroke, origin, ball, balls, pose, frame_joints, user_frame, controller, tied
    )


def read_machine_file(text: str, source: str, default_name: str) -> MachineFields:
    """A machine file's text, read: every problem raised at once (:class:`MachineFileError`, ``source`` before
    each); ``default_name`` names a machine whose file does not."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise MachineFileError(f"{source}: not a valid TOML file ({error})") from None
    try:
        return _fields_from_mapping(data, default_name)
    except MachineFileError as error:
        raise error.within(source) from None


# ---------------------------------------------------------------------- writing
def _toml_vector(values: np.ndarray) -> str:
    return _toml.value([float(v) for v in values])


def _toml_matrix(rows: np.ndarray) -> str:
    return "[\n" + "".join(f"    {_toml_vector(row)},\n" for row in rows) + "]"


def machine_toml(fields: MachineFields, assembly: str) -> str:
    """The machine file's text of ``fields`` (joints in the canonical frames; ``assembly`` names the reference pose's
    assembly mode in a comment); floats are written in full, so reading it back is exact."""
    text = (
        "# hexcal machine file: mm; frames as in conventions §2.\n"
        f"name = {_toml.value(fields.name)}\n\n"
        "[base]      # joint centres B_i in {B} (B1 at the origin, orientation of {W})\n"
        f"joints = {_toml_matrix(fields.base_joints)}\n\n"
        "[platform]  # joint centres P_i in the canonical {P}\n"
        f"joints = {_toml_matrix(fields.platform_joints)}\n"
    )
    if fields.frame_joints != DEFAULT_FRAME_JOINTS:
        text += (
            f"frame_joints = [{fields.frame_joints[0] + 1}, {fields.frame_joints[1] + 1}]   "
            "# {P}: X_P from P1 toward the first, the second in the X_P-Y_P plane\n"
        )
    if fields.user_frame is not None:
        text += (
            "# the platform frame the user gave {U}, in {P}: its origin (the controlled point) and axes\n"
            f"user_frame_origin = {_toml_vector(fields.user_frame[:3, 3])}\n"
            f"user_frame_axes = {_toml_matrix(fields.user_frame[:3, :3].T)}   # rows X_U, Y_U, Z_U\n"
        )
    text += (
        "\n[legs]\n"
        f"offset = {_toml_vector(fields.leg_offsets)}   # q_off,i: length at encoder zero\n"
        f"stroke = {_toml_vector(fields.stroke)}   # encoder range [lower, upper]\n"
    )
    if fields.tied:
        text += 'shared_joints = "tied"   # legs sharing a joint end on one point (fewer parameters)\n'
    text += (
        "\n[world]\n"
        f"base_origin = {_toml_vector(fields.base_origin)}   # B1 in {{W}}, the table frame\n\n"
        "[probe]\n"
        f"ball = {_toml_vector(fields.probe_ball)}   # single-indicator contact ball in {{P}}\n\n"
        "[indicators]  # three-indicator set-up (C3), balls in {P}\n"
        f"balls = {_toml_matrix(fields.indicator_balls)}\n"
    )
    if fields.reference_pose is not None:
        text += (
            "\n[assembly]  # a pose of {P} in {W} on the machine's assembly mode (the controller's home)\n"
            f"reference_pose = {_toml_vector(fields.reference_pose)}   # rad, mm ({assembly})\n"
        )
    if fields.controller:
        text += (
            "\n[controller]  # the controller's settings folded into the joints, and what it compensates per leg: "
            "the play (backlash1…6), mm, and the screws' lead (lead1…6), ppm\n"
        )
        text += "".join(f"{_toml.value(key)} = {value!r}\n" for key, value in fields.controller)
    return text


# ---------------------------------------------------------------------- where machine files are
def available_machines() -> list[str]:
    """Names of the machines embedded in the package."""
    folder = resources.files("calib.machines")
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def embedded_source(name: str) -> tuple[str, str, str]:
    """An embedded machine's file: its text, where it is from (for messages) and its name."""
    if name not in available_machines():
        raise MachineFileError(
            f"{name}: no embedded machine of that name (embedded: {', '.join(available_machines())})"
        )
    text = resources.files("calib.machines").joinpath(f"{name}.toml").read_text()
    return text, f"embedded machine '{name}'", name


def machine_source(name_or_path: str | os.PathLike[str]) -> tuple[str, str, str]:
    """The machine file an embedded name (``pmc-design``) or a path names: its text, where it is from (for
    messages) and the name a machine takes whose file gives none.

    Raises
    ------
    MachineFileError
        If it names neither a file nor an embedded machine, or the file cannot be read.
    """
    path = Path(name_or_path)
    try:
        named = resolve_name(name_or_path, available_machines(), "machine")
    except HexcalError as error:
        raise MachineFileError(str(error)) from None
    if isinstance(named, str):
        return embedded_source(named)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise MachineFileError(f"{path}: cannot read the machine file ({error})") from None
    return text, str(path), path.stem
