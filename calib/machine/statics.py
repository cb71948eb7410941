"""The payload's weight on the legs: each leg's force and how far it gives (a rigid platform on elastic legs).

The legs are two-force members (point joints): the platform is held by six forces
along the legs, f_i u_i with u_i the unit vector B_i → P_i, against the payload's
weight m·g at its centre of mass. Equilibrium of forces and of moments about the
origin of {W},

    Σ f_i u_i = −m g,   Σ P_i × f_i u_i = −c × m g,

is six equations in the six forces; ``f_i > 0`` pushes the platform up (the leg is
compressed). A leg of stiffness k (screw, nut, bearings and joints in series) is
then f_i / k shorter than its encoder says. Gravity is along −Z_W (conventions §2:
Z_W is the table's normal, up).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from calib.errors import HexcalError
from calib.machine.geometry import Geometry
from calib.machine.legs import leg_vectors_from_joints
from calib.machine.rotation import rotation_matrix

#: Standard gravity, m/s².
GRAVITY = 9.80665
#: The legs' statics matrix's condition number (1-norm) beyond which a pose is taken as singular: no load is held.
SINGULAR = 1e12


@dataclasses.dataclass(frozen=True)
class Payload:
    """What the legs carry, as declared (a machine builder's masses and stiffness).

    Parameters
    ----------
    mass_kg : float, kg
        Everything the platform carries: the platform, the spindle, the tool holder.
    com_mm : (3,) floats, mm, in {P}
        Their common centre of mass.
    leg_stiffness_n_per_um : float or 6 floats, N/µm
        Each leg's axial stiffness (screw EA/L, preloaded nut, bearings and both joints in series).
    """

    mass_kg: float
    com_mm: tuple[float, float, float]
    leg_stiffness_n_per_um: float | tuple[float, ...]

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mass_kg) and self.mass_kg >= 0.0):
            raise HexcalError(f"payload.mass_kg: expected a finite mass ≥ 0 kg, got {self.mass_kg!r}")
        com = np.asarray(self.com_mm, dtype=float)
        if com.shape != (3,) or not np.all(np.isfinite(com)):
            raise HexcalError(f"payload.com_mm: expected 3 finite coordinates in {{P}}, mm, got {self.com_mm!r}")
        object.__setattr__(self, "com_mm", tuple(com.tolist()))
        object.__setattr__(self, "mass_kg", float(self.mass_kg))
        stiffness = np.atleast_1d(np.asarray(self.leg_stiffness_n_per_um, dtype=float))
        if stiffness.shape not in ((1,), (6,)) or not np.all(stiffness > 0.0) or not np.all(np.isfinite(stiffness)):
            raise HexcalError(
                f"payload.leg_stiffness_n_per_um: expected one or 6 finite values > 0 N/µm, "
                f"got {self.leg_stiffness_n_per_um!r}"
            )
        one = stiffness.shape == (1,)
        object.__setattr__(self, "leg_stiffness_n_per_um", float(stiffness[0]) if one else tuple(stiffness.tolist()))

    def to_dict(self) -> dict[str, object]:
        return {
            "mass_kg": self.mass_kg,
            "com_mm": list(self.com_mm),
            "leg_stiffness_n_per_um": _plain(self.leg_stiffness_n_per_um),
        }

    @classmethod
    def from_dict(cls, data: dict[str, object] | None) -> Payload | None:
        if data is None:
            return None
        stiffness = data["leg_stiffness_n_per_um"]
        return cls(
            float(data["mass_kg"]),
            tuple(data["com_mm"]),
            tuple(stiffness) if isinstance(stiffness, list) else stiffness,
        )


def _plain(value: float | tuple[float, ...]) -> float | list[float]:
    return list(value) if isinstance(value, tuple) else value


def leg_forces(geometry: Geometry, poses: np.ndarray, payload: Payload) -> np.ndarray:
    """Each leg's axial force (n, 6), N, compression positive, holding ``payload`` at poses (n, 6), rad and mm.

    Raises
    ------
    HexcalError
        At a pose where the legs cannot hold a load (singular).
    """
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    base_world = geometry.base_joints_world
    legs = leg_vectors_from_joints(base_world, geometry.platform_joints, poses)  # (n, 6, 3) B_i → P_i, mm
    directions = legs / np.linalg.norm(legs, axis=-1, keepdims=True)
    joints = (legs + base_world) * 1e-3  # P_i in {W}, m
    R = rotation_matrix(poses[:, :3])
    centre = (poses[:, 3:] + np.einsum("nij,j->ni", R, np.asarray(payload.com_mm))) * 1e-3
    weight = np.array([0.0, 0.0, -payload.mass_kg * GRAVITY])
    wrench = np.concatenate([np.broadcast_to(weight, centre.shape), np.cross(centre, weight)], axis=-1)
    matrix = np.concatenate([directions, np.cross(joints, directions)], axis=-1).transpose(0, 2, 1)  # (n, 6, 6)
    try:  # the 1-norm condition number from the inverse: a batch of 6 × 6 LU is a fraction of their SVD's cost
        inverse = np.linalg.inv(matrix)
    except np.linalg.LinAlgError:
        inverse = np.full_like(matrix, np.inf)
    with np.errstate(invalid="ignore"):  # NaN (a pose not finite, 0 · ∞) is no condition number: refused too
        condition = np.abs(matrix).sum(axis=-2).max(axis=-1) * np.abs(inverse).sum(axis=-2).max(axis=-1)
    if not np.all(condition <= SINGULAR):
        raise HexcalError("leg_forces: a pose where the legs cannot hold a load (singular)")
    return np.linalg.solve(matrix, -wrench[..., None])[..., 0]


def leg_deflections(geometry: Geometry, poses: np.ndarray, payload: Payload) -> np.ndarray:
    """How much shorter each leg is than its encoder says under ``payload`` (n, 6), mm: its force over its stiffness."""
    stiffness = np.asarray(payload.leg_stiffness_n_per_um, dtype=float) * 1e6  # N/m
    return leg_forces(geometry, poses, payload) / stiffness * 1e3
