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

Frames: hexcal writes the base joints in its table frame {W} (LinuxCNC's world
is then the table frame, poses are the same numbers) and the platform joints in
its canonical {P} (LinuxCNC's platform frame; the controlled point is its origin
P1 unless a tool offset moves it along the platform's Z).
"""

from __future__ import annotations

import datetime
import re
from pathlib import Path

import numpy as np

from .geometry import Geometry, MachineFileError
from .rotation import rotation_matrix

_SETP = re.compile(r"^\s*setp\s+(genhexkins\.(base|platform)\.([0-5])\.([xyz]))\s+(\S+)\s*(#.*)?$")
_HOME = re.compile(r"^\s*HOME_OFFSET\s*=\s*(\S+)")
_JOINT = re.compile(r"^\s*\[JOINT_([0-5])\]\s*$")
DEFAULT_STROKE = (-150.0, 150.0)


def parse_hal(text: str, source: str = "<hal>") -> tuple[np.ndarray, np.ndarray]:
    """Base and platform joints (6, 3) from ``setp genhexkins…`` lines.

    Raises
    ------
    MachineFileError
        Naming the missing or malformed parameter.
    """
    found: dict[str, float] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        match = _SETP.match(line)
        if not match:
            continue
        try:
            found[match.group(1)] = float(match.group(5))
        except ValueError:
            raise MachineFileError(
                f"{source}:{number}: {match.group(1)}: expected a number, got {match.group(5)!r}"
            ) from None
    joints = {}
    for part in ("base", "platform"):
        values = np.empty((6, 3))
        for n in range(6):
            for k, axis in enumerate("xyz"):
                key = f"genhexkins.{part}.{n}.{axis}"
                if key not in found:
                    raise MachineFileError(
                        f"{source}: {key} is missing (expected setp lines for "
                        f"genhexkins.{{base,platform}}.0..5.{{x,y,z}})"
                    )
                values[n, k] = found[key]
        joints[part] = values
    return joints["base"], joints["platform"]


def parse_home_offsets(text: str, source: str = "<ini>") -> np.ndarray:
    """``HOME_OFFSET`` of ``[JOINT_0]`` … ``[JOINT_5]`` (the strut lengths at encoder zero), mm."""
    offsets: dict[int, float] = {}
    joint = None
    for line in text.splitlines():
        section = _JOINT.match(line)
        if section:
            joint = int(section.group(1))
            continue
        if line.strip().startswith("["):
            joint = None
        match = _HOME.match(line)
        if match and joint is not None:
            offsets[joint] = float(match.group(1))
    missing = [n for n in range(6) if n not in offsets]
    if missing:
        raise MachineFileError(f"{source}: HOME_OFFSET missing for [JOINT_{missing[0]}] (and {len(missing) - 1} more)")
    return np.array([offsets[n] for n in range(6)])


def import_hal(
    hal: str | Path,
    ini: str | Path | None = None,
    *,
    name: str | None = None,
    probe: tuple[float, float, float] = (0.0, 0.0, 0.0),
    offsets: np.ndarray | None = None,
    stroke: tuple[float, float] = DEFAULT_STROKE,
) -> Geometry:
    """A hexcal machine from a genhexkins HAL file (and the INI's HOME_OFFSETs, or ``offsets``).

    The base joints are taken as {W} coordinates (B1 becomes the base origin),
    the platform joints are re-expressed in hexcal's canonical {P}; the
    machine's notes say what changed.
    """
    hal = Path(hal)
    base, platform = parse_hal(hal.read_text(encoding="utf-8"), str(hal))
    if offsets is None:
        if ini is None:
            raise MachineFileError(
                f"{hal}: the leg offsets are not in a HAL file: give the INI file (HOME_OFFSET "
                "of each [JOINT_n]) or the offsets"
            )
        offsets = parse_home_offsets(Path(ini).read_text(encoding="utf-8"), str(ini))
    geometry = Geometry.from_joints(
        name or hal.stem, base, platform, offsets, stroke, np.zeros(3), np.asarray(probe, dtype=float)
    )
    return geometry


def export_hal(geometry: Geometry, source: str = "", run: str = "") -> tuple[str, str]:
    """HAL snippet and INI snippet for ``geometry`` (see the module's notes on frames)."""
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    header = [
        f"# genhexkins parameters written by hexcal from machine '{geometry.name}'",
        f"# machine file: {source or '(in memory)'}" + (f"; run: {run}" if run else ""),
        f"# written {stamp}. Units: mm. Include this file from your HAL configuration.",
        "# Base joints: hexcal's table frame {W} (LinuxCNC's world = the table frame).",
        "# Platform joints: hexcal's platform frame {P} (origin P1, X toward P2, P6 in the X-Y plane).",
        "# Poses: X Y Z of P1, A B C roll-pitch-yaw in degrees, R = Rz(C)*Ry(B)*Rx(A) (hexcal's angles in rad).",
        f"# The probe/tool point is at {np.round(geometry.probe_ball, 4).tolist()} mm in {{P}}: "
        "use a tool offset for it.",
    ]
    lines = list(header)
    for part, joints in (("base", geometry.base_joints_world), ("platform", geometry.platform_joints)):
        for n, joint in enumerate(joints):
            for axis, value in zip("xyz", joint, strict=True):
                lines.append(f"setp genhexkins.{part}.{n}.{axis} {float(value)!r}")
    ini = [
        f"# Leg offsets of '{geometry.name}' (hexcal q_off): strut length at encoder zero, mm.",
        "# genhexkins joints are absolute strut lengths: with the home switch at encoder zero,",
        "# HOME_OFFSET is that length. Stroke (encoder range): "
        f"[{geometry.stroke[0]:g}, {geometry.stroke[1]:g}] mm from it.",
    ]
    for n, offset in enumerate(geometry.leg_offsets):
        ini += [
            f"[JOINT_{n}]",
            f"HOME_OFFSET = {float(offset)!r}",
            f"MIN_LIMIT = {float(offset + geometry.stroke[0])!r}",
            f"MAX_LIMIT = {float(offset + geometry.stroke[1])!r}",
            "",
        ]
    return "\n".join(lines) + "\n", "\n".join(ini)


def genhexkins_inverse(base: np.ndarray, platform: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Strut lengths (…, 6) as genhexkins computes them, for poses (…, 6) = X, Y, Z mm, A, B, C degrees."""
    pose = np.asarray(pose, dtype=float)
    R = rotation_matrix(np.deg2rad(pose[..., 3:]))
    legs = pose[..., None, :3] + np.einsum("...jk,ik->...ij", R, platform) - base
    return np.linalg.norm(legs, axis=-1)


def hexcal_pose_to_linuxcnc(pose: np.ndarray) -> np.ndarray:
    """(Ω_x, Ω_y, Ω_z rad, P_x, P_y, P_z mm) → (X, Y, Z mm, A, B, C degrees)."""
    pose = np.asarray(pose, dtype=float)
    return np.concatenate([pose[..., 3:], np.degrees(pose[..., :3])], axis=-1)


__all__ = ["export_hal", "genhexkins_inverse", "hexcal_pose_to_linuxcnc", "import_hal", "parse_hal"]
