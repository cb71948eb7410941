"""Machine geometry: joint centres, leg offsets, frames, and the parameter vector ρ.

A :class:`Geometry` is one machine in the frames of conventions §2: base joints B_i
in {B} (origin at B_1, orientation of {W}), platform joints P_i in the
canonical {P} (origin P_1, X_P toward P_2, P_6 in the X_P–Y_P plane), the base
origin ᵂB_1 in the table frame {W}, leg lengths at encoder zero q_off,i, the
single indicator's contact ball ᴾP_E and, optionally, the three indicator balls
of the C3 set-up. Every length is in mm.

The parameter vector ρ has 36 entries (39 with the probe ball) with stable names::

    q_off1..q_off6, B2x, B2y, B2z, ..., B6z, P2x, P3x, P3y, P3z, ..., P5z,
    P6x, P6y, W_B1x, W_B1y, W_B1z, PEx, PEy, PEz
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np

from calib import _toml
from calib.errors import HexcalError
from calib.files import write_text_atomic

logger = logging.getLogger(__name__)

N_LEGS = 6

#: The platform joints that define {P} by default (0-based): X_P from P1 toward P2, P6 in the X_P–Y_P plane.
DEFAULT_FRAME_JOINTS = (1, 5)

# (name, field, flat index into the field's array) of every coordinate a parameter can name
_SLOTS: list[tuple[str, str, int]] = []
_SLOTS += [(f"q_off{i + 1}", "leg_offsets", i) for i in range(N_LEGS)]
_SLOTS += [(f"B{i + 1}{a}", "base_joints", 3 * i + k) for i in range(1, 6) for k, a in enumerate("xyz")]
_SLOTS += [(f"P{i + 1}{a}", "platform_joints", 3 * i + k) for i in range(6) for k, a in enumerate("xyz")]
_SLOTS += [(f"W_B1{a}", "base_origin", k) for k, a in enumerate("xyz")]
_SLOTS += [(f"PE{a}", "probe_ball", k) for k, a in enumerate("xyz")]
#: Every name a parameter can have (the platform's coordinates all: which are the frame's zeros depends on
#: the machine's frame joints), in a fixed order.
ALL_PARAMETER_NAMES: tuple[str, ...] = tuple(name for name, _, _ in _SLOTS)


@functools.cache
def parameter_names_for(frame_joints: tuple[int, int] = DEFAULT_FRAME_JOINTS) -> tuple[str, ...]:
    """The 39 parameter names of a machine whose {P} is defined by P1 and the joints ``frame_joints``
    (0-based: X_P toward the first, the second in the X_P–Y_P plane): their zeros left out."""
    toward, plane = frame_joints
    platform = []
    for i in range(1, N_LEGS):
        axes = "x" if i == toward else "xy" if i == plane else "xyz"
        platform += [f"P{i + 1}{a}" for a in axes]
    return (
        *(f"q_off{i + 1}" for i in range(N_LEGS)),
        *(f"B{i + 1}{a}" for i in range(1, 6) for a in "xyz"),
        *platform,
        *(f"W_B1{a}" for a in "xyz"),
        *(f"PE{a}" for a in "xyz"),
    )


#: Names of the 39 parameters of a machine with the default frame joints, in the order of ρ (the first 36 are
#: the kinematic ones).
PARAMETER_NAMES: tuple[str, ...] = parameter_names_for()
#: The 36 kinematic parameters (conventions §3), without the probe ball.
KINEMATIC_PARAMETERS: tuple[str, ...] = PARAMETER_NAMES[:36]
#: The probe ball's position in {P}: parameters only under the single-indicator set-up (C1).
PROBE_PARAMETERS: tuple[str, ...] = PARAMETER_NAMES[36:]
_SLOT_OF = {name: (field, index) for name, field, index in _SLOTS}

#: Default radius of the three-indicator circle about the platform centre, mm (conventions §6).
DEFAULT_INDICATOR_RADIUS = 150.0
#: Joints closer than this are taken as coincident, mm.
COINCIDENT_JOINT_DISTANCE = 1e-3
#: Coordinates smaller than this count as the zeros of the canonical frames, mm.
CANONICAL_TOLERANCE = 1e-9

_TOP_LEVEL = {
    "name",
    "description",
    "base",
    "platform",
    "legs",
    "world",
    "probe",
    "indicators",
    "assembly",
    "controller",
}
#: Legs whose vertical component at the reference pose is below this fraction of their length are too level to
#: tell the assembly mode.
LEVEL_LEG_FRACTION = 1e-3
#: The assembly mode without a reference pose: the default machine hangs from its base (conventions §2).
HANGING = (-1.0,) * 6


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


class _Problems:
    """Collects every problem of a machine file, so that one reading reports them all."""

    def __init__(self) -> None:
        self.found: list[str] = []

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


_INDEX_OF = {name: k for k, name in enumerate(ALL_PARAMETER_NAMES)}


def parameter_index(names: Sequence[str]) -> np.ndarray:
    """Indices of parameter ``names`` in :data:`ALL_PARAMETER_NAMES`.

    Raises
    ------
    ValueError
        If a name is unknown.
    """
    unknown = [name for name in names if name not in _INDEX_OF]
    if unknown:
        raise HexcalError(
            f"unknown parameter name(s) {unknown}; expected names from {PARAMETER_NAMES[0]}, "
            f"{PARAMETER_NAMES[1]}, …, {PARAMETER_NAMES[-1]}"
        )
    return np.array([_INDEX_OF[name] for name in names], dtype=int)


def _readonly(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


def _canonical_platform_frame(platform: np.ndarray, frame_joints: tuple[int, int] = DEFAULT_FRAME_JOINTS) -> np.ndarray:
    """Rotation whose columns are X_P, Y_P, Z_P of the canonical {P}, in the input frame.

    X_P points from P_1 toward the first of ``frame_joints`` and the second lies in the
    X_P–Y_P plane. Of the two such frames, the one whose Z_P agrees with the input's z
    axis is taken, so that a platform written "up" stays up.
    """
    toward, plane = frame_joints
    x_axis = platform[toward] - platform[0]
    x_axis /= np.linalg.norm(x_axis)
    normal = np.cross(x_axis, platform[plane] - platform[0])
    length = np.linalg.norm(normal)
    if length < COINCIDENT_JOINT_DISTANCE:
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
        length = np.linalg.norm(axis)
        if length < COINCIDENT_JOINT_DISTANCE:
            return 0.0
        return float(np.linalg.norm(np.cross(axis / length, platform[plane] - platform[0])))

    if spread(*DEFAULT_FRAME_JOINTS) >= COINCIDENT_JOINT_DISTANCE:
        return DEFAULT_FRAME_JOINTS
    for toward in range(1, N_LEGS):
        if np.linalg.norm(platform[toward] - platform[0]) < COINCIDENT_JOINT_DISTANCE:
            continue
        for plane in range(N_LEGS - 1, 0, -1):
            if plane != toward and spread(toward, plane) >= COINCIDENT_JOINT_DISTANCE:
                return toward, plane
    raise MachineFileError("platform.joints: every joint lies on one line through P1: the platform frame is undefined")


@dataclasses.dataclass(frozen=True, eq=False)
class Geometry:
    """One hexapod machine in the frames of conventions §2 (immutable, mm).

    Parameters
    ----------
    name : str
        Machine name.
    base_joints : (6, 3) array_like, mm, in {B}
        Ball-joint centres B_i; B_1 must be the origin.
    platform_joints : (6, 3) array_like, mm, in {P}
        Universal-joint centres P_i in the canonical {P}: P_1 = 0,
        P_2y = P_2z = 0, P_6z = 0. Use :meth:`from_joints` for joints in any frame.
    leg_offsets : (6,) array_like, mm
        q_off,i, the leg length at encoder zero.
    stroke : (2,) array_like, mm
        Encoder range [lower, upper] of every leg.
    base_origin : (3,) array_like, mm, in {W}
        ᵂB_1, the base origin seen from the table frame.
    probe_ball : (3,) array_like, mm, in {P}
        ᴾP_E, the single indicator's contact ball (C1).
    indicator_balls : (3, 3) array_like or None, mm, in {P}
        The three-indicator set-up's balls (C3, not calibration parameters).
        ``None``: the default of conventions §6, fixed at construction: on a 150 mm
        radius circle about the platform centre, 120° apart (the first on the
        +X_P side), at the probe ball's height.
    notes : tuple of str
        What the loader changed to reach the canonical frames.
    reference_pose : (6,) array_like or None, rad and mm
        A pose of {P} in {W} on the machine's assembly mode (the controller's home): each
        leg keeps the side of its base joint it has there (:attr:`leg_signs`), and the
        forward kinematics follow that branch. ``None``: the platform hangs below the base.
    user_frame : (4, 4) array_like or None
        ᴾT_U, the platform frame the user gave {U} (a LinuxCNC configuration's, whose origin
        is its controlled point) in the canonical {P}: a point u of {U} is R·u + t in {P}.
        Kept so that exports speak the user's frames; ``None``: {U} is {P}.
    controller : tuple of (str, float)
        Settings of the controller's kinematics already folded into the joints, mm (a LinuxCNC
        configuration's ``spindle-offset``, ``tool-offset``), kept to write the configuration
        back; hexcal's kinematics do not use them.
    frame_joints : (int, int)
        The platform joints (0-based) that define {P} with P1: X_P toward the first, the
        second in the X_P–Y_P plane — P2 and P6 unless a 3-3 machine's pairs forbid them
        (:func:`choose_frame_joints`); they decide which coordinates are the frame's zeros
        and so the names of the parameters (:attr:`parameter_names`).
    tied : bool
        Legs that share a joint (:func:`shared_joints`) end on one point: the later joint of
        each pair follows the first, and has no parameters of its own (:meth:`with_shared_joints_tied`).

    Examples
    --------
    >>> g = Geometry.load("pmc-design")
    >>> g.parameters().shape
    (39,)
    >>> Geometry.from_parameters(g.parameters(), g) == g
    True
    """

    name: str
    base_joints: np.ndarray
    platform_joints: np.ndarray
    leg_offsets: np.ndarray
    stroke: np.ndarray
    base_origin: np.ndarray
    probe_ball: np.ndarray
    indicator_balls: np.ndarray | None = None
    notes: tuple[str, ...] = ()
    reference_pose: np.ndarray | None = None
    user_frame: np.ndarray | None = None
    controller: tuple[tuple[str, float], ...] = ()
    frame_joints: tuple[int, int] = DEFAULT_FRAME_JOINTS
    tied: bool = False

    def __post_init__(self) -> None:
        if self.indicator_balls is None:
            object.__setattr__(self, "indicator_balls", _default_indicator_balls(self))
        shapes = {
            "base_joints": (N_LEGS, 3),
            "platform_joints": (N_LEGS, 3),
            "leg_offsets": (N_LEGS,),
            "stroke": (2,),
            "base_origin": (3,),
            "probe_ball": (3,),
            "indicator_balls": (3, 3),
        }
        for field, shape in shapes.items():
            value = getattr(self, field)
            array = np.asarray(value, dtype=float)
            if array.shape != shape:
                raise HexcalError(f"Geometry.{field}: expected shape {shape}, got {array.shape}")
            if not np.all(np.isfinite(array)):
                raise HexcalError(f"Geometry.{field}: expected finite numbers, got {array.tolist()}")
            object.__setattr__(self, field, _readonly(array))
        if self.reference_pose is not None:
            pose = np.asarray(self.reference_pose, dtype=float)
            if pose.shape != (6,) or not np.all(np.isfinite(pose)):
                raise HexcalError(f"Geometry.reference_pose: expected 6 finite numbers (rad, mm), got {pose.tolist()}")
            object.__setattr__(self, "reference_pose", _readonly(pose))
        if self.user_frame is not None:
            object.__setattr__(self, "user_frame", _readonly(_check_user_frame(self.user_frame)))
        object.__setattr__(self, "notes", tuple(self.notes))
        object.__setattr__(self, "controller", _check_controller(self.controller))
        toward, plane = (int(j) for j in self.frame_joints)
        if not (0 < toward < N_LEGS and 0 < plane < N_LEGS and toward != plane):
            raise HexcalError(f"Geometry.frame_joints: expected two different joints of 1…5, got {self.frame_joints}")
        object.__setattr__(self, "frame_joints", (toward, plane))
        if self.tied:
            _check_tied(self)
        _check_layout(self)
        if self.reference_pose is not None:
            _ = self.leg_signs  # a reference pose that cannot tell the assembly mode is refused here

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_joints(
        cls,
        name: str,
        base_joints: np.ndarray,
        platform_joints: np.ndarray,
        leg_offsets: np.ndarray,
        stroke: np.ndarray,
        base_origin: np.ndarray,
        probe_ball: np.ndarray,
        indicator_balls: np.ndarray | None = None,
        reference_pose: np.ndarray | None = None,
        frame_joints: tuple[int, int] | None = None,
    ) -> Geometry:
        """Build a geometry from joints in any platform frame and any base origin.

        ``frame_joints`` (0-based) define {P} with P1; default :func:`choose_frame_joints`.

        Platform joints are re-expressed in the canonical {P} (the probe and
        indicator balls with them, and ``reference_pose``, given for the input's
        platform frame); base joints are shifted so that B_1 is the origin,
        ``base_origin`` absorbing the shift ({B}'s orientation is {W}'s and is
        kept). What changed is listed in :attr:`notes`.
        """
        base = np.array(base_joints, dtype=float)
        platform = np.array(platform_joints, dtype=float)
        origin = np.array(base_origin, dtype=float)
        probe = np.array(probe_ball, dtype=float)
        balls = None if indicator_balls is None else np.array(indicator_balls, dtype=float)
        notes: list[str] = []
        user_frame = None

        if np.any(np.abs(base[0]) > CANONICAL_TOLERANCE):
            shift = base[0].copy()
            base = base - shift
            origin = origin + shift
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
            frame = _canonical_platform_frame(platform, frame_joints)
            offset = platform[0].copy()
            platform = (platform - offset) @ frame
            probe = (probe - offset) @ frame
            if balls is not None:
                balls = (balls - offset) @ frame
            if reference_pose is not None:
                reference_pose = _reexpress_pose(np.asarray(reference_pose, dtype=float), frame, offset)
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
        return cls(
            name=name,
            base_joints=base,
            platform_joints=platform,
            leg_offsets=leg_offsets,
            stroke=stroke,
            base_origin=origin,
            probe_ball=probe,
            indicator_balls=balls,
            notes=tuple(notes),
            reference_pose=reference_pose,
            user_frame=user_frame,
            frame_joints=frame_joints,
        )

    @classmethod
    def from_parameters(cls, values: np.ndarray, template: Geometry, names: Sequence[str] | None = None) -> Geometry:
        """A geometry with parameters ``names`` set to ``values``, the rest from ``template``.

        Parameters
        ----------
        values : (p,) array_like, mm
            Parameter values in the order of ``names``.
        template : Geometry
            Supplies every parameter not named, the stroke and the indicator balls.
        names : sequence of str, optional
            Parameter names; default: the first ``p`` of the template's :attr:`parameter_names`.
        """
        values = np.asarray(values, dtype=float).reshape(-1)
        names = template.parameter_names[: values.size] if names is None else tuple(names)
        if len(names) != values.size:
            raise HexcalError(f"values: expected {len(names)} values for {len(names)} names, got {values.size}")
        fields = {
            field: np.array(getattr(template, field), dtype=float)
            for field in ("leg_offsets", "base_joints", "platform_joints", "base_origin", "probe_ball")
        }
        frame_zeros = set(ALL_PARAMETER_NAMES) - set(template.parameter_names)  # and, tied, the followers'
        for name, value in zip(names, values, strict=True):
            if name not in _SLOT_OF:
                parameter_index([name])  # raises with the list of valid names
            if name in frame_zeros and name in parameter_names_for(template.frame_joints):
                raise HexcalError(
                    f"{name}: its joint is tied to another leg's on machine '{template.name}' (shared joints tied): "
                    "set the first leg's joint instead"
                )
            if name in frame_zeros:
                toward, plane = template.frame_joints
                raise HexcalError(
                    f"{name}: a zero of machine '{template.name}''s platform frame (defined by P1, P{toward + 1} "
                    f"and P{plane + 1}), not a parameter; its parameters are "
                    f"{[n for n in template.parameter_names if n.startswith('P') and not n.startswith('PE')]}"
                )
            field, index = _SLOT_OF[name]
            fields[field].reshape(-1)[index] = value
        if template.tied:  # a shared joint is one point: its followers take the first leg's coordinates
            for field, follows in (("base_joints", template.tied_base), ("platform_joints", template.tied_platform)):
                for follower, leader in follows.items():
                    fields[field][follower] = fields[field][leader]
        return dataclasses.replace(template, notes=(), **fields)

    # ------------------------------------------------------------------ parameters
    def parameters(self, names: Sequence[str] | None = None) -> np.ndarray:
        """The parameter vector ρ, mm.

        Parameters
        ----------
        names : sequence of str, optional
            Which parameters (any coordinate :data:`ALL_PARAMETER_NAMES` names); default all 39
            (:attr:`parameter_names`).

        Returns
        -------
        rho : (p,) ndarray, mm
        """
        names = self.parameter_names if names is None else tuple(names)
        parameter_index(names)
        return np.array([getattr(self, _SLOT_OF[n][0]).reshape(-1)[_SLOT_OF[n][1]] for n in names])

    def perturbed(
        self,
        rng: np.random.Generator | int | None = None,
        offset_error: float = 5.0,
        other_error: float = 3.0,
        names: Sequence[str] | None = None,
        name: str | None = None,
    ) -> Geometry:
        """A machine drawn uniformly around this one (the paper's errors by default).

        Parameters
        ----------
        rng : numpy.random.Generator, int or None
            Random source or seed.
        offset_error : float, mm
            Half-width of the uniform error on every q_off,i.
        other_error : float, mm
            Half-width of the uniform error on every other parameter in ``names``.
        names : sequence of str
            Parameters to perturb (default all 39).
        name : str, optional
            Name of the new machine (default: ``"<name>-perturbed"``).
        """
        rng = np.random.default_rng(rng)
        names = self.parameter_names if names is None else tuple(names)
        half_width = np.array([offset_error if n.startswith("q_off") else other_error for n in names])
        values = self.parameters(names) + rng.uniform(-1.0, 1.0, len(names)) * half_width
        perturbed = Geometry.from_parameters(values, self, names)
        return dataclasses.replace(perturbed, name=name or f"{self.name}-perturbed")

    def turned_about_table_normal(self, angle: float) -> Geometry:
        """The same machine seen from a table frame {W} turned by ``angle`` (rad) about Z_W.

        {B} keeps {W}'s orientation, so base joints and the base origin are
        re-expressed by Rz(−angle); platform joints and balls, in {P}, do not
        change. A pose x of the old frames becomes (Rz(−angle)·R, Rz(−angle)·p).
        """
        c, s = math.cos(angle), math.sin(angle)
        turn = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # Rz(−angle)
        base = self.base_joints @ turn.T
        base[0] = 0.0
        pose = None
        if self.reference_pose is not None:
            from calib.machine.rotation import angles_from_matrix, rotation_matrix

            pose = np.r_[
                angles_from_matrix(turn @ rotation_matrix(self.reference_pose[:3])), turn @ self.reference_pose[3:]
            ]
        return dataclasses.replace(
            self, base_joints=base, base_origin=turn @ self.base_origin, notes=(), reference_pose=pose
        )

    def with_base_x_toward_b2(self) -> tuple[Geometry, float]:
        """The paper's re-definition of {B} (eq. 21): X_B from B1 toward b2, so B2y = 0.

        b2 is B2 projected onto the table plane. The table frame turns with {B}
        about Z_W; heights, and so squareness and flatness of work on the
        table, do not change.

        Returns
        -------
        geometry : Geometry
            The machine in the turned frames (``B2y`` exactly 0).
        angle : float, rad
            How far {W} and {B} turned about Z_W.
        """
        angle = math.atan2(self.base_joints[1, 1], self.base_joints[1, 0])
        turned = self.turned_about_table_normal(angle)
        base = np.array(turned.base_joints)
        base[1, 1] = 0.0
        return dataclasses.replace(turned, base_joints=base), angle

    # ------------------------------------------------------------------ derived
    @property
    def base_joints_world(self) -> np.ndarray:
        """B_i in {W}, (6, 3) mm."""
        return self.base_origin + self.base_joints

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """The machine's parameter names, in the order of ρ: 39 (:func:`parameter_names_for` its frame joints),
        fewer with shared joints tied (a follower's coordinates are its leader's)."""
        names = parameter_names_for(self.frame_joints)
        if not self.tied:
            return names
        return _tied_names(names, self.tied_base, self.tied_platform)

    @property
    def kinematic_parameter_names(self) -> tuple[str, ...]:
        """:attr:`parameter_names` without the probe ball's."""
        return tuple(n for n in self.parameter_names if n not in PROBE_PARAMETERS)

    @functools.cached_property
    def tied_base(self) -> dict[int, int]:
        """With shared joints tied: each follower base joint (0-based) and the joint it follows; else empty."""
        return _followers(self.base_joints) if self.tied else {}

    @functools.cached_property
    def tied_platform(self) -> dict[int, int]:
        """With shared joints tied: each follower platform joint (0-based) and the joint it follows; else empty."""
        return _followers(self.platform_joints) if self.tied else {}

    def with_shared_joints_tied(self) -> Geometry:
        """The machine with each shared joint one point (fewer parameters): a pair's later joint moved onto the
        first (they are within :data:`COINCIDENT_JOINT_DISTANCE`) and following it from then on.

        Raises
        ------
        HexcalError
            If no legs share a joint.
        """
        shared = shared_joints(self)
        if not shared["base"] and not shared["platform"]:
            raise HexcalError(f"machine '{self.name}': no legs share a joint, so there is nothing to tie")
        base, platform = np.array(self.base_joints), np.array(self.platform_joints)
        free = set(self.parameter_names)
        for letter, points in (("B", base), ("P", platform)):
            for follower, leader in _followers(points).items():
                for k, axis in enumerate("xyz"):  # a member's frame zero holds for the group's one point
                    if f"{letter}{follower + 1}{axis}" not in free or f"{letter}{leader + 1}{axis}" not in free:
                        points[leader, k] = points[follower, k] = 0.0 if letter == "P" else points[leader, k]
                points[follower] = points[leader]
        return dataclasses.replace(self, base_joints=base, platform_joints=platform, tied=True, notes=())

    @functools.cached_property
    def leg_signs(self) -> np.ndarray:
        """(6,) the sign of each leg's Z component (from B_i toward P_i in {W}) on the machine's assembly mode.

        From :attr:`reference_pose`, or all −1 (hanging) without one.

        Raises
        ------
        HexcalError
            If a leg is level at the reference pose (its side cannot be told).
        """
        if self.reference_pose is None:
            signs = np.array(HANGING)
        else:
            from calib.machine.kinematics import leg_vectors

            legs = leg_vectors(self, self.reference_pose)
            vertical = legs[:, 2] / np.linalg.norm(legs, axis=1)
            level = np.flatnonzero(np.abs(vertical) < LEVEL_LEG_FRACTION)
            if level.size:
                raise HexcalError(
                    f"assembly.reference_pose: leg(s) {(level + 1).tolist()} are level there, so the assembly mode "
                    "(platform above or below each base joint) cannot be told; give a pose with every leg inclined"
                )
            signs = np.sign(vertical)
        signs.setflags(write=False)
        return signs

    @property
    def assembly(self) -> str:
        """``hanging`` (every leg points down from its base joint), ``standing`` (up), or ``mixed``."""
        signs = self.leg_signs
        return "hanging" if np.all(signs < 0) else "standing" if np.all(signs > 0) else "mixed"

    @functools.cached_property
    def home_pose(self) -> np.ndarray:
        """Pose of {P} in {W} with every encoder at zero, (6,) rad and mm."""
        from calib.machine.kinematics import home_pose

        pose = home_pose(self)
        pose.setflags(write=False)
        return pose

    @functools.cached_property
    def home_inverse_jacobian(self) -> np.ndarray:
        """(∂q/∂x)⁻¹ at the home pose, (6, 6): rad/mm and unitless."""
        from calib.machine.kinematics import leg_jacobian

        inverse = np.linalg.inv(leg_jacobian(self, self.home_pose))
        inverse.setflags(write=False)
        return inverse

    # ------------------------------------------------------------------ comparison
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Geometry):
            return NotImplemented
        if self.name != other.name:
            return False
        fields = ["base_joints", "platform_joints", "leg_offsets", "stroke", "base_origin"]
        fields += ["probe_ball", "indicator_balls"]
        if self.controller != other.controller or self.frame_joints != other.frame_joints or self.tied != other.tied:
            return False
        for optional in ("reference_pose", "user_frame"):
            mine, theirs = getattr(self, optional), getattr(other, optional)
            if (mine is None) != (theirs is None) or (mine is not None and not np.array_equal(mine, theirs)):
                return False
        return all(np.array_equal(getattr(self, f), getattr(other, f)) for f in fields)

    __hash__ = None  # type: ignore[assignment]

    # ------------------------------------------------------------------ files
    @classmethod
    def load(cls, name_or_path: str | os.PathLike[str]) -> Geometry:
        """Load a machine by embedded name (``pmc-design``) or from a TOML file.

        Raises
        ------
        MachineFileError
            If the file is missing, not TOML, or a field is missing or malformed;
            the message names the field and what was expected.
        """
        from calib.files import resolve_name

        path = Path(name_or_path)
        try:
            named = resolve_name(name_or_path, available_machines(), "machine")
        except HexcalError as error:
            raise MachineFileError(str(error)) from None
        if isinstance(named, str):
            return cls.embedded(named)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as error:
            raise MachineFileError(f"{path}: cannot read the machine file ({error})") from None
        return cls._from_source(text, str(path), path.stem)

    @classmethod
    def embedded(cls, name: str) -> Geometry:
        """An embedded machine by name, whatever files the working directory holds."""
        if name not in available_machines():
            raise MachineFileError(
                f"{name}: no embedded machine of that name (embedded: {', '.join(available_machines())})"
            )
        text = resources.files("calib.machines").joinpath(f"{name}.toml").read_text()
        return cls._from_source(text, f"embedded machine '{name}'", name)

    @classmethod
    def _from_source(cls, text: str, source: str, default_name: str) -> Geometry:
        geometry = cls.from_toml(text, source=source, default_name=default_name)
        for note in geometry.notes:
            logger.info("%s: %s", source, note)
        return geometry

    @classmethod
    def from_toml(cls, text: str, source: str = "<string>", default_name: str = "machine") -> Geometry:
        """Parse a machine file's text (see :meth:`load`)."""
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as error:
            raise MachineFileError(f"{source}: not a valid TOML file ({error})") from None
        try:
            return _geometry_from_mapping(data, default_name)
        except MachineFileError as error:
            raise error.within(source) from None

    def to_toml(self) -> str:
        """The machine file's text; floats are written in full, so loading is exact."""
        matrix = _toml_matrix
        return (
            "# hexcal machine file: mm; frames as in conventions §2.\n"
            f"name = {_toml.value(self.name)}\n\n"
            "[base]      # joint centres B_i in {B} (B1 at the origin, orientation of {W})\n"
            f"joints = {matrix(self.base_joints)}\n\n"
            "[platform]  # joint centres P_i in the canonical {P}\n"
            f"joints = {matrix(self.platform_joints)}\n"
            + (
                ""
                if self.frame_joints == DEFAULT_FRAME_JOINTS
                else f"frame_joints = [{self.frame_joints[0] + 1}, {self.frame_joints[1] + 1}]   "
                "# {P}: X_P from P1 toward the first, the second in the X_P-Y_P plane\n"
            )
            + ""
            + (
                ""
                if self.user_frame is None
                else "# the platform frame the user gave {U}, in {P}: its origin (the controlled point) and axes\n"
                f"user_frame_origin = {_toml_vector(self.user_frame[:3, 3])}\n"
                f"user_frame_axes = {matrix(self.user_frame[:3, :3].T)}   # rows X_U, Y_U, Z_U\n"
            )
            + "\n"
            "[legs]\n"
            f"offset = {_toml_vector(self.leg_offsets)}   # q_off,i: length at encoder zero\n"
            f"stroke = {_toml_vector(self.stroke)}   # encoder range [lower, upper]\n"
            + (
                'shared_joints = "tied"   # legs sharing a joint end on one point (fewer parameters)\n'
                if self.tied
                else ""
            )
            + "\n"
            "[world]\n"
            f"base_origin = {_toml_vector(self.base_origin)}   # B1 in {{W}}, the table frame\n\n"
            "[probe]\n"
            f"ball = {_toml_vector(self.probe_ball)}   # single-indicator contact ball in {{P}}\n\n"
            "[indicators]  # three-indicator set-up (C3), balls in {P}\n"
            f"balls = {matrix(self.indicator_balls)}\n"
            + (
                ""
                if self.reference_pose is None
                else "\n[assembly]  # a pose of {P} in {W} on the machine's assembly mode (the controller's home)\n"
                f"reference_pose = {_toml_vector(self.reference_pose)}   # rad, mm ({self.assembly})\n"
            )
            + (
                ""
                if not self.controller
                else "\n[controller]  # the controller's settings folded into the joints, mm (kept to write it back)\n"
                + "".join(f"{_toml.value(key)} = {value!r}\n" for key, value in self.controller)
            )
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the machine file atomically (no partial file on failure)."""
        path = Path(path)
        write_text_atomic(path, self.to_toml())
        return path


def _default_indicator_balls(geometry: Geometry) -> np.ndarray:
    """conventions §6: 150 mm radius circle about the platform centre, 120° apart, at the probe's height."""
    platform = np.asarray(geometry.platform_joints, dtype=float)
    probe = np.asarray(geometry.probe_ball, dtype=float)
    if platform.shape != (N_LEGS, 3) or probe.shape != (3,):
        return np.full((3, 3), np.nan)  # the shape checks report the real problem
    angles = np.deg2rad([0.0, 120.0, 240.0])
    centre = platform.mean(axis=0)
    return np.column_stack(
        [
            centre[0] + DEFAULT_INDICATOR_RADIUS * np.cos(angles),
            centre[1] + DEFAULT_INDICATOR_RADIUS * np.sin(angles),
            np.full(3, probe[2]),
        ]
    )


def _toml_vector(values: np.ndarray) -> str:
    return _toml.value([float(v) for v in values])


def _toml_matrix(rows: np.ndarray) -> str:
    return "[\n" + "".join(f"    {_toml_vector(row)},\n" for row in rows) + "]"


def available_machines() -> list[str]:
    """Names of the machines embedded in the package."""
    folder = resources.files("calib.machines")
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


# ---------------------------------------------------------------------- file parsing
def _fmt(vector: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in vector) + "]"


def _number(value: object, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MachineFileError(f"{field}: expected a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise MachineFileError(f"{field}: expected a finite number, got {value!r}")
    return number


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


def _unknown_keys(table: Mapping[str, object], table_name: str) -> None:
    allowed = _TABLE_KEYS[table_name]
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise MachineFileError(f"[{table_name}]: unknown key(s) {unknown}; expected {sorted(allowed)}")


def _entry(table: Mapping[str, object], table_name: str, key: str) -> object:
    if key not in table:
        raise MachineFileError(f"{table_name}.{key}: missing")
    return table[key]


def _geometry_from_mapping(data: Mapping[str, object], default_name: str) -> Geometry:
    problems = _Problems()
    unknown = sorted(set(data) - _TOP_LEVEL)
    if unknown:
        problems.found.append(f"unknown table(s) or key(s) {unknown}; expected {sorted(_TOP_LEVEL)}")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        problems.found.append(f"name: expected a non-empty string, got {name!r}")
    tables = {key: problems.check(_table, data, key) for key in ("base", "platform", "legs", "world", "probe")}
    tables["indicators"] = problems.check(_table, data, "indicators", False)
    tables["assembly"] = problems.check(_table, data, "assembly", False)
    controller = problems.check(_controller_table, data)
    for table_name, table in tables.items():
        if table is not None:
            problems.check(_unknown_keys, table, table_name)

    def field(table: str, key: str, parse, rows: int):
        if tables[table] is None:  # missing or malformed: already noted (the indicators are optional)
            return None
        value = problems.check(_entry, tables[table], table, key)
        return None if value is None else problems.check(parse, value, f"{table}.{key}", rows)

    base_joints = field("base", "joints", _matrix, N_LEGS)
    platform_joints = field("platform", "joints", _matrix, N_LEGS)
    offsets = field("legs", "offset", _vector, N_LEGS)
    stroke = field("legs", "stroke", _vector, 2)
    origin = field("world", "base_origin", _vector, 3)
    ball = field("probe", "ball", _vector, 3)
    balls = field("indicators", "balls", _matrix, 3)
    reference = field("assembly", "reference_pose", _vector, 6)
    tied = False
    if tables["legs"] is not None and "shared_joints" in tables["legs"]:
        mode = tables["legs"]["shared_joints"]
        if mode not in ("tied", "separate"):
            problems.found.append(f'legs.shared_joints: expected "tied" or "separate", got {mode!r}')
        tied = mode == "tied"
    frame_joints = None
    if tables["platform"] is not None and "frame_joints" in tables["platform"]:
        frame_joints = problems.check(_frame_joints, tables["platform"]["frame_joints"])
    user_frame = None
    if tables["platform"] is not None and ("user_frame_origin" in tables["platform"]) != (
        "user_frame_axes" in tables["platform"]
    ):
        problems.found.append("[platform]: user_frame_origin and user_frame_axes go together")
    elif tables["platform"] is not None and "user_frame_origin" in tables["platform"]:
        origin_u = field("platform", "user_frame_origin", _vector, 3)
        axes_u = field("platform", "user_frame_axes", _matrix, 3)
        if origin_u is not None and axes_u is not None:
            user_frame = np.eye(4)
            user_frame[:3, :3], user_frame[:3, 3] = np.asarray(axes_u).T, origin_u
    if base_joints is not None and platform_joints is not None and offsets is not None and stroke is not None:
        problems.check(_check_raw_layout, base_joints, platform_joints, offsets, stroke, balls, frame_joints)
    problems.raise_any()
    try:
        geometry = Geometry.from_joints(
            name, base_joints, platform_joints, offsets, stroke, origin, ball, balls, reference, frame_joints
        )
        if user_frame is not None:
            if geometry.user_frame is not None:
                raise MachineFileError(
                    "[platform] user_frame_origin/user_frame_axes: given with joints outside the canonical {P}; "
                    "give the joints in {P} with the user's frame, or the joints in the user's frame alone"
                )
            geometry = dataclasses.replace(geometry, user_frame=user_frame)
        if controller:
            geometry = dataclasses.replace(geometry, controller=controller)
        if tied:
            geometry = geometry.with_shared_joints_tied()
        return geometry
    except MachineFileError:
        raise
    except HexcalError as error:
        raise MachineFileError(str(error)) from None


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


def _check_controller(settings: object) -> tuple[tuple[str, float], ...]:
    """(key, value) pairs with string keys and finite values, in the given order."""
    pairs = tuple(settings.items()) if isinstance(settings, Mapping) else tuple(settings)
    checked = []
    for pair in pairs:
        key, value = pair
        if not isinstance(key, str) or not isinstance(value, int | float) or not math.isfinite(value):
            raise HexcalError(f"controller.{key}: expected a finite number (mm), got {value!r}")
        checked.append((key, float(value)))
    return tuple(checked)


def _controller_table(data: Mapping[str, object]) -> tuple[tuple[str, float], ...]:
    table = data.get("controller", {})
    if not isinstance(table, Mapping):
        raise MachineFileError(f"[controller]: expected a table of numbers, got {table!r}")
    try:
        return _check_controller(table)
    except HexcalError as error:
        raise MachineFileError(str(error)) from None


def _check_user_frame(frame: object) -> np.ndarray:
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


def _reexpress_pose(pose: np.ndarray, frame: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The pose (6,) of the canonical {P}, given the pose of an input platform frame whose joints were
    re-expressed as (p − offset) @ frame (``frame``'s columns: the canonical axes in the input frame)."""
    from calib.machine.rotation import pose_of_attached_frame

    return pose_of_attached_frame(pose, frame, offset)


def _coincident_pairs(points: np.ndarray) -> list[tuple[int, int]]:
    """Index pairs (a < b) of points closer than :data:`COINCIDENT_JOINT_DISTANCE`."""
    distance = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    i, j = np.triu_indices(len(points), k=1)
    close = distance[i, j] < COINCIDENT_JOINT_DISTANCE
    return [(int(a), int(b)) for a, b in zip(i[close], j[close], strict=True)]


def _coincident(points: np.ndarray, field: str, label: str) -> list[str]:
    distance = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    return [
        f"{field}: {label}{a + 1} and {label}{b + 1} coincide (distance "
        f"{distance[a, b]:.3g} mm, expected at least {COINCIDENT_JOINT_DISTANCE} mm)"
        for a, b in _coincident_pairs(points)
    ]


def _followers(points: np.ndarray) -> dict[int, int]:
    """Each point (0-based) that coincides with an earlier one, and the first of its group."""
    leaders: dict[int, int] = {}
    for a, b in _coincident_pairs(np.asarray(points, dtype=float)):
        if b not in leaders:
            leaders[b] = leaders.get(a, a)
    return leaders


@functools.cache
def _tied_names_cached(names: tuple[str, ...], base: tuple, platform: tuple) -> tuple[str, ...]:
    out = set(names)
    for letter, follows in (("B", dict(base)), ("P", dict(platform))):
        for follower, leader in follows.items():
            for axis in "xyz":
                # a group is one point: a coordinate is free only where every member's is (a frame joint's zero
                # holds for the whole group), and only the leader names it
                if f"{letter}{follower + 1}{axis}" not in names:
                    out.discard(f"{letter}{leader + 1}{axis}")
                out.discard(f"{letter}{follower + 1}{axis}")
    return tuple(n for n in names if n in out)


def _tied_names(names: tuple[str, ...], base: dict[int, int], platform: dict[int, int]) -> tuple[str, ...]:
    """The parameter names of a machine with shared joints tied (see :attr:`Geometry.parameter_names`)."""
    return _tied_names_cached(names, tuple(sorted(base.items())), tuple(sorted(platform.items())))


def _check_tied(geometry: Geometry) -> None:
    """A tied machine's followers sit exactly on their leaders (as :meth:`Geometry.with_shared_joints_tied` puts
    them, and :meth:`Geometry.from_parameters` keeps them)."""
    for label, points, follows in (
        ("base", geometry.base_joints, _followers(geometry.base_joints)),
        ("platform", geometry.platform_joints, _followers(geometry.platform_joints)),
    ):
        for follower, leader in follows.items():
            if not np.array_equal(points[follower], points[leader]):
                raise HexcalError(
                    f"Geometry.{label}_joints: with shared joints tied, joint {follower + 1} must sit on joint "
                    f"{leader + 1}; use Geometry.with_shared_joints_tied"
                )


def shared_joints(geometry: Geometry) -> dict[str, list[tuple[int, int]]]:
    """Legs that share a base or a platform joint (1-based leg pairs): a 3-3 or 6-3 machine's pairs."""
    return {
        "base": [(a + 1, b + 1) for a, b in _coincident_pairs(geometry.base_joints)],
        "platform": [(a + 1, b + 1) for a, b in _coincident_pairs(geometry.platform_joints)],
    }


def _check_raw_layout(
    base: np.ndarray,
    platform: np.ndarray,
    offsets: np.ndarray,
    stroke: np.ndarray,
    balls: np.ndarray | None,
    frame_joints: tuple[int, int] | None = None,
) -> None:
    # legs may share a joint at one end (3-3 and 6-3 machines), not at both: that would be one leg twice
    both = set(_coincident_pairs(base)) & set(_coincident_pairs(platform))
    found = [
        f"legs {a + 1} and {b + 1}: join the same base joint and the same platform joint (one leg twice)"
        for a, b in sorted(both)
    ]
    try:
        if frame_joints is None:
            choose_frame_joints(platform)
        else:
            _canonical_platform_frame(platform, frame_joints)
    except MachineFileError as error:
        found += list(error.problems)
    if balls is not None:
        found += _coincident(balls, "indicators.balls", "ball ")
    for k in np.flatnonzero(offsets <= 0.0):
        found.append(f"legs.offset[{k}]: expected a positive leg length in mm, got {offsets[k]}")
    if not stroke[0] < stroke[1]:
        found.append(f"legs.stroke: expected [lower, upper] with lower < upper, got {stroke.tolist()}")
    elif np.any(offsets > 0.0) and np.any(offsets + stroke[0] <= 0.0):
        found.append(f"legs.stroke: the lower end {stroke[0]} mm makes a leg length ≤ 0 (offsets {offsets.tolist()})")
    if found:
        raise MachineFileError(*found)


def _check_layout(geometry: Geometry) -> None:
    """Canonical frames and sane joints; raises ValueError naming the field."""
    if np.any(geometry.base_joints[0] != 0.0):
        raise HexcalError("Geometry.base_joints: B1 must be the origin of {B}; use Geometry.from_joints")
    p = geometry.platform_joints
    t, k = geometry.frame_joints
    if np.any(p[0] != 0.0) or p[t, 1] != 0.0 or p[t, 2] != 0.0 or p[k, 2] != 0.0 or p[t, 0] <= 0.0:
        raise HexcalError(
            f"Geometry.platform_joints: expected the canonical {{P}} (P1 = 0, P{t + 1}x > 0, P{t + 1}y = "
            f"P{t + 1}z = 0, P{k + 1}z = 0); use Geometry.from_joints"
        )
    try:
        _check_raw_layout(
            geometry.base_joints,
            p,
            geometry.leg_offsets,
            geometry.stroke,
            geometry.indicator_balls,
            geometry.frame_joints,
        )
    except MachineFileError as error:
        raise HexcalError(f"Geometry: {error}") from None


#: Which indicators are mounted: the single probe (C1) or the three-indicator fixture (C3).
IndicatorMount = Literal["probe", "fixture"]


def mounted_balls(geometry: Geometry, mount: IndicatorMount) -> np.ndarray:
    """The contact balls (m, 3) in {P} of a mount: the probe ball (1), or the fixture's three (conventions §6)."""
    if mount == "probe":
        return geometry.probe_ball[None, :]
    if mount == "fixture":
        return geometry.indicator_balls
    raise HexcalError(f"mount: expected 'probe' or 'fixture', got {mount!r}")
