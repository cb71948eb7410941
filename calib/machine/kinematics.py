"""Inverse and forward kinematics of the hexapod, and the probe ball's position.

Poses are x = (Ω_x, Ω_y, Ω_z [rad], P_x, P_y, P_z [mm]) of {P} in {W} with
R = Rz(Ω_z)·Ry(Ω_y)·Rx(Ω_x) (conventions §4). Leg i runs from B_i (base, in {W}:
ᵂB_1 + ᴮB_i) to P_i (platform); its length is q_i = q_off,i + Δq_i where Δq_i
is the encoder reading.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from calib._checks import check_encoder_readings, check_poses
from calib.errors import HexcalError
from calib.machine.geometry import Geometry
from calib.machine.legs import (
    FK_MAX_ITERATIONS,
    FK_TOLERANCE_MM,
    STATUS_TEXT,
    FKStatus,
    fk_limits,
    fk_outputs,
    leg_jacobian_from_joints,
    leg_vectors_from_joints,
)
from calib.machine.rotation import rotation_matrix

#: Encoder readings may exceed the stroke by this much (rounding), mm.
STROKE_TOLERANCE_MM = 1e-9


@dataclasses.dataclass(frozen=True)
class ForwardKinematicsResult:
    """Result of :func:`forward_kinematics`.

    Attributes
    ----------
    poses : (..., 6) ndarray, rad and mm
        Pose of {P} in {W}; NaN where the configuration is not ``converged``.
    converged : (...) ndarray of bool
        Newton converged (every leg residual below the tolerance) on the
        machine's assembly mode, with encoder readings within the stroke.
    status : (...) ndarray of int
        :class:`FKStatus` code per configuration.
    iterations : (...) ndarray of int
        Newton iterations taken.
    residual : (...) ndarray, mm
        Largest leg-length residual at the last iterate.
    """

    poses: np.ndarray
    converged: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray

    @property
    def success(self) -> bool:
        """Every configuration converged."""
        return bool(np.all(self.converged))

    @property
    def message(self) -> str:
        """One line saying how many configurations failed and why."""
        total = self.status.size
        failed = total - int(np.count_nonzero(self.converged))
        if failed == 0:
            return f"all {total} configurations converged"
        codes, numbers = np.unique(self.status, return_counts=True)
        counts = {FKStatus(s): int(n) for s, n in zip(codes, numbers, strict=True)}
        parts = [f"{n} {STATUS_TEXT[s]}" for s, n in counts.items() if s != FKStatus.CONVERGED]
        return f"{failed} of {total} configurations failed: " + "; ".join(parts)


def leg_vectors(geometry: Geometry, poses: np.ndarray) -> np.ndarray:
    """Leg vectors B_i → P_i in {W}.

    Parameters
    ----------
    geometry : Geometry
    poses : (..., 6) array_like, rad and mm

    Returns
    -------
    legs : (..., 6, 3) ndarray, mm, in {W}
    """
    return leg_vectors_from_joints(geometry.base_joints_world, geometry.platform_joints, poses)


def leg_lengths(geometry: Geometry, poses: np.ndarray) -> np.ndarray:
    """Leg lengths q (..., 6), mm, for poses (..., 6)."""
    return np.linalg.norm(leg_vectors(geometry, poses), axis=-1)


def inverse_kinematics(geometry: Geometry, poses: np.ndarray) -> np.ndarray:
    """Encoder readings for poses of {P} in {W}.

    Parameters
    ----------
    geometry : Geometry
    poses : (..., 6) array_like
        (Ω_x, Ω_y, Ω_z) rad, (P_x, P_y, P_z) mm.

    Returns
    -------
    dq : (..., 6) ndarray, mm
        Δq_i = |B_i P_i| − q_off,i. Readings outside ``geometry.stroke`` are
        returned as they are; use :func:`within_stroke` to test them.

    Examples
    --------
    >>> g = Geometry.load("pmc-design")
    >>> bool(np.allclose(inverse_kinematics(g, g.home_pose), 0.0, atol=1e-9))
    True
    """
    return leg_lengths(geometry, poses) - geometry.leg_offsets


def within_stroke(geometry: Geometry, dq: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """True where every reading of (..., 6) ``dq`` [mm] lies in the stroke shrunk by ``margin`` mm."""
    dq = check_encoder_readings(dq)
    lower, upper = geometry.stroke
    tolerance = STROKE_TOLERANCE_MM - margin
    return np.all((dq >= lower - tolerance) & (dq <= upper + tolerance), axis=-1)


def leg_jacobian(geometry: Geometry, poses: np.ndarray) -> np.ndarray:
    """∂q/∂x, the leg lengths' derivative with respect to the pose.

    Parameters
    ----------
    geometry : Geometry
    poses : (..., 6) array_like, rad and mm

    Returns
    -------
    jacobian : (..., 6, 6) ndarray
        Row i: ∂q_i/∂(Ω_x, Ω_y, Ω_z) in mm/rad, then ∂q_i/∂(P_x, P_y, P_z), unitless.
    """
    return leg_jacobian_from_joints(geometry.base_joints_world, geometry.platform_joints, poses)


def _newton(
    geometry: Geometry,
    dq: np.ndarray,
    guesses: np.ndarray | None,
    tolerance: float,
    max_iterations: int,
    check_stroke: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Run the compiled Newton kernel on flat (n, 6) readings; ``guesses=None``: from home."""
    from calib.machine import _kernels  # numba is loaded where a kernel is first called, not with the module

    if guesses is None:
        guesses = np.empty((0, 6))
        home, home_inverse = geometry.home_pose, geometry.home_inverse_jacobian
    else:
        home, home_inverse = np.zeros(6), np.zeros((6, 6))
    lower, upper = geometry.stroke if check_stroke else (-np.inf, np.inf)
    stroke = np.array([lower - STROKE_TOLERANCE_MM, upper + STROKE_TOLERANCE_MM])
    arg, outputs = _kernels.arg, fk_outputs(dq.shape[0])
    joints = (geometry.base_joints_world, geometry.platform_joints, geometry.leg_offsets)
    arrays = (*joints, dq, guesses, home, home_inverse)
    limits = fk_limits(tolerance, max_iterations)
    n_chunks = max(1, min(dq.shape[0], 64 * _kernels.nb.get_num_threads()))
    _kernels.forward_batch(n_chunks, *map(arg, arrays), stroke, *limits, arg(geometry.leg_signs), *outputs)
    return outputs


