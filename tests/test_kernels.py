"""The compiled kernels' internals: the Newton step's written-out solve is the general solve, bit for bit."""

from __future__ import annotations

import numpy as np

from calib import forward_kinematics, inverse_kinematics, leg_jacobian
from calib.machine import _kernels
from calib.machine.workspace import sample_poses


def _matrices(design, rng) -> np.ndarray:
    """Leg Jacobians across the stroke, random matrices, and ones with zero entries, zero columns or equal rows."""
    jacobians = leg_jacobian(design, sample_poses(design, 300, rng=rng))
    random = rng.normal(size=(300, 6, 6))
    random[::3, 2, 4] = 0.0  # an elimination factor of exactly zero
    random[1::7, :, 3] = 0.0  # a zero pivot column: singular
    random[2::7, 5] = random[2::7, 1]  # equal rows: singular
    random[3::7, 1:, 0] = random[3::7, :1, 0]  # ties in the pivot search
    return np.concatenate([jacobians, random])


def test_newton_solve_is_the_general_solve_bit_for_bit(design, rng):
    """solve6_rows (the Newton step, written out on tuples) and solve6 give the same bits, singular cases included."""
    matrices = _matrices(design, rng)
    scales = 10.0 ** rng.uniform(-12, 3, size=len(matrices))  # residuals from converged to far
    scaled = np.array([_kernels._ANGLE_SCALE_MM] * 3 + [1.0] * 3)  # the angle columns, as solve6 scales them
    singular = 0
    for matrix, scale in zip(matrices, scales, strict=True):
        rhs = rng.normal(size=(6, 1)) * scale
        out = np.zeros((6, 1))
        ratio = _kernels.solve6(matrix, rhs, out, np.empty((6, 7)))
        rows = [(*(matrix[i] * scaled), rhs[i, 0]) for i in range(6)]
        ratio_one, solution = _kernels.solve6_rows(*rows)
        assert np.float64(ratio_one).view(np.int64) == np.float64(ratio).view(np.int64)
        if ratio == 0.0:
            singular += 1
            continue
        assert np.array_equal(np.array(solution).view(np.int64), out[:, 0].view(np.int64))
    assert 0 < singular < len(matrices) // 4  # both branches were taken


def test_forward_kinematics_of_one_configuration_or_many_is_the_same(design, rng):
    """Below SERIAL_BELOW configurations the batch runs on the calling thread: the same poses as in a large batch."""
    dq = inverse_kinematics(design, sample_poses(design, 3 * _kernels.SERIAL_BELOW, rng=rng))
    whole = forward_kinematics(design, dq)
    pieces = [forward_kinematics(design, dq[i : i + 7]) for i in range(0, len(dq), 7)]
    assert whole.success
    assert np.array_equal(np.concatenate([p.poses for p in pieces]), whole.poses)
    assert np.array_equal(np.concatenate([p.iterations for p in pieces]), whole.iterations)


def _bits(array) -> np.ndarray:
    return np.ascontiguousarray(array, dtype=np.float64).view(np.int64)


def test_an_interpreted_kernel_gives_the_compiled_bits(design, reference_machine, rng):
    """The home pose is solved by the Newton kernel's own Python source (no compiled code to load): the same
    poses, iterations, residuals and statuses as the compiled kernel, on machines far from the design too."""
    from calib.machine._interpreted import kernel as python_kernel
    from calib.machine.geometry import _initial_home_guess
    from calib.machine.kinematics import _newton, home_pose
    from calib.machine.legs import FK_MAX_ITERATIONS, FK_TOLERANCE_MM

    machines = [design, reference_machine]
    machines += [design.perturbed(rng, 5.0 * scale, 3.0 * scale) for scale in (0.1, 1.0, 10.0)]
    for machine in machines:
        guesses = np.repeat(_initial_home_guess(machine)[None], 8, axis=0)
        dq = np.vstack([np.zeros((1, 6)), rng.uniform(-120.0, 120.0, (7, 6))])  # some do not converge
        compiled = _newton(machine, dq, guesses, FK_TOLERANCE_MM, 40, False)
        interpreted = (np.empty((8, 6)), np.empty(8, dtype=np.int64), np.empty(8), np.empty(8, dtype=np.int64))
        kernel = python_kernel("_forward_range")
        kernel(0, 8, machine.base_joints_world, machine.platform_joints, machine.leg_offsets, dq, guesses,
               np.zeros(6), np.zeros((6, 6)), np.array([-np.inf, np.inf]), FK_TOLERANCE_MM, 40,
               *_limits(), machine.leg_signs, *interpreted)  # fmt: skip
        assert np.array_equal(_bits(compiled[0]), _bits(interpreted[0]))  # NaN where not converged, both
        assert np.array_equal(compiled[1], interpreted[1]) and np.array_equal(compiled[3], interpreted[3])
        assert np.array_equal(_bits(np.nan_to_num(compiled[2])), _bits(np.nan_to_num(interpreted[2])))
        home = _newton(machine, np.zeros((1, 6)), guesses[:1], FK_TOLERANCE_MM, FK_MAX_ITERATIONS, False)[0][0]
        assert np.array_equal(_bits(home_pose(machine)), _bits(home))


def _limits() -> tuple[float, float, float]:
    from calib.machine.legs import FK_MAX_STEP_MM, FK_MAX_STEP_RAD, FK_SINGULAR_RATIO

    return FK_MAX_STEP_RAD, FK_MAX_STEP_MM, FK_SINGULAR_RATIO
