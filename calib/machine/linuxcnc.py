"""LinuxCNC genhexkins: import joint coordinates from a HAL file, export a calibrated machine to one.

LinuxCNC's hexapod kinematics (``genhexkins``) take the base and platform joint
coordinates as HAL parameters ``genhexkins.base.N.{x,y,z}`` and
``genhexkins.platform.N.{x,y,z}``, N = 0..5, in machine units (mm here). Its
pose is (X, Y, Z, A, B, C) of the platform frame in the world frame, A, B, C
roll-pitch-yaw in degrees with R = Rz(C)·Ry(B)·Rx(A) — the same convention as
hexcal's (Ω_x, Ω_y, Ω_z) in rad. Joint positions are absolute strut lengths,
so hexcal's leg offsets (length at encoder zero) become each joint's position
at the encoder's zero: ``HOME_OFFSET`` in the INI file when the home switch is
at encoder zero.

Import reads what the configuration holds or refuses it by name: ``[TRAJ]
LINEAR_UNITS`` (inch converted to mm; required — LinuxCNC has no default — unless
the user says ``--units``; recorded in the machine file's ``[controller]`` as
:data:`UNITS_KEY`, so that the export writes the configuration's units again; a
base beyond :data:`MAX_BASE_RADIUS` in them is a unit mistake, refused), a
``genhexkins`` pin set twice (refused naming both lines when the values differ,
a warning when they do not: HAL keeps the last silently), each ``[JOINT_n]``'s ``HOME_OFFSET`` and
``MIN_LIMIT``/``MAX_LIMIT`` (the stroke: what every joint allows about its
HOME_OFFSET, clamped where they make no physical sense), ``[TRAJ] HOME`` (the
assembly mode), ``spindle-offset`` and a fixed ``tool-offset`` (added to every
joint's Z, as genhexkins does; kept in the machine file's ``[controller]`` to be
written back), and refuses by name any other ``genhexkins.*`` parameter set
non-zero (``screw-lead`` with the joint axes ``base-n``/``platform-n`` it uses),
which hexcal's model does not carry. The forward-kinematics controls
(:data:`FORWARD_CONTROLS`) and joint axes without a screw lead change nothing of
the machine and are read past.

Frames: hexcal writes the base joints in its table frame {W} (LinuxCNC's world
is then the table frame) and the platform joints in the platform frame the
configuration was imported in (:attr:`Geometry.user_frame`, kept in the machine
file), so LinuxCNC's controlled point — that frame's origin, moved along its Z by
a tool offset — and existing work offsets keep their meaning; a machine hexcal
made itself has its canonical {P} (origin P1). Poses are converted to that frame
(:func:`linuxcnc_pose`). genhexkins' ``tool-offset`` moves the controlled point
along the platform frame's Z only; a tool point off that axis becomes the
controlled point only with the platform joints given relative to it
(:func:`controlled_at_probe`, ``export --controlled-point probe``).
"""

from __future__ import annotations

import dataclasses
import datetime
import math
import re
import textwrap
from pathlib import Path

import numpy as np

from calib.errors import HexcalError
from calib.machine.geometry import Geometry
from calib.machine.machine_file import MachineFileError
from calib.machine.rotation import pose_of_attached_frame, rotation_matrix

_SETP = re.compile(r"^\s*setp\s+(genhexkins\.(base|platform)\.([0-5])\.([xyz]))\s+(\S+)\s*(#.*)?$")
_OTHER = re.compile(r"^\s*setp\s+(genhexkins\.[^\s]+)\s+(\S+)")
_KEY = re.compile(r"^\s*([A-Z_]+)\s*=\s*([^#;]*?)\s*(?:[#;].*)?$")
_SECTION = re.compile(r"^\s*\[([A-Z_0-9]+)\]\s*$")
DEFAULT_STROKE = (-150.0, 150.0)
_JOINT_AXIS = re.compile(r"^genhexkins\.(base|platform)-n\.[0-5]\.[xyz]$")
#: Parameters of genhexkins' forward-kinematics iterations: they change how LinuxCNC solves, not the machine.
FORWARD_CONTROLS = ("genhexkins.convergence-criterion", "genhexkins.limit-iterations", "genhexkins.max-error")
#: LinuxCNC's [TRAJ] LINEAR_UNITS names, in mm.
UNITS_MM = {"mm": 1.0, "metric": 1.0, "inch": 25.4, "imperial": 25.4, "in": 25.4}


#: genhexkins' offsets hexcal's model carries: added to the Z coordinate of every joint, base and platform
#: (the spindle's position and a fixed tool length: the controlled point moves along the platform's Z).
Z_OFFSETS = ("spindle-offset", "tool-offset")


