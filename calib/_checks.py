"""Input validators for the public entry points.

Each ``check_*`` function returns a normalised float array or raises
``ValueError`` with a message that names the input, the expected shape and
what was received.
"""

from __future__ import annotations

import numpy as np

from calib.errors import HexcalError


def check_array(value: object, name: str, trailing: tuple[int, ...], *, finite: bool = True) -> np.ndarray:
    """Return ``value`` as a float array whose last dimensions are ``trailing``.

    Parameters
    ----------
    value : array_like
        The input.
    name : str
        How the input is called in error messages.
    trailing : tuple of int
        Required trailing shape, e.g. ``(6,)`` for ``(..., 6)``.
    finite : bool
        Reject NaN and infinities.
    """
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise HexcalError(f"{name}: expected numbers, got {type(value).__name__} ({error})") from None
    if array.ndim < len(trailing) or array.shape[array.ndim - len(trailing) :] != trailing:
        expected = "(..., " + ", ".join(str(n) for n in trailing) + ")"
        raise HexcalError(f"{name}: expected shape {expected}, got {array.shape}")
    if finite and not np.isfinite(array).all():
        bad = np.argwhere(~np.isfinite(array))[0]
        raise HexcalError(f"{name}: expected finite numbers, got {array[tuple(bad)]} at index {tuple(bad)}")
    return array


def check_poses(poses: object, name: str = "poses") -> np.ndarray:
    """Poses (..., 6): Ω_x, Ω_y, Ω_z [rad], P_x, P_y, P_z [mm]."""
    return check_array(poses, name, (6,))


def check_encoder_readings(dq: object, name: str = "dq") -> np.ndarray:
    """Encoder readings (..., 6), mm."""
    return check_array(dq, name, (6,))
