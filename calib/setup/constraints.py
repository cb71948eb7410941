"""Constraint operators: which twist coordinates a constrained movement holds (conventions §5).

A constraint operator C = diag(c_1..c_6) holds some of the six twist
coordinates (Ω_x, Ω_y, Ω_z, P_x, P_y, P_z) of a frame between configurations on
one constraint plane. The frame is {P} (``"platform"``) or the probe frame {E}
(``"probe"``: origin at the contact ball ᴾP_E, orientation of {P}). Presets:

- :data:`C3`: three indicators hold {P}'s tilt and height, diag(1, 1, 0, 0, 0, 1);
  the equations are written as the three balls' heights (conventions §5), in mm.
- :data:`C1`: one indicator holds the probe ball's height, [0 0 0 0 0 1] on {E};
  the probe ball joins the parameters (39).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

from calib._checks import check_poses
from calib.errors import HexcalError
from calib.machine.geometry import Geometry, IndicatorMount, mounted_balls
from calib.machine.parameters import KINEMATIC_PARAMETERS, PARAMETER_NAMES
from calib.machine.rotation import TWIST_COORDINATES, rotation_matrix

#: The plate read by one indicator, unless a run says otherwise.
DEFAULT_CONSTRAINT = "C1"
_UNITS = ("rad", "rad", "rad", "mm", "mm", "mm")
_TILT_AND_HEIGHT = (True, True, False, False, False, True)


@dataclasses.dataclass(frozen=True)
class ConstraintOperator:
    """A constraint operator: the held twist coordinates of a frame.

    Parameters
    ----------
    name : str
        Label used in files and reports (``"C1"``, ``"C3"``, …).
    held : tuple of 6 bool
        c_j = True where twist coordinate j (Ω_x, Ω_y, Ω_z, P_x, P_y, P_z) is held.
    frame : {"platform", "probe"}
        Whose coordinates: {P}, or the probe frame {E} at the contact ball.
    via_indicators : bool
        Write the held tilt and height of {P} as the heights of the three
        indicator balls (``Geometry.indicator_balls``), so that every equation is a
        height in mm (conventions §5). Requires ``held`` = (Ω_x, Ω_y, P_z) on {P}.

    Examples
    --------
    >>> C3.n_equations, len(C3.parameter_names), C1.n_equations, len(C1.parameter_names)
    (3, 36, 1, 39)
    >>> C1.free_coordinates
    ('wx', 'wy', 'wz', 'px', 'py')
    """

    name: str
    held: tuple[bool, ...]
    frame: Literal["platform", "probe"] = "platform"
    via_indicators: bool = False

    def __post_init__(self) -> None:
        held = tuple(bool(c) for c in self.held)
        if len(held) != 6:
            raise HexcalError(f"ConstraintOperator.held: expected 6 flags (c_1..c_6), got {len(held)}")
        if not any(held):
            raise HexcalError("ConstraintOperator.held: at least one coordinate must be held")
        if self.frame not in ("platform", "probe"):
            raise HexcalError(f"ConstraintOperator.frame: expected 'platform' or 'probe', got {self.frame!r}")
        if self.via_indicators and (held != _TILT_AND_HEIGHT or self.frame != "platform"):
            raise HexcalError(
                "ConstraintOperator.via_indicators: three ball heights hold exactly Ω_x, Ω_y and P_z "
                "of the platform frame"
            )
        object.__setattr__(self, "held", held)

    @classmethod
    def from_name(cls, name: str) -> ConstraintOperator:
        """A preset by name: ``"C1"`` or ``"C3"``."""
        presets = {"C1": C1, "C3": C3}
        if name.upper() not in presets:
            raise HexcalError(f"constraint: expected one of {sorted(presets)}, got {name!r}")
        return presets[name.upper()]

    @property
    def held_indices(self) -> np.ndarray:
        """Indices (k,) of the held twist coordinates."""
        return np.flatnonzero(self.held)

    @property
    def matrix(self) -> np.ndarray:
        """C = diag(c_1..c_6), (6, 6)."""
        return np.diag(np.asarray(self.held, dtype=float))

    @property
    def held_coordinates(self) -> tuple[str, ...]:
        """Names of the held twist coordinates."""
        return tuple(TWIST_COORDINATES[j] for j in self.held_indices)

    @property
    def free_coordinates(self) -> tuple[str, ...]:
        """Names of the free twist coordinates (the free vector F, paper eq. 6)."""
        return tuple(n for n, c in zip(TWIST_COORDINATES, self.held, strict=True) if not c)

    @property
    def n_equations(self) -> int:
        """k, equations per configuration."""
        return 3 if self.via_indicators else len(self.held_indices)

    @property
    def equation_names(self) -> tuple[str, ...]:
        """Names of the k equations of one configuration."""
        if self.via_indicators:
            return ("z_ball1", "z_ball2", "z_ball3")
        return tuple(("E_" if self.frame == "probe" else "") + c for c in self.held_coordinates)

    @property
    def equation_units(self) -> tuple[str, ...]:
        """Units of the k equations."""
        if self.via_indicators:
            return ("mm",) * 3
        return tuple(_UNITS[j] for j in self.held_indices)

    @property
    def mount(self) -> IndicatorMount:
        """The indicators the operator senses with: the single probe ({E}) or the three-indicator fixture."""
        return "probe" if self.frame == "probe" else "fixture"

    def sensing_points(self, geometry: Geometry) -> np.ndarray:
        """Contact balls (m, 3) in {P} that touch the table under this operator (conventions §6)."""
        return mounted_balls(geometry, self.mount)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Parameters the equations depend on, for a machine with the default frame joints: 36, or 39 when the
        probe ball enters (:meth:`parameters_for` a given machine)."""
        return PARAMETER_NAMES if self.frame == "probe" else KINEMATIC_PARAMETERS

    def parameters_for(self, geometry: Geometry) -> tuple[str, ...]:
        """The parameters the equations depend on for ``geometry`` (named for its frame joints): 36 or 39."""
        return geometry.parameter_names if self.frame == "probe" else geometry.kinematic_parameter_names

    def observables(self, geometry: Geometry, poses: np.ndarray, offsets: np.ndarray | None = None) -> np.ndarray:
        """The held quantities at poses of {P}.

        Parameters
        ----------
        geometry : Geometry
        poses : (..., 6) array_like, rad and mm
        offsets : (..., m) array_like, optional, mm
            How far each contact point sits from its ball point along Z_P
            (m = 1 for the probe frame, 3 for the indicators): a reading r moves the
            contact by (r − r_ref) along the plunger (conventions §6). Default 0.

        Returns
        -------
        values : (..., k) ndarray
            The held twist coordinates (rad or mm, see :attr:`equation_units`),
            or the three indicator balls' heights in {W} (mm) when ``via_indicators``.
        """
        poses = check_poses(poses)
        balls = self.sensing_points(geometry)
        points = np.broadcast_to(balls, (*poses.shape[:-1], *balls.shape)).copy()
        if offsets is not None:
            if self.frame == "platform" and not self.via_indicators:
                raise HexcalError("offsets: contact offsets apply to the probe and the indicators only")
            points[..., 2] += np.asarray(offsets, dtype=float).reshape(points.shape[:-1])
        world = poses[..., None, 3:] + np.einsum("...jk,...mk->...mj", rotation_matrix(poses[..., :3]), points)
        if self.via_indicators:
            return world[..., 2]
        coordinates = np.concatenate([poses[..., :3], world[..., 0, :]], axis=-1) if self.frame == "probe" else poses
        return coordinates[..., self.held_indices]


#: Three indicators on the platform: {P}'s tilt and height held, as three ball heights.
C3 = ConstraintOperator("C3", _TILT_AND_HEIGHT, frame="platform", via_indicators=True)
#: One indicator: the probe ball's height held; the ball's position joins the parameters.
C1 = ConstraintOperator("C1", (False, False, False, False, False, True), frame="probe")