@dataclasses.dataclass(frozen=True)
class HalJoints:
    """What a genhexkins HAL file sets: joints (6, 3) and the Z offsets (:data:`Z_OFFSETS`), machine units.

    ``warnings``: what the file does that changes nothing but is worth a word (a pin set twice to one value).
    """

    base: np.ndarray
    platform: np.ndarray
    z_offsets: dict[str, float]
    warnings: tuple[str, ...] = ()


def _repeated_setp(lines: list[str], source: str) -> list[str]:
    """Warnings for a genhexkins pin set twice to the same value; a pin set twice to different values is refused.

    HAL keeps the last ``setp`` without a word, so two values mean the file says two machines.
    """
    seen: dict[str, tuple[int, str]] = {}
    warnings = []
    for number, line in enumerate(lines, start=1):
        if not (match := _OTHER.match(line)):
            continue
        pin, value = match.groups()
        first, before = seen.setdefault(pin, (number, value))
        if first == number:
            continue
        try:
            same = float(before) == float(value)
        except ValueError:
            same = before == value
        if not same:
            raise MachineFileError(
                f"{source}:{number}: {pin} is set twice with different values: {before} on line {first}, {value} "
                f"on line {number} (HAL keeps the last without a word): keep the one the machine has"
            )
        warnings.append(f"{source}:{number}: {pin} is set again to the value line {first} set ({value}): remove one")
    return warnings


def parse_hal(text: str, source: str = "<hal>") -> HalJoints:
    """Base and platform joints and the Z offsets from ``setp genhexkins…`` lines.

    Raises
    ------
    MachineFileError
        Naming the missing or malformed parameter, one set twice to different values (both lines), or one
        hexcal's model does not carry.
    """
    found: dict[str, float] = {}
    offsets: dict[str, float] = {}
    unmodelled: list[str] = []
    joint_axes: list[str] = []
    warnings = _repeated_setp(text.splitlines(), source)
    for number, line in enumerate(text.splitlines(), start=1):
        if match := _SETP.match(line):
            try:
                found[match.group(1)] = float(match.group(5))
            except ValueError:
                raise MachineFileError(
                    f"{source}:{number}: {match.group(1)}: expected a number, got {match.group(5)!r}"
                ) from None
        elif (other := _OTHER.match(line)) and other.group(1) not in FORWARD_CONTROLS:
            value = _number_or_nan(other.group(2))
            setting = f"{other.group(1)} = {other.group(2)} (line {number})"
            key = other.group(1).removeprefix("genhexkins.")
            if key in Z_OFFSETS and math.isfinite(value):
                offsets[key] = value
            elif _JOINT_AXIS.match(other.group(1)):
                joint_axes.append(setting)  # used by the strut length correction only
            elif value != 0.0:
                unmodelled.append(setting)
    if unmodelled and joint_axes:
        unmodelled.append(f"the joint axes it uses ({len(joint_axes)} genhexkins.base-n/platform-n settings)")
    if unmodelled:
        raise MachineFileError(
            f"{source}: hexcal's machine model does not carry {'; '.join(unmodelled)}: importing the joints "
            "alone would calibrate a different machine than the controller runs. Set them to 0 for the "
            "calibration (and back afterwards), or leave them out"
        )
    keys = [f"genhexkins.{part}.{n}.{axis}" for part in ("base", "platform") for n in range(6) for axis in "xyz"]
    if missing := [key for key in keys if key not in found]:
        raise MachineFileError(
            f"{source}: {missing[0]} is missing (expected setp lines for genhexkins.{{base,platform}}.0..5.{{x,y,z}})"
        )
    base, platform = np.array([found[key] for key in keys]).reshape(2, 6, 3)
    return HalJoints(base, platform, offsets, tuple(warnings))


#: Joint limits further than this fraction of the strut length at HOME_OFFSET from it make no physical
#: sense for a strut (LinuxCNC's sample configurations write ±1000): they are clamped there, with a note.
LIMIT_FRACTION = 0.5


@dataclasses.dataclass(frozen=True)
class IniJoints:
    """What an INI file says of the struts: units, each joint's HOME_OFFSET and limits (machine units).

    ``home`` is ``[TRAJ] HOME`` (X Y Z in machine units, A B C in degrees), or None.
    """

    units: float
    home_offsets: np.ndarray
    min_limits: np.ndarray
    max_limits: np.ndarray
    home: np.ndarray | None = None
    units_from: str = "[TRAJ] LINEAR_UNITS"


