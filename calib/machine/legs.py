"""The legs on plain arrays (joints and poses, no :class:`~calib.machine.geometry.Geometry`).

What a machine's geometry needs of the kinematics — its legs' vectors (the assembly mode), the home pose and
the leg Jacobian there — with the forward kinematics' settings and outcome codes. It lies below
:mod:`~calib.machine.geometry`, which uses it; :mod:`~calib.machine.kinematics` spells the same for a Geometry.
Joints come as ``base_world`` (6, 3), B_i in {W}, and ``platform`` (6, 3), P_i in {P}, mm.
"""

from __future__ import annotations

import enum

import numpy as np

from calib._checks import check_poses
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


class FKStatus(enum.IntEnum):
    """Outcome of the forward kinematics for one configuration.

    The kernels' status codes (:mod:`calib.machine._kernels`, imported only where a kernel is called: numba is
    loaded on first use); ``tests/test_project.py`` checks that they agree.
    """

    CONVERGED = 0
    MAX_ITERATIONS = 1
    SINGULAR = 2
    DIVERGED = 3
    OUTSIDE_STROKE = 4
    OTHER_ASSEMBLY = 5


#: Each :class:`FKStatus` in words.
STATUS_TEXT = {
    FKStatus.CONVERGED: "converged",
    FKStatus.MAX_ITERATIONS: "did not converge within the iteration limit",
    FKStatus.SINGULAR: "singular leg Jacobian",
    FKStatus.DIVERGED: "Newton iteration diverged",
    FKStatus.OUTSIDE_STROKE: "encoder readings outside the stroke",
    FKStatus.OTHER_ASSEMBLY: "converged to another assembly mode (legs flipped)",
}


def leg_vectors_from_joints(base_world: np.ndarray, platform: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Leg vectors B_i → P_i in {W}, (..., 6, 3) mm, for poses (..., 6) (rad and mm)."""
    poses = check_poses(poses)
    R = rotation_matrix(poses[..., :3])
    platform_world = np.einsum("...jk,ik->...ij", R, platform)
    return poses[..., None, 3:] + platform_world - base_world


def leg_jacobian_from_joints(base_world: np.ndarray, platform: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """∂q/∂x (..., 6, 6) for poses (..., 6), by the compiled kernel; rows as
    :func:`calib.machine.kinematics.leg_jacobian`'s."""
    from calib.machine import _kernels  # numba is loaded where a kernel is first called, not with the module

    poses = check_poses(poses)
    flat = _kernels.arg(poses.reshape(-1, 6))
    lengths = np.empty((flat.shape[0], 6))
    jacobians = np.empty((flat.shape[0], 6, 6))
    _kernels.jacobians_batch(_kernels.arg(base_world), _kernels.arg(platform), flat, lengths, jacobians)
    return jacobians.reshape((*poses.shape[:-1], 6, 6))


def fk_limits(tolerance: float = FK_TOLERANCE_MM, max_iterations: int = FK_MAX_ITERATIONS) -> tuple:
    """The Newton settings as the kernels take them: (tolerance, max_iterations, max_step_rad, max_step_mm,
    singular_ratio)."""
    return float(tolerance), int(max_iterations), FK_MAX_STEP_RAD, FK_MAX_STEP_MM, FK_SINGULAR_RATIO


def fk_outputs(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The arrays a Newton kernel fills for n configurations: poses (n, 6), iterations, residuals, status (n,)."""
    return np.empty((n, 6)), np.empty(n, dtype=np.int64), np.empty(n), np.empty(n, dtype=np.int64)


def home_pose_from_joints(
    base_world: np.ndarray, platform: np.ndarray, offsets: np.ndarray, guess: np.ndarray, leg_signs: np.ndarray
) -> tuple[np.ndarray, FKStatus, float]:
    """The pose (6,) with every encoder at zero, Newton from ``guess`` on the assembly mode ``leg_signs``; with
    its :class:`FKStatus` and largest leg residual, mm (the pose is NaN unless converged).

    One configuration, interpreted (:mod:`calib.machine._interpreted`): the compiled kernel's bits without
    loading numba (reading a machine file needs its home pose, and often nothing compiled).
    """
    from calib.machine._interpreted import kernel

    arg = kernel("arg")
    poses, _, residual, status = outputs = fk_outputs(1)
    joints = (arg(base_world), arg(platform), arg(offsets))
    start = (np.zeros((1, 6)), arg(guess[None]), np.zeros(6), np.zeros((6, 6)), np.array([-np.inf, np.inf]))
    kernel("_forward_range")(0, 1, *joints, *start, *fk_limits(), arg(leg_signs), *outputs)
    return poses[0], FKStatus(status[0]), float(residual[0])
