"""Machine geometry: :class:`Geometry`, one machine's joint centres, leg offsets and frames (immutable, mm).

A :class:`Geometry` is one machine in the frames of conventions §2: base joints B_i
in {B} (origin at B_1, orientation of {W}), platform joints P_i in the
canonical {P} (origin P_1, X_P toward P_2, P_6 in the X_P–Y_P plane), the base
origin ᵂB_1 in the table frame {W}, leg lengths at encoder zero q_off,i, the
single indicator's contact ball ᴾP_E and, optionally, the three indicator balls
of the C3 set-up. Every length is in mm.

Its parameter vector ρ (:meth:`Geometry.parameters`) is named in :mod:`~calib.machine.parameters`; its
machine files are read and written by :mod:`~calib.machine.machine_file`.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from calib.errors import HexcalError
from calib.files import write_text_atomic
from calib.machine.legs import (
    STATUS_TEXT,
    FKStatus,
    home_pose_from_joints,
    leg_jacobian_from_joints,
    leg_vectors_from_joints,
)
from calib.machine.machine_file import (
    LEAD_KEYS,
    PERIODIC_KEYS,
    PLAY_KEYS,
    MachineFields,
    MachineFileError,
    canonical_joints,
    check_controller,
    check_joint_layout,
    check_user_frame,
    coincident_pairs,
    embedded_source,
    joint_followers,
    machine_source,
    machine_toml,
    read_machine_file,
)
from calib.machine.parameters import (
    ALL_PARAMETER_NAMES,
    DEFAULT_FRAME_JOINTS,
    N_LEGS,
    PARAMETER_SLOTS,
    PROBE_PARAMETERS,
    parameter_index,
    parameter_names_for,
    tied_parameter_names,
)
from calib.machine.screws import ScrewCompensation

logger = logging.getLogger(__name__)

#: Default radius of the three-indicator circle about the platform centre, mm (conventions §6).
DEFAULT_INDICATOR_RADIUS = 150.0
#: Legs whose vertical component at the reference pose is below this fraction of their length are too level to
#: tell the assembly mode.
LEVEL_LEG_FRACTION = 1e-3
#: The assembly mode without a reference pose: the default machine hangs from its base (conventions §2).
HANGING = (-1.0,) * 6
#: How the home pose's error names a machine's assembly mode.
_ASSEMBLY_TEXT = {
    "hanging": "hanging below the base",
    "standing": "standing above the base",
    "mixed": "on the reference pose's assembly",
}


#: The shape of each array a Geometry must have.
_SHAPES = {"base_joints": (N_LEGS, 3), "platform_joints": (N_LEGS, 3), "leg_offsets": (N_LEGS,), "stroke": (2,)}
_SHAPES |= {"base_origin": (3,), "probe_ball": (3,), "indicator_balls": (3, 3)}
#: The fields the parameters live in.
_PARAMETER_FIELDS = tuple(dict.fromkeys(field for field, _ in PARAMETER_SLOTS.values()))
#: A Geometry's array fields (the optional ones may be None), as :meth:`Geometry.__eq__` compares them.
_ARRAY_FIELDS = (*_SHAPES, "reference_pose", "user_frame")


def _same(mine: np.ndarray | None, theirs: np.ndarray | None) -> bool:
    """Both None, or equal arrays."""
    return (mine is None) == (theirs is None) and (mine is None or np.array_equal(mine, theirs))


def _readonly(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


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
        back; hexcal's kinematics do not use them. ``backlash1`` … ``backlash6``: each leg's
        lost motion the controller compensates, as calibrated (:attr:`play_compensation`); ``lead1`` …
        ``lead6``: each leg's lead scale it compensates, ppm, ``lead_sin1`` … ``lead_cos6`` and ``lead_pitch``
        its periodic error (:attr:`screw_compensation`).
    frame_joints : (int, int)
        The platform joints (0-based) that define {P} with P1: X_P toward the first, the
        second in the X_P–Y_P plane — P2 and P6 unless a 3-3 machine's pairs forbid them
        (:func:`~calib.machine.machine_file.choose_frame_joints`); they decide which coordinates are the frame's zeros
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
        for field, shape in _SHAPES.items():
            array = np.asarray(getattr(self, field), dtype=float)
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
            object.__setattr__(self, "user_frame", _readonly(check_user_frame(self.user_frame)))
        object.__setattr__(self, "notes", tuple(self.notes))
        object.__setattr__(self, "controller", check_controller(self.controller))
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

        ``frame_joints`` (0-based) define {P} with P1; default :func:`~calib.machine.machine_file.choose_frame_joints`.

        Platform joints are re-expressed in the canonical {P} (the probe and
        indicator balls with them, and ``reference_pose``, given for the input's
        platform frame); base joints are shifted so that B_1 is the origin,
        ``base_origin`` absorbing the shift ({B}'s orientation is {W}'s and is
        kept). What changed is listed in :attr:`notes`.
        """
        joints = canonical_joints(
            base_joints, platform_joints, base_origin, probe_ball, indicator_balls, reference_pose, frame_joints
        )
        return cls(name=name, leg_offsets=leg_offsets, stroke=stroke, **joints)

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
        fields = {field: np.array(getattr(template, field), dtype=float) for field in _PARAMETER_FIELDS}
        frame_zeros = set(ALL_PARAMETER_NAMES) - set(template.parameter_names)  # and, tied, the followers'
        for name, value in zip(names, values, strict=True):
            if name not in PARAMETER_SLOTS:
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
            field, index = PARAMETER_SLOTS[name]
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
            Which parameters (any coordinate :data:`~calib.machine.parameters.ALL_PARAMETER_NAMES` names);
            default all 39 (:attr:`parameter_names`).

        Returns
        -------
        rho : (p,) ndarray, mm
        """
        names = self.parameter_names if names is None else tuple(names)
        parameter_index(names)
        return np.array([getattr(self, PARAMETER_SLOTS[n][0]).reshape(-1)[PARAMETER_SLOTS[n][1]] for n in names])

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
    def play_compensation(self) -> np.ndarray | None:
        """Each leg's lost motion (6,) mm the controller compensates (``[controller] backlash1…6``), or None.

        The leg offsets stay the extending approach's: the controller commands a leg arriving retracting
        this much shorter (LinuxCNC's ``[JOINT_n] BACKLASH``, homed with a positive latch, conventions §17).
        """
        settings = dict(self.controller)  # every key or none (check_controller)
        return np.array([settings[key] for key in PLAY_KEYS]) if PLAY_KEYS[0] in settings else None

    def with_play_compensation(self, lost_motion: np.ndarray | None) -> Geometry:
        """This machine with the controller compensating each leg's ``lost_motion`` (6,) mm (None: no compensation)."""
        kept = tuple((key, value) for key, value in self.controller if key not in PLAY_KEYS)
        added = () if lost_motion is None else tuple(zip(PLAY_KEYS, map(float, lost_motion), strict=True))
        return dataclasses.replace(self, controller=(*kept, *added))

    @property
    def screw_compensation(self) -> ScrewCompensation | None:
        """What the controller compensates of each leg's screw (``[controller] lead1…6``, ppm, and ``lead_sin1…6``,
        ``lead_cos1…6``, µm, at ``lead_pitch``, mm), or None.

        The nut travels m·(1 + s) + a·sin(2πm/p) + b·(cos(2πm/p) − 1) for the motor's m from encoder zero: the
        controller commands the motor that puts the nut at the extension it wants (LinuxCNC: each joint's
        ``COMP_FILE``, :func:`calib.machine.linuxcnc.compensation_files`).
        """
        settings = dict(self.controller)  # every key of a group or none (check_controller)
        fields = {}
        if LEAD_KEYS[0] in settings:
            fields["scales"] = [settings[key] * 1e-6 for key in LEAD_KEYS]
        if PERIODIC_KEYS[0] in settings:
            fields["sine"] = [settings[key] * 1e-3 for key in PERIODIC_KEYS[:6]]
            fields["cosine"] = [settings[key] * 1e-3 for key in PERIODIC_KEYS[6:12]]
            fields["pitch"] = settings[PERIODIC_KEYS[12]]
        return ScrewCompensation(**fields) if fields else None

    @property
    def screw_table(self) -> ScrewCompensation | None:
        """:attr:`screw_compensation` as the controller's tables over the stroke apply it (LinuxCNC's
        ``COMP_FILE``: :meth:`ScrewCompensation.tabled`), or None."""
        screws = self.screw_compensation
        return None if screws is None else screws.tabled(self.stroke)

    def with_screw_compensation(self, screws: ScrewCompensation | None) -> Geometry:
        """This machine with the controller compensating ``screws`` (None: nothing)."""
        kept = tuple((key, value) for key, value in self.controller if key not in (*LEAD_KEYS, *PERIODIC_KEYS))
        added = []
        # ppm and µm to 1e-9: a nanometre in a thousand kilometres, and no float noise in the machine file
        if screws is not None and screws.scales is not None:
            added += [(key, round(s * 1e6, 9)) for key, s in zip(LEAD_KEYS, screws.scales, strict=True)]
        if screws is not None and screws.periodic:
            terms = (*screws.sine, *screws.cosine, screws.pitch * 1e-3)
            added += [(key, round(v * 1e3, 9)) for key, v in zip(PERIODIC_KEYS, terms, strict=True)]
        return dataclasses.replace(self, controller=(*kept, *added))

    @property
    def base_joints_world(self) -> np.ndarray:
        """B_i in {W}, (6, 3) mm."""
        return self.base_origin + self.base_joints

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """The machine's parameter names, in the order of ρ: 39 (:func:`~calib.machine.parameters.parameter_names_for`
        its frame joints), fewer with shared joints tied (a follower's coordinates are its leader's)."""
        names = parameter_names_for(self.frame_joints)
        if not self.tied:
            return names
        return tied_parameter_names(names, self.tied_base, self.tied_platform)

    @property
    def kinematic_parameter_names(self) -> tuple[str, ...]:
        """:attr:`parameter_names` without the probe ball's."""
        return tuple(n for n in self.parameter_names if n not in PROBE_PARAMETERS)

    @functools.cached_property
    def tied_base(self) -> dict[int, int]:
        """With shared joints tied: each follower base joint (0-based) and the joint it follows; else empty."""
        return joint_followers(self.base_joints) if self.tied else {}

    @functools.cached_property
    def tied_platform(self) -> dict[int, int]:
        """With shared joints tied: each follower platform joint (0-based) and the joint it follows; else empty."""
        return joint_followers(self.platform_joints) if self.tied else {}

    def with_shared_joints_tied(self) -> Geometry:
        """The machine with each shared joint one point (fewer parameters): a pair's later joint moved onto the
        first (they are within :data:`~calib.machine.machine_file.COINCIDENT_JOINT_DISTANCE`) and following it from
        then on.

        Raises
        ------
        HexcalError
            If no legs share a joint.
        """
        if not any(shared_joints(self).values()):
            raise HexcalError(f"machine '{self.name}': no legs share a joint, so there is nothing to tie")
        base, platform = np.array(self.base_joints), np.array(self.platform_joints)
        free = set(self.parameter_names)
        for letter, points in (("B", base), ("P", platform)):
            for follower, leader in joint_followers(points).items():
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
            legs = leg_vectors_from_joints(self.base_joints_world, self.platform_joints, self.reference_pose)
            vertical = legs[:, 2] / np.linalg.norm(legs, axis=1)
            level = np.flatnonzero(np.abs(vertical) < LEVEL_LEG_FRACTION)
            if level.size:
                raise HexcalError(
                    f"assembly.reference_pose: leg(s) {(level + 1).tolist()} are level there, so the assembly mode "
                    "(platform above or below each base joint) cannot be told; give a pose with every leg inclined"
                )
            signs = np.sign(vertical)
        return _readonly(signs)

    @property
    def assembly(self) -> str:
        """``hanging`` (every leg points down from its base joint), ``standing`` (up), or ``mixed``."""
        signs = self.leg_signs
        return "hanging" if np.all(signs < 0) else "standing" if np.all(signs > 0) else "mixed"

    @functools.cached_property
    def home_pose(self) -> np.ndarray:
        """Pose of {P} in {W} with every encoder at zero, (6,) rad and mm.

        Raises
        ------
        HexcalError
            If the legs at q_off do not close on the machine's assembly mode (:attr:`leg_signs`).
        """
        guess = _initial_home_guess(self)
        pose, status, residual = home_pose_from_joints(
            self.base_joints_world, self.platform_joints, self.leg_offsets, guess, self.leg_signs
        )
        if status != FKStatus.CONVERGED:
            raise HexcalError(
                f"machine '{self.name}': the legs at their offsets (encoder zero) do not close on a "
                f"platform {_ASSEMBLY_TEXT[self.assembly]} ({STATUS_TEXT[status]}, residual "
                f"{residual:.3g} mm); check legs.offset against the joint positions"
            )
        return _readonly(pose)

    @functools.cached_property
    def home_inverse_jacobian(self) -> np.ndarray:
        """(∂q/∂x)⁻¹ at the home pose, (6, 6): rad/mm and unitless."""
        jacobian = leg_jacobian_from_joints(self.base_joints_world, self.platform_joints, self.home_pose)
        return _readonly(np.linalg.inv(jacobian))

    # ------------------------------------------------------------------ comparison
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Geometry):
            return NotImplemented
        if any(
            getattr(self, field) != getattr(other, field) for field in ("name", "controller", "frame_joints", "tied")
        ):
            return False
        return all(_same(getattr(self, field), getattr(other, field)) for field in _ARRAY_FIELDS)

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
        return cls._from_source(*machine_source(name_or_path))

    @classmethod
    def embedded(cls, name: str) -> Geometry:
        """An embedded machine by name, whatever files the working directory holds."""
        return cls._from_source(*embedded_source(name))

    @classmethod
    def _from_source(cls, text: str, source: str, default_name: str) -> Geometry:
        geometry = cls.from_toml(text, source=source, default_name=default_name)
        for note in geometry.notes:
            logger.info("%s: %s", source, note)
        return geometry

    @classmethod
    def from_toml(cls, text: str, source: str = "<string>", default_name: str = "machine") -> Geometry:
        """Parse a machine file's text (see :meth:`load`)."""
        fields = read_machine_file(text, source, default_name)
        try:
            return cls._from_fields(fields)
        except MachineFileError as error:
            raise error.within(source) from None

    @classmethod
    def _from_fields(cls, fields: MachineFields) -> Geometry:
        """The machine a file's fields describe; a problem only the whole machine shows is a MachineFileError."""
        try:
            # the fields start with from_joints' arguments, in its order
            geometry = cls.from_joints(*(getattr(fields, field.name) for field in dataclasses.fields(fields)[:10]))
            if fields.user_frame is not None:
                if geometry.user_frame is not None:
                    raise MachineFileError(
                        "[platform] user_frame_origin/user_frame_axes: given with joints outside the canonical {P}; "
                        "give the joints in {P} with the user's frame, or the joints in the user's frame alone"
                    )
                geometry = dataclasses.replace(geometry, user_frame=fields.user_frame)
            if fields.controller:
                geometry = dataclasses.replace(geometry, controller=fields.controller)
            if fields.tied:
                geometry = geometry.with_shared_joints_tied()
            return geometry
        except MachineFileError:
            raise
        except HexcalError as error:
            raise MachineFileError(str(error)) from None

    def to_toml(self) -> str:
        """The machine file's text; floats are written in full, so loading is exact."""
        fields = MachineFields(**{field.name: getattr(self, field.name) for field in dataclasses.fields(MachineFields)})
        return machine_toml(fields, self.assembly)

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
    x = centre[0] + DEFAULT_INDICATOR_RADIUS * np.cos(angles)
    y = centre[1] + DEFAULT_INDICATOR_RADIUS * np.sin(angles)
    return np.column_stack([x, y, np.full(3, probe[2])])