def parse_ini(text: str, source: str = "<ini>", units: str | None = None) -> IniJoints:
    """``[TRAJ] LINEAR_UNITS`` and ``HOME_OFFSET``, ``MIN_LIMIT``, ``MAX_LIMIT`` of ``[JOINT_0]`` … ``[JOINT_5]``.

    ``units`` (mm or inch, the user's ``--units``) stands for a missing ``LINEAR_UNITS``: LinuxCNC has no
    default for it, and neither has hexcal; given beside one that differs, it is refused.
    """
    sections: dict[str, dict[str, str]] = {}
    section = None
    for line in text.splitlines():
        if heading := _SECTION.match(line):
            section = sections.setdefault(heading.group(1), {})
        elif (match := _KEY.match(line)) and section is not None:
            section[match.group(1)] = match.group(2)
    if units is not None and units not in UNITS_MM:
        raise MachineFileError(f"--units {units!r}: expected mm or inch")
    stated = sections.get("TRAJ", {}).get("LINEAR_UNITS")
    if stated is None and units is None:
        raise MachineFileError(
            f"{source}: [TRAJ] LINEAR_UNITS is not set: the HAL's and the INI's lengths are in it, and LinuxCNC "
            "has no default for it: add LINEAR_UNITS = mm (or inch) to [TRAJ], or give --units mm|inch"
        )
    unit_name = (stated if stated is not None else units).lower()
    if unit_name not in UNITS_MM:
        raise MachineFileError(f"{source}: [TRAJ] LINEAR_UNITS = {unit_name!r}: expected mm or inch")
    if stated is not None and units is not None and UNITS_MM[unit_name] != UNITS_MM[units]:
        raise MachineFileError(
            f"{source}: [TRAJ] LINEAR_UNITS = {stated} and --units {units} disagree: the INI's is what LinuxCNC "
            "runs; drop --units, or correct the INI"
        )

    def joint_values(key: str, required: bool) -> np.ndarray:
        values = []
        for n in range(6):
            raw = sections.get(f"JOINT_{n}", {}).get(key, None if required else math.nan)  # float(nan): not given
            if raw is None:
                raise MachineFileError(f"{source}: {key} missing for [JOINT_{n}]")
            try:
                values.append(float(raw))
            except ValueError:
                raise MachineFileError(f"{source}: [JOINT_{n}] {key} = {raw!r}: expected a number") from None
        return np.array(values)

    raw_home = sections.get("TRAJ", {}).get("HOME")
    home = None if raw_home is None else _home_pose(raw_home, source)
    return IniJoints(
        UNITS_MM[unit_name],
        joint_values("HOME_OFFSET", True),
        joint_values("MIN_LIMIT", False),
        joint_values("MAX_LIMIT", False),
        home,
        f"[TRAJ] LINEAR_UNITS = {stated}" if stated is not None else f"--units {units}",
    )


