"""Orientation of {P} in {W}: fixed-axis X-Y-Z angles, R = Rz(Ω_z)·Ry(Ω_y)·Rx(Ω_x).

conventions §4. Ω_x and Ω_y describe the tilt, Ω_z the turn about the table normal.
"""

from __future__ import annotations

import numpy as np

from calib._checks import check_array

#: Names of the six twist coordinates, rotations first (rad, rad, rad, mm, mm, mm).
TWIST_COORDINATES: tuple[str, ...] = ("wx", "wy", "wz", "px", "py", "pz")


def rotation_matrix(angles: np.ndarray) -> np.ndarray:
    """Rotation matrices for fixed-axis X-Y-Z angles.

    Parameters
    ----------
    angles : (..., 3) array_like, rad
        (Ω_x, Ω_y, Ω_z).

    Returns
    -------
    R : (..., 3, 3) ndarray
        R = Rz(Ω_z)·Ry(Ω_y)·Rx(Ω_x); maps {P} coordinates to {W} directions.

    Examples
    --------
    >>> import numpy as np
    >>> R = rotation_matrix([0.0, 0.0, np.pi / 2])
    >>> np.round(R @ [1.0, 0.0, 0.0], 12)
    array([0., 1., 0.])
    """
    angles = check_array(angles, "angles", (3,))
    cx, cy, cz = (np.cos(angles[..., k]) for k in range(3))
    sx, sy, sz = (np.sin(angles[..., k]) for k in range(3))
    R = np.empty((*angles.shape[:-1], 3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = -sy, cy * sx, cy * cx
    return R


def angles_from_matrix(R: np.ndarray) -> np.ndarray:
    """Fixed-axis X-Y-Z angles of rotation matrices (inverse of :func:`rotation_matrix`).

    Parameters
    ----------
    R : (..., 3, 3) array_like

    Returns
    -------
    angles : (..., 3) ndarray, rad
        Ω_y in [-π/2, π/2].
    """
    R = check_array(R, "R", (3, 3))
    wy = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    wx = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    wz = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([wx, wy, wz], axis=-1)


def pose_of_attached_frame(poses: np.ndarray, rotation: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Poses (..., 6) of a frame fixed on the platform, given the platform's poses (..., 6) (rad, mm).

    The frame's axes are the columns of ``rotation`` (3, 3) and its origin is ``origin`` (3,), mm, both in
    the platform's frame.
    """
    R = rotation_matrix(poses[..., :3])
    return np.concatenate([angles_from_matrix(R @ rotation), poses[..., 3:] + R @ origin], axis=-1)


def angular_velocity_map(angles: np.ndarray) -> np.ndarray:
    """E (n, 3, 3): a small change dΩ of fixed X-Y-Z angles turns the platform by ω = E·dΩ (rad)."""
    angles = np.atleast_2d(angles)
    _, b, c = angles[:, 0], angles[:, 1], angles[:, 2]
    E = np.zeros((len(angles), 3, 3))
    # R = Rz(c)·Ry(b)·Rx(a): ω = Rz Ry e_x ȧ + Rz e_y ḃ + e_z ċ
    E[:, 0, 0], E[:, 1, 0], E[:, 2, 0] = np.cos(c) * np.cos(b), np.sin(c) * np.cos(b), -np.sin(b)
    E[:, 0, 1], E[:, 1, 1] = -np.sin(c), np.cos(c)
    E[:, 2, 2] = 1.0
    return E