def _result(poses: np.ndarray, iterations: np.ndarray, residuals: np.ndarray, status: np.ndarray):
    """The :class:`ForwardKinematicsResult` of a Newton kernel's outputs."""
    return ForwardKinematicsResult(poses, status == FKStatus.CONVERGED, status, iterations, residuals)


def home_pose(geometry: Geometry) -> np.ndarray:
    """Pose (6,) of {P} in {W} with every encoder at zero, rad and mm.

    Raises
    ------
    ValueError
        If the legs at q_off do not close on the machine's assembly mode
        (:attr:`Geometry.leg_signs`).
    """
    return np.array(geometry.home_pose)  # solved (interpreted) and kept by the geometry


def forward_kinematics(
    geometry: Geometry,
    dq: np.ndarray,
    guess: np.ndarray | None = None,
    *,
    tolerance: float = FK_TOLERANCE_MM,
    max_iterations: int = FK_MAX_ITERATIONS,
    check_stroke: bool = True,
) -> ForwardKinematicsResult:
    """Poses of {P} in {W} from encoder readings (batched Newton–Raphson).

    Parameters
    ----------
    geometry : Geometry
    dq : (..., 6) array_like, mm
        Encoder readings Δq_i.
    guess : (..., 6) or (6,) array_like, optional
        Starting poses (rad, mm); default: the home pose.
    tolerance : float, mm
        Converged when every leg residual is below it.
    max_iterations : int
        Newton iterations before giving up.
    check_stroke : bool
        Flag readings outside ``geometry.stroke`` (status ``OUTSIDE_STROKE``).

    Returns
    -------
    ForwardKinematicsResult
        ``poses`` (..., 6) with NaN where a configuration did not converge,
        left the stroke, hit a singularity or landed on another assembly mode;
        ``converged``, ``status``, ``iterations`` and ``residual`` per configuration.

    Examples
    --------
    >>> g = Geometry.load("pmc-design")
    >>> x = g.home_pose + [0.01, 0.0, 0.02, 30.0, -20.0, 10.0]
    >>> result = forward_kinematics(g, inverse_kinematics(g, x))
    >>> result.success, bool(np.max(np.abs(result.poses - x)) < 1e-9)
    (True, True)
    """
    dq = check_encoder_readings(dq)
    batch_shape = dq.shape[:-1]
    flat = dq.reshape(-1, 6)
    guesses = None
    if guess is not None:
        guess = check_poses(guess, "guess")
        try:
            guesses = np.broadcast_to(guess, dq.shape).reshape(-1, 6)
        except ValueError:
            raise HexcalError(f"guess: expected shape (6,) or {dq.shape} to match dq, got {guess.shape}") from None
    poses, iterations, residuals, status = _newton(geometry, flat, guesses, tolerance, max_iterations, check_stroke)
    return _result(poses.reshape((*batch_shape, 6)), *(a.reshape(batch_shape) for a in (iterations, residuals, status)))