def _number_or_nan(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def _home_pose(raw: str, source: str) -> np.ndarray:
    """``[TRAJ] HOME = X Y Z A B C`` → (6,) in machine units and degrees."""
    values = np.array([_number_or_nan(v) for v in raw.split()])
    if values.shape != (6,) or not np.all(np.isfinite(values)):
        raise MachineFileError(f"{source}: [TRAJ] HOME = {raw!r}: expected six numbers X Y Z A B C")
    return values


def stroke_from_limits(joints: IniJoints, source: str) -> tuple[tuple[float, float], list[str]]:
    """The common stroke (mm about each joint's HOME_OFFSET) its limits allow, and what was assumed.

    Limits further from HOME_OFFSET than :data:`LIMIT_FRACTION` of the strut's length there are
    clamped to it (a note says so): a strut cannot shorten to nothing or double.
    """
    if np.any(np.isnan(joints.min_limits)) or np.any(np.isnan(joints.max_limits)):
        return DEFAULT_STROKE, [
            f"{source}: MIN_LIMIT/MAX_LIMIT not given for every joint: stroke assumed {DEFAULT_STROKE} mm"
        ]
    lower = (joints.min_limits - joints.home_offsets) * joints.units
    upper = (joints.max_limits - joints.home_offsets) * joints.units
    if np.any(lower >= 0.0) or np.any(upper <= 0.0):
        raise MachineFileError(
            f"{source}: each joint's MIN_LIMIT < HOME_OFFSET < MAX_LIMIT expected (the encoder's zero inside "
            f"its travel); got lower {np.round(lower, 3).tolist()} and upper {np.round(upper, 3).tolist()} mm"
        )
    notes = []
    reach = LIMIT_FRACTION * joints.home_offsets * joints.units
    if np.any(lower < -reach) or np.any(upper > reach):
        notes.append(
            f"{source}: joint limits beyond ±{LIMIT_FRACTION:.0%} of the strut length at HOME_OFFSET "
            f"(MIN_LIMIT/MAX_LIMIT {joints.min_limits.tolist()}/{joints.max_limits.tolist()}) make no physical "
            f"sense for a strut: clamped to ±{float(reach.min()):.6g} mm"
        )
        lower, upper = np.maximum(lower, -reach), np.minimum(upper, reach)
    stroke = (float(lower.max()), float(upper.min()))
    if np.ptp(lower) > 1e-9 or np.ptp(upper) > 1e-9:
        notes.append(
            f"{source}: the joints' limits differ; the stroke is what every joint allows, "
            f"[{stroke[0]:.4g}, {stroke[1]:.4g}] mm about HOME_OFFSET"
        )
    return stroke, notes


#: A hexapod's base joints lie within this radius (mm) of their centre; beyond, the lengths are in another
#: unit than the configuration says (an inch INI over a HAL in mm makes a 30 m machine).
MAX_BASE_RADIUS = 5000.0
#: The [controller] key that records the configuration's length unit in the machine file: its length in mm
#: (1.0: mm, 25.4: inch), so that an export without --units writes the configuration's own units again.
UNITS_KEY = "linear-units-mm"


@dataclasses.dataclass(frozen=True)
class LinuxcncImport:
    """A configuration read: the machine, the configuration's units (mm or inch) and what is worth a warning.

    :attr:`machine` is what ``hexcal import linuxcnc`` writes: the geometry with the units recorded.
    """

    geometry: Geometry
    units: str
    warnings: tuple[str, ...] = ()

    @property
    def machine(self) -> Geometry:
        """The geometry with the configuration's length unit recorded in its ``[controller]`` table."""
        settings = [(key, value) for key, value in self.geometry.controller if key != UNITS_KEY]
        return dataclasses.replace(self.geometry, controller=(*settings, (UNITS_KEY, UNITS_MM[self.units])))


def recorded_units(geometry: Geometry) -> str | None:
    """The configuration's length unit the machine file recorded at import (mm or inch), or None."""
    recorded = dict(geometry.controller).get(UNITS_KEY)
    names = {UNITS_MM[name]: name for name in ("mm", "inch")}
    if recorded is None or recorded in names:
        return names.get(recorded)
    raise MachineFileError(
        f"[controller] {UNITS_KEY} = {recorded!r}: expected 1.0 (mm) or 25.4 (inch), the configuration's length unit"
    )


def import_hal(
    hal: str | Path,
    ini: str | Path | None = None,
    *,
    name: str | None = None,
    probe: tuple[float, float, float] = (0.0, 0.0, 0.0),
    offsets: np.ndarray | None = None,
    stroke: tuple[float, float] = DEFAULT_STROKE,
    units: str | None = None,
) -> Geometry:
    """A hexcal machine from a genhexkins HAL file (and the INI's HOME_OFFSETs, or ``offsets``).

    The base joints are taken as {W} coordinates (B1 becomes the base origin),
    the platform joints are re-expressed in hexcal's canonical {P}; the INI's
    ``[TRAJ] HOME`` becomes the machine's reference pose (its assembly mode:
    a platform standing above its base as well as hanging); the machine's
    notes say what changed. :func:`read_configuration` also gives the units and
    the warnings (the machine file ``hexcal import`` writes records the units).
    """
    return read_configuration(hal, ini, name=name, probe=probe, offsets=offsets, stroke=stroke, units=units).geometry


def read_configuration(
    hal: str | Path,
    ini: str | Path | None = None,
    *,
    name: str | None = None,
    probe: tuple[float, float, float] = (0.0, 0.0, 0.0),
    offsets: np.ndarray | None = None,
    stroke: tuple[float, float] = DEFAULT_STROKE,
    units: str | None = None,
) -> LinuxcncImport:
    """:func:`import_hal`, with the configuration's units and the warnings.

    ``units`` (mm or inch) stands for an INI without ``[TRAJ] LINEAR_UNITS`` (refused without either);
    with ``offsets`` (mm) instead of an INI it is the HAL's unit (default mm).

    Raises
    ------
    MachineFileError
        Naming the file and what is wrong: besides :func:`parse_hal`'s and :func:`parse_ini`'s, a machine
        whose base is beyond :data:`MAX_BASE_RADIUS` in the units given (the HAL's numbers in another unit).
    """
    hal = Path(hal)
    parsed = parse_hal(hal.read_text(encoding="utf-8"), str(hal))
    notes: list[str] = []
    reference = None
    if offsets is None:
        if ini is None:
            raise MachineFileError(
                f"{hal}: the leg offsets are not in a HAL file: give the INI file (HOME_OFFSET "
                "of each [JOINT_n]) or the offsets"
            )
        joints = parse_ini(Path(ini).read_text(encoding="utf-8"), str(ini), units)
        scale, said = joints.units, f"{ini}'s {joints.units_from}"
    else:
        if units is not None and units not in UNITS_MM:
            raise MachineFileError(f"--units {units!r}: expected mm or inch")
        scale, said = UNITS_MM[units or "mm"], f"--units {units or 'mm'}"
    unit_name = "inch" if scale != 1.0 else "mm"
    _check_size(parsed.base * scale, hal, ini, unit_name, said)
    if offsets is None:
        if scale != 1.0:  # the HAL's joint coordinates are in the same machine units
            notes.append(f"{ini}: LINEAR_UNITS inch: every length converted to mm (× 25.4)")
        offsets = joints.home_offsets * scale
        stroke, assumed = stroke_from_limits(joints, str(ini))
        notes += assumed
        if joints.home is not None:  # the controller's home: the assembly mode the machine runs in
            reference = np.r_[np.deg2rad(joints.home[3:]), joints.home[:3] * scale]
    base, platform = parsed.base * scale, parsed.platform * scale
    z_offsets = {key: value * scale for key, value in parsed.z_offsets.items() if value != 0.0}
    if z_offsets:  # as genhexkins does: added to the Z coordinate of every joint, base and platform
        shift = np.array([0.0, 0.0, sum(z_offsets.values())])
        base, platform = base + shift, platform + shift
        notes.append(
            f"{hal}: {', '.join(f'{k} {v:g} mm' for k, v in z_offsets.items())} added to every joint's Z, as "
            "genhexkins does (the controlled point and the world's origin move along Z); the export writes "
            "the joints and the offsets apart again"
        )
    try:
        arrays = (base, platform, offsets, stroke, np.zeros(3), np.asarray(probe, dtype=float))
        geometry = Geometry.from_joints(name or hal.stem, *arrays, reference_pose=reference)
    except MachineFileError:
        raise
    except HexcalError as error:  # the joints or the home pose as the configuration gives them
        raise MachineFileError(
            f"{hal}{f' and {ini}' if ini else ''}: {str(error).removeprefix('Geometry: ')}"
        ) from None
    if reference is not None:
        notes.append(f"{ini}: [TRAJ] HOME is the reference pose: the platform is {geometry.assembly}")
    if z_offsets or notes:
        geometry = dataclasses.replace(
            geometry, controller=tuple(z_offsets.items()) or geometry.controller, notes=(*geometry.notes, *notes)
        )
    return LinuxcncImport(geometry, unit_name, parsed.warnings)


def _check_size(base: np.ndarray, hal: Path, ini: str | Path | None, units: str, said: str) -> None:
    """Refuse base joints (6, 3), mm, spread beyond :data:`MAX_BASE_RADIUS`: the HAL's numbers are in another unit."""
    radius = float(np.linalg.norm(base - base.mean(axis=0), axis=1).max())
    if radius <= MAX_BASE_RADIUS:
        return
    files = f"{hal} and {ini}" if ini is not None else str(hal)
    other = "mm" if units == "inch" else "a smaller unit"
    raise MachineFileError(
        f"{files}: read in {units} ({said}), the base joints lie up to {radius / 1000:.1f} m from their centre: "
        f"no hexapod's base is over {MAX_BASE_RADIUS / 1000:g} m in radius. The HAL's numbers look like {other}: "
        f"if the configuration is in mm, say LINEAR_UNITS = mm (its HOME_OFFSETs and limits are then mm too); "
        f"if it is in {units}, give {hal.name}'s joints in {units}"
    )


#: A tool point this close (mm) to the platform frame's Z axis is on it: a tool offset reaches it.
ON_AXIS = 1e-6
#: Where LinuxCNC's controlled point is in an export: the platform frame's origin, or the probe ball.
CONTROLLED_POINTS = ("frame", "probe")
#: What an export's platform joints are given in, by (controlled point, the machine has a user frame).
_FRAME_TEXT = {
    ("probe", True): (
        "the configuration's platform frame, its origin moved to the probe ball (--controlled-point probe)"
    ),
    ("probe", False): "hexcal's platform axes {P}, the origin at the probe ball (--controlled-point probe)",
    ("frame", True): "the configuration's own platform frame (kept from its import)",
    ("frame", False): "hexcal's platform frame {P} (origin P1, X toward P2, P6 in the X-Y plane)",
}


def controlled_at_probe(geometry: Geometry) -> Geometry:
    """``geometry`` with its user frame's origin moved to the probe ball, axes kept: exported so, the platform
    joints are relative to the tool point and LinuxCNC's X Y Z are the tool point's."""
    frame = np.eye(4) if geometry.user_frame is None else np.array(geometry.user_frame, dtype=float)
    frame[:3, 3] = geometry.probe_ball
    return dataclasses.replace(geometry, user_frame=frame)


def tool_point_advice(geometry: Geometry, units: str = "mm") -> str:
    """What makes the probe/tool point LinuxCNC's controlled point, as genhexkins allows it.

    genhexkins' ``tool-offset`` is added to every joint's Z: it moves the controlled point along the
    platform frame's Z only. A tool point off that axis needs the platform joints relative to it
    (:func:`controlled_at_probe`, ``export --controlled-point probe``).
    """
    tool = user_point(geometry, geometry.probe_ball)
    shown = f"{np.round(tool / UNITS_MM[units], 6).tolist()} {units}"
    if np.linalg.norm(tool) <= ON_AXIS:
        return "The probe/tool point is the controlled point (the platform frame's origin)."
    if np.hypot(tool[0], tool[1]) <= ON_AXIS:
        return (
            f"The probe/tool point is at {shown} in that frame, on its Z axis: a tool offset of "
            f"{-tool[2] / UNITS_MM[units]:.6g} {units} along the platform's Z (genhexkins.tool-offset, added to what "
            "it holds; LinuxCNC's G43 where motion.tooloffset.z is netted to it) makes it the controlled point."
        )
    return (
        f"The probe/tool point is at {shown} in that frame, off its Z axis: genhexkins' tool-offset moves the "
        "controlled point along the platform's Z only and cannot reach it. To command the tool point, export with "
        "--controlled-point probe (the platform joints relative to it, [TRAJ] HOME its pose); as written, "
        "LinuxCNC's X Y Z are the platform frame origin's."
    )


def export_hal(
    geometry: Geometry, source: str = "", run: str = "", units: str | None = None, controlled_point: str = "frame"
) -> tuple[str, str]:
    """HAL snippet and INI snippet for ``geometry`` (see the module's notes on frames), in ``units`` (mm or inch).

    ``units`` defaults to the configuration's the machine file recorded at import (:func:`recorded_units`),
    else mm. ``controlled_point`` ``"probe"`` writes the platform joints relative to the probe ball
    (:func:`controlled_at_probe`), ``"frame"`` in the platform frame kept from the import.
    """
    units = units or recorded_units(geometry) or "mm"
    if units not in ("mm", "inch"):
        raise MachineFileError(f"units: expected mm or inch (the configuration's [TRAJ] LINEAR_UNITS), got {units!r}")
    if controlled_point not in CONTROLLED_POINTS:
        raise MachineFileError(f"controlled point: expected frame or probe, got {controlled_point!r}")
    frame = _FRAME_TEXT[controlled_point, geometry.user_frame is not None]
    if controlled_point == "probe":
        geometry = controlled_at_probe(geometry)
    scale = 1.0 / UNITS_MM[units]
    lines = [
        f"# genhexkins parameters written by hexcal from machine '{geometry.name}'",
        f"# machine file: {source or '(in memory)'}" + (f"; run: {run}" if run else ""),
        f"# written {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M UTC}. Units: {units} "
        f"(the INI's [TRAJ] LINEAR_UNITS must be {units}). Include this file from your HAL configuration.",
        "# Base joints: hexcal's table frame {W} (LinuxCNC's world = the table frame).",
        f"# Platform joints: {frame}.",
        "# Poses: X Y Z of that frame's origin (the controlled point), A B C roll-pitch-yaw in degrees,",
        "# R = Rz(C)*Ry(B)*Rx(A) (hexcal's angles in rad).",
        *(f"# {line}" for line in textwrap.wrap(tool_point_advice(geometry, units), 110)),
    ]
    z_offsets = {key: value for key, value in geometry.controller if key in Z_OFFSETS}
    shift = np.array([0.0, 0.0, sum(z_offsets.values())])
    platform = user_point(geometry, geometry.platform_joints)  # in the user's platform frame
    for part, joints in (("base", geometry.base_joints_world), ("platform", platform)):
        for n, joint in enumerate(joints - shift):
            for axis, value in zip("xyz", joint, strict=True):
                lines.append(f"setp genhexkins.{part}.{n}.{axis} {float(value) * scale!r}")
    lines += [f"setp genhexkins.{key} {float(value) * scale!r}" for key, value in z_offsets.items()]
    ini = [
        f"# Leg offsets of '{geometry.name}' (hexcal q_off): strut length at encoder zero, {units}.",
        "# genhexkins joints are absolute strut lengths: with the home switch at encoder zero,",
        "# HOME_OFFSET is that length. Stroke (encoder range): "
        f"[{geometry.stroke[0] * scale:g}, {geometry.stroke[1] * scale:g}] {units} from it.",
        "[TRAJ]",
        f"LINEAR_UNITS = {units}",
        "# HOME: this machine's pose with every joint at its HOME (= HOME_OFFSET, the encoders' zero): X Y Z of",
        "# the platform frame's origin and A B C in degrees; recomputed for this calibration (it moves with it).",
        *home_moved_note(geometry, units),
        "HOME = " + " ".join(repr(float(v)) for v in linuxcnc_pose(geometry, geometry.home_pose, units)),
        "",
    ]
    play, tables = geometry.play_compensation, geometry.screw_compensation is not None  # compensation_files
    if tables:
        ini[-1:-1] = SCREW_NOTE
        table = geometry.screw_table
        if table.periodic:
            entries, left = len(table.knots) + 2, table.table_residual()
            ini[-1:-1] = [
                f"# The screws' periodic error is in the tables too: {entries} entries per joint, whose linear",
                f"# interpolation leaves at most {left * 1e3:.3g} µm of it on a joint.",
            ]
    elif play is not None:
        ini[-1:-1] = PLAY_NOTE
    for n, offset in enumerate(geometry.leg_offsets):
        if tables:
            compensation = [f"COMP_FILE = {comp_file_name(n)}", "COMP_FILE_TYPE = 1"]
        else:
            compensation = [] if play is None else [f"BACKLASH = {float(play[n]) * scale!r}"]
        ini += [
            f"[JOINT_{n}]",
            f"HOME_OFFSET = {float(offset) * scale!r}",
            f"HOME = {float(offset) * scale!r}",
            f"MIN_LIMIT = {float(offset + geometry.stroke[0]) * scale!r}",
            f"MAX_LIMIT = {float(offset + geometry.stroke[1]) * scale!r}",
            *compensation,
            "",
        ]
    return "\n".join(lines) + "\n", "\n".join(ini)


#: Where the rows beyond the joint's limits stand, mm from them (they hold the trims at encoder zero).
COMP_MARGIN_MM = 1.0


def comp_file_name(joint: int) -> str:
    """The compensation table of ``[JOINT_n]`` (0-based ``joint``), beside the INI snippet."""
    return f"joint-{joint}.comp"


def compensation_files(geometry: Geometry, units: str = "mm") -> dict[str, str]:
    """Each joint's ``COMP_FILE`` (``COMP_FILE_TYPE = 1``: nominal position, forward trim, reverse trim, in
    ``units``) where the machine's controller compensates the screws (:attr:`Geometry.screw_compensation`);
    empty where it does not.

    LinuxCNC commands a joint at J to its motor at J + trim(J), the trim interpolated linearly between entries,
    the forward one moving positive (its ``compute_screw_comp``). The screw's: a leg extended e = J − q_off from
    encoder zero (the joint's HOME_OFFSET) is commanded the motor that puts its nut at e (e / (1 + s) for the
    lead alone; with the periodic error, as many entries as LinuxCNC's 256 hold: :meth:`ScrewCompensation.tabled`,
    whose ``table_residual`` says what the interpolation leaves); the play (``[controller] backlash1…6``,
    which a joint with a table no longer takes from ``BACKLASH``) adds half of it forward and takes half off in
    reverse, as ``BACKLASH`` does, so homing with a positive latch keeps the calibrated datum (LinuxCNC sets the
    joint's coarse position at the switch's first trip, then latches where the trims are the home's). It applies
    the table before homing too: the rows :data:`COMP_MARGIN_MM` beyond the limits hold the trims at encoder
    zero, so the correction an unhomed joint (counting from 0, below the table) meets does not jump there.
    """
    table = geometry.screw_table
    if table is None:
        return {}
    scale = 1.0 / UNITS_MM[units]
    play = geometry.play_compensation if geometry.play_compensation is not None else np.zeros(6)
    lower, upper = geometry.stroke
    # beyond the limits, the trims at encoder zero: LinuxCNC compensates before homing too, the joint counting from
    # 0 (below the table while the strut's shortest length exceeds its stroke), and the correction does not jump
    # when homing sets its coarse position
    extensions = np.r_[lower - COMP_MARGIN_MM, table.knots, upper + COMP_MARGIN_MM]
    within = (extensions >= lower) & (extensions <= upper)
    trims = np.where(within[:, None], table.motor(extensions[:, None]) - extensions[:, None], 0.0)  # (entries, 6) mm
    files = {}
    for n, (offset, lost) in enumerate(zip(geometry.leg_offsets, play, strict=True)):
        trim = trims[:, n]
        rows = [
            " ".join(repr(float(value) * scale) for value in (offset + e, t + lost / 2, t - lost / 2))
            for e, t in zip(extensions, trim, strict=True)
        ]
        files[comp_file_name(n)] = "\n".join(rows) + "\n"
    return files


#: What the INI snippet says of the compensation tables (LinuxCNC 2.9 usrmotintf.cc, control.c; conventions §17).
SCREW_NOTE = [
    "# COMP_FILE: each leg's screw compensation as calibrated (the fit estimated each leg's lead or periodic error),",
    "# with its play as the forward and reverse trims' difference (a joint with a COMP_FILE ignores BACKLASH). The",
    "# accuracy statement holds with these tables loaded. Copy the joint-N.comp files beside your INI file (a",
    "# relative COMP_FILE is read from the configuration's folder); the HOME_OFFSETs hold when the home switch",
    "# latches moving positive (HOME_LATCH_VEL > 0), as with BACKLASH. Measure a calibration without the tables",
    "# (no COMP_FILE, BACKLASH = 0), so that the fit sees the screws as they are.",
]


#: What the INI snippet says of the play compensation (LinuxCNC 2.9 control.c and homing.c, conventions §17).
PLAY_NOTE = [
    "# BACKLASH: each leg's lost motion as calibrated (measured with BACKLASH = 0). LinuxCNC adds half of it",
    "# moving up and takes half off moving down; the HOME_OFFSETs hold the extending approach when the home",
    "# switch latches moving positive (HOME_LATCH_VEL > 0). With HOME_LATCH_VEL < 0 add each joint's",
    "# BACKLASH to its HOME_OFFSET and HOME; with index homing (HOME_USE_INDEX) add half of it.",
    "# A joint with a COMP_FILE ignores BACKLASH: put the play in the table's forward and reverse trims.",
]


#: [TRAJ] HOME counts as moved beyond this (mm, and deg for the angles).
HOME_MOVED = 1e-3


def home_moved_note(geometry: Geometry, units: str = "mm") -> list[str]:
    """INI comment lines saying how far [TRAJ] HOME moved from the configuration's (its reference pose), if at all.

    The reference pose is the configuration's [TRAJ] HOME as imported; a calibration changes the joints, so the
    pose with every joint at HOME is another one, and LinuxCNC must be told.
    """
    if geometry.reference_pose is None:
        return []
    before = linuxcnc_pose(geometry, geometry.reference_pose, units)
    after = linuxcnc_pose(geometry, geometry.home_pose, units)
    shift, turn = after[:3] - before[:3], after[3:] - before[3:]
    if np.abs(shift).max() * UNITS_MM[units] < HOME_MOVED and np.abs(turn).max() < HOME_MOVED:
        return []
    return [
        f"# NOTE: [TRAJ] HOME moved from the configuration's ({' '.join(f'{v:.6g}' for v in before)}): by "
        f"{' '.join(f'{v:+.6g}' for v in shift)} {units} and {' '.join(f'{v:+.6g}' for v in turn)} deg",
    ]


def user_point(geometry: Geometry, points: np.ndarray) -> np.ndarray:
    """Points (..., 3) of {P}, mm, in the user's platform frame."""
    points = np.asarray(points, dtype=float)
    if geometry.user_frame is None:
        return points
    return (points - geometry.user_frame[:3, 3]) @ geometry.user_frame[:3, :3]


def linuxcnc_pose(geometry: Geometry, poses: np.ndarray, units: str = "mm") -> np.ndarray:
    """Poses (..., 6) of {P} in {W} (rad, mm) → LinuxCNC's X Y Z A B C of the user's platform frame (units, deg)."""
    poses = np.asarray(poses, dtype=float)
    if geometry.user_frame is not None:
        poses = pose_of_attached_frame(poses, geometry.user_frame[:3, :3], geometry.user_frame[:3, 3])
    converted = hexcal_pose_to_linuxcnc(poses)
    converted[..., :3] /= UNITS_MM[units]
    return converted


def genhexkins_inverse(base: np.ndarray, platform: np.ndarray, pose: np.ndarray, z_offset: float = 0.0) -> np.ndarray:
    """Strut lengths (…, 6) as genhexkins' documentation defines them, for poses (…, 6) = X, Y, Z, A, B, C (deg).

    ``z_offset``: spindle-offset + tool-offset, added to the Z coordinate of every joint.
    """
    pose = np.asarray(pose, dtype=float)
    shift = np.array([0.0, 0.0, float(z_offset)])
    base, platform = np.asarray(base, dtype=float) + shift, np.asarray(platform, dtype=float) + shift
    R = rotation_matrix(np.deg2rad(pose[..., 3:]))
    return np.linalg.norm(pose[..., None, :3] + np.einsum("...jk,ik->...ij", R, platform) - base, axis=-1)


def hexcal_pose_to_linuxcnc(pose: np.ndarray) -> np.ndarray:
    """(Ω_x, Ω_y, Ω_z rad, P_x, P_y, P_z mm) → (X, Y, Z mm, A, B, C degrees)."""
    pose = np.asarray(pose, dtype=float)
    return np.concatenate([pose[..., 3:], np.degrees(pose[..., :3])], axis=-1)