def _check_tied(geometry: Geometry) -> None:
    """A tied machine's followers sit exactly on their leaders (as :meth:`Geometry.with_shared_joints_tied` puts
    them, and :meth:`Geometry.from_parameters` keeps them)."""
    for label in ("base", "platform"):
        points = getattr(geometry, f"{label}_joints")
        for follower, leader in joint_followers(points).items():
            if not np.array_equal(points[follower], points[leader]):
                raise HexcalError(
                    f"Geometry.{label}_joints: with shared joints tied, joint {follower + 1} must sit on joint "
                    f"{leader + 1}; use Geometry.with_shared_joints_tied"
                )


def shared_joints(geometry: Geometry) -> dict[str, list[tuple[int, int]]]:
    """Legs that share a base or a platform joint (1-based leg pairs): a 3-3 or 6-3 machine's pairs."""
    pairs = {"base": coincident_pairs(geometry.base_joints), "platform": coincident_pairs(geometry.platform_joints)}
    return {part: [(a + 1, b + 1) for a, b in found] for part, found in pairs.items()}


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
        check_joint_layout(
            geometry.base_joints, p, geometry.leg_offsets, geometry.stroke, geometry.indicator_balls, (t, k)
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


def _initial_home_guess(geometry: Geometry) -> np.ndarray:
    """The reference pose, or a level pose with the platform centred under the base, legs near q_off."""
    if geometry.reference_pose is not None:
        return np.array(geometry.reference_pose, dtype=float)
    base, platform = geometry.base_joints_world, geometry.platform_joints
    position = base.mean(axis=0) - platform.mean(axis=0)
    horizontal = np.linalg.norm((position[:2] + platform[:, :2]) - base[:, :2], axis=-1)
    drop = np.sqrt(np.maximum(geometry.leg_offsets**2 - horizontal**2, 1.0))
    position[2] = np.mean(base[:, 2] - platform[:, 2] - drop)
    return np.r_[0.0, 0.0, 0.0, position]