#: Halvings of a path step before :func:`follow_path` gives up on a configuration.
FOLLOW_MAX_HALVINGS = 8


def follow_path(
    geometry: Geometry,
    dq: np.ndarray,
    start: np.ndarray,
    *,
    tolerance: float = FK_TOLERANCE_MM,
    max_iterations: int = FK_MAX_ITERATIONS,
    max_halvings: int = FOLLOW_MAX_HALVINGS,
) -> ForwardKinematicsResult:
    """Poses along a path of encoder readings, as the machine moves along it (continuation).

    Unlike :func:`forward_kinematics`, which solves every configuration on its
    own, each configuration here starts from the one before, the first from
    ``start``, and a step Newton cannot take at once is split in halves, so
    the poses stay on the branch the machine follows however far the path
    goes: a machine moved along a path does not jump between solutions.

    Parameters
    ----------
    geometry : Geometry
    dq : (n, 6) array_like, mm
        Encoder readings along the path, in order (consecutive readings should
        be close, e.g. the samples of a move).
    start : (6,) array_like, rad and mm
        Pose of {P} in {W} where the machine is before the path.
    max_halvings : int
        A step is split into at most 2**max_halvings pieces.

    Returns
    -------
    ForwardKinematicsResult
        After the first configuration that cannot be reached, every later one
        is NaN with its status. The stroke is not checked (the path is what the
        legs did).
    """
    from calib.machine import _kernels  # numba is loaded where a kernel is first called, not with the module

    dq = check_encoder_readings(dq).reshape(-1, 6)
    start = check_poses(start, "start").reshape(6)
    arg, outputs = _kernels.arg, fk_outputs(dq.shape[0])
    arrays = (geometry.base_joints_world, geometry.platform_joints, geometry.leg_offsets, dq, start)
    limits = fk_limits(tolerance, max_iterations)
    _kernels.follow_path(*map(arg, arrays), limits, arg(geometry.leg_signs), int(max_halvings), *outputs)
    return _result(*outputs)


def point_positions(poses: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Positions in {W} of points fixed in {P}.

    Parameters
    ----------
    poses : (..., 6) array_like, rad and mm
    points : (m, 3) or (3,) array_like, mm, in {P}

    Returns
    -------
    positions : (..., m, 3) or (..., 3) ndarray, mm, in {W}
    """
    poses = check_poses(poses)
    points = np.asarray(points, dtype=float)
    R = rotation_matrix(poses[..., :3])
    if points.ndim == 1:
        return poses[..., 3:] + np.einsum("...jk,k->...j", R, points)
    return poses[..., None, 3:] + np.einsum("...jk,ik->...ij", R, points)


def probe_position(geometry: Geometry, poses: np.ndarray) -> np.ndarray:
    """The probe ball ᴾP_E in {W}, (..., 3) mm, for poses (..., 6)."""
    return point_positions(poses, geometry.probe_ball)


def indicator_positions(geometry: Geometry, poses: np.ndarray) -> np.ndarray:
    """The three indicator balls in {W}, (..., 3, 3) mm, for poses (..., 6)."""
    return point_positions(poses, geometry.indicator_balls)
