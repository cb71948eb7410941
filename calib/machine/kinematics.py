"""Inverse and forward kinematics of the hexapod, and the probe ball's position.

Poses are x = (Ω_x, Ω_y, Ω_z [rad], P_x, P_y, P_z [mm]) of {P} in {W} with
R = Rz(Ω_z)·Ry(Ω_y)·Rx(Ω_x) (conventions §4). Leg i runs from B_i (base, in {W}:
ᵂB_1 + ᴮB_i) to P_i (platform); its length is q_i = q_off,i + Δq_i where Δq_i
is the encoder reading.
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np

from calib._checks import check_encoder_readings, check_poses
from calib.errors import HexcalError
from calib.machine.geometry import Geometry
from calib.machine.rotation import rotation_matrix

#: Default convergence tolerance of the forward kinematics: every leg residual below it, mm.
FK_TOLERANCE_MM = 1e-11
#: Newton iterations before a configuration counts as not converged.
FK_MAX_ITERATIONS = 50
#: A Newton step is scaled down so that no angle moves more than this, rad …
FK_MAX_STEP_RAD = 0.2
#: … and no position more than this, mm (keeps far guesses from jumping branches).
FK_MAX_STEP_MM = 200.0
#: Smallest pivot ratio of the (scaled) leg Jacobian before a pose counts as singular.
FK_SINGULAR_RATIO = 1e-10
#: Encoder readings may exceed the stroke by this much (rounding), mm.
STROKE_TOLERANCE_MM = 1e-9


#: How :func:`home_pose` names a machine's assembly mode.
_ASSEMBLY_TEXT = {
    "hanging": "hanging below the base",
    "standing": "standing above the base",
    "mixed": "on the reference pose's assembly",
}


class FKStatus(enum.IntEnum):
    """Outcome of the forward kinematics for one configuration.

    The kernels' status codes (:mod:`calib.machine._kernels`, which this module imports only where a kernel is called:
    numba is loaded on first use); ``tests/test_project.py`` checks that they agree.
    """

    CONVERGED = 0
    MAX_ITERATIONS = 1
    SINGULAR = 2
    DIVERGED = 3
    OUTSIDE_STROKE = 4
    OTHER_ASSEMBLY = 5


_STATUS_TEXT = {
    FKStatus.CONVERGED: "converged",
    FKStatus.MAX_ITERATIONS: "did not converge within the iteration limit",
    FKStatus.SINGULAR: "singular leg Jacobian",
    FKStatus.DIVERGED: "Newton iteration diverged",
    FKStatus.OUTSIDE_STROKE: "encoder readings outside the stroke",
    FKStatus.OTHER_ASSEMBLY: "converged to another assembly mode (legs flipped)",
}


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
        parts = [f"{n} {_STATUS_TEXT[s]}" for s, n in counts.items() if s != FKStatus.CONVERGED]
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
    poses = check_poses(poses)
    R = rotation_matrix(poses[..., :3])
    platform_world = np.einsum("...jk,ik->...ij", R, geometry.platform_joints)
    return poses[..., None, 3:] + platform_world - geometry.base_joints_world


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
    from calib.machine import _kernels  # numba is loaded where a kernel is first called, not with the module

    poses = check_poses(poses)
    flat = _kernels.arg(poses.reshape(-1, 6))
    lengths = np.empty((flat.shape[0], 6))
    jacobians = np.empty((flat.shape[0], 6, 6))
    _kernels.jacobians_batch(
        _kernels.arg(geometry.base_joints_world),
        _kernels.arg(geometry.platform_joints),
        flat,
        lengths,
        jacobians,
    )
    return jacobians.reshape((*poses.shape[:-1], 6, 6))


def _initial_home_guess(geometry: Geometry) -> np.ndarray:
    """The reference pose, or a level pose with the platform centred under the base, legs near q_off."""
    if geometry.reference_pose is not None:
        return np.array(geometry.reference_pose, dtype=float)
    base = geometry.base_joints_world
    platform = geometry.platform_joints
    position = base.mean(axis=0) - platform.mean(axis=0)
    horizontal = np.linalg.norm((position[:2] + platform[:, :2]) - base[:, :2], axis=-1)
    drop = np.sqrt(np.maximum(geometry.leg_offsets**2 - horizontal**2, 1.0))
    position[2] = np.mean(base[:, 2] - platform[:, 2] - drop)
    return np.r_[0.0, 0.0, 0.0, position]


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

    n = dq.shape[0]
    if guesses is None:
        guesses = np.empty((0, 6))
        home, home_inverse = geometry.home_pose, geometry.home_inverse_jacobian
    else:
        home, home_inverse = np.zeros(6), np.zeros((6, 6))
    lower, upper = geometry.stroke
    stroke = np.array([lower - STROKE_TOLERANCE_MM, upper + STROKE_TOLERANCE_MM])
    if not check_stroke:
        stroke = np.array([-np.inf, np.inf])
    poses = np.empty((n, 6))
    iterations = np.empty(n, dtype=np.int64)
    residuals = np.empty(n)
    status = np.empty(n, dtype=np.int64)
    _kernels.forward_batch(
        _kernels.arg(geometry.base_joints_world),
        _kernels.arg(geometry.platform_joints),
        _kernels.arg(geometry.leg_offsets),
        _kernels.arg(dq),
        _kernels.arg(guesses),
        _kernels.arg(home),
        _kernels.arg(home_inverse),
        stroke,
        float(tolerance),
        int(max_iterations),
        FK_MAX_STEP_RAD,
        FK_MAX_STEP_MM,
        FK_SINGULAR_RATIO,
        _kernels.arg(geometry.leg_signs),
        max(1, min(n, 64 * _kernels.nb.get_num_threads())),
        poses,
        iterations,
        residuals,
        status,
    )
    return poses, iterations, residuals, status


def home_pose(geometry: Geometry) -> np.ndarray:
    """Pose (6,) of {P} in {W} with every encoder at zero, rad and mm.

    Raises
    ------
    ValueError
        If the legs at q_off do not close on the machine's assembly mode
        (:attr:`Geometry.leg_signs`).
    """
    from calib.machine._interpreted import kernel

    # one configuration, interpreted: the compiled kernel's bits without loading numba (reading a machine file
    # needs its home pose, and often nothing compiled)
    poses, iterations, residual, status = np.empty((1, 6)), np.empty(1, dtype=np.int64), np.empty(1), np.empty(1, int)
    arg = kernel("arg")
    kernel("_forward_range")(
        0,
        1,
        arg(geometry.base_joints_world),
        arg(geometry.platform_joints),
        arg(geometry.leg_offsets),
        np.zeros((1, 6)),
        arg(_initial_home_guess(geometry)[None]),
        np.zeros(6),
        np.zeros((6, 6)),
        np.array([-np.inf, np.inf]),
        FK_TOLERANCE_MM,
        FK_MAX_ITERATIONS,
        FK_MAX_STEP_RAD,
        FK_MAX_STEP_MM,
        FK_SINGULAR_RATIO,
        arg(geometry.leg_signs),
        poses,
        iterations,
        residual,
        status,
    )
    if status[0] != FKStatus.CONVERGED:
        raise HexcalError(
            f"machine '{geometry.name}': the legs at their offsets (encoder zero) do not close on a "
            f"platform {_ASSEMBLY_TEXT[geometry.assembly]} ({_STATUS_TEXT[FKStatus(status[0])]}, residual "
            f"{residual[0]:.3g} mm); check legs.offset against the joint positions"
        )
    return poses[0]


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
    converged = status == FKStatus.CONVERGED
    return ForwardKinematicsResult(
        poses=poses.reshape((*batch_shape, 6)),
        converged=converged.reshape(batch_shape),
        status=status.reshape(batch_shape),
        iterations=iterations.reshape(batch_shape),
        residual=residuals.reshape(batch_shape),
    )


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
    n = dq.shape[0]
    poses = np.empty((n, 6))
    iterations = np.empty(n, dtype=np.int64)
    residuals = np.empty(n)
    status = np.empty(n, dtype=np.int64)
    _kernels.follow_path(
        _kernels.arg(geometry.base_joints_world),
        _kernels.arg(geometry.platform_joints),
        _kernels.arg(geometry.leg_offsets),
        _kernels.arg(dq),
        _kernels.arg(start),
        float(tolerance),
        int(max_iterations),
        FK_MAX_STEP_RAD,
        FK_MAX_STEP_MM,
        FK_SINGULAR_RATIO,
        _kernels.arg(geometry.leg_signs),
        int(max_halvings),
        poses,
        iterations,
        residuals,
        status,
    )
    return ForwardKinematicsResult(poses, status == FKStatus.CONVERGED, status, iterations, residuals)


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
