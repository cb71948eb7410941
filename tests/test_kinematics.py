"""Inverse and forward kinematics, probe positions: round trips and the reference vectors."""

from __future__ import annotations

import numpy as np
import pytest

from calib import (
    FKStatus,
    forward_kinematics,
    indicator_positions,
    inverse_kinematics,
    leg_jacobian,
    probe_position,
    rotation_matrix,
    within_stroke,
)
from calib.machine.rotation import angles_from_matrix
from calib.machine.workspace import sample_poses, workspace_summary

N_ROUND_TRIP = 10_000


@pytest.mark.parametrize("machine", ["design", "perturbed-1", "perturbed-2", "perturbed-3"])
def test_forward_of_inverse_is_identity(design, machine):
    """10 000 seeded poses spanning the stroke, guess=None: ≤ 1e-9 mm and ≤ 1e-12 rad."""
    seed = 0 if machine == "design" else int(machine.split("-")[1])
    geometry = design if machine == "design" else design.perturbed(1000 + seed)
    poses = sample_poses(geometry, N_ROUND_TRIP, rng=seed)
    dq = inverse_kinematics(geometry, poses)
    # the sample spans the stroke
    assert np.all(dq.min(axis=0) < geometry.stroke[0] + 5.0)
    assert np.all(dq.max(axis=0) > geometry.stroke[1] - 5.0)
    result = forward_kinematics(geometry, dq)
    assert result.success, result.message
    error = np.abs(result.poses - poses)
    assert error[:, :3].max() <= 1e-12
    assert error[:, 3:].max() <= 1e-9
    assert result.residual.max() < 1e-11
    assert result.iterations.max() <= 6


def test_inverse_of_forward_is_identity(design, rng):
    """Arbitrary readings: every pose returned closes the loops; the rest are flagged NaN."""
    dq = rng.uniform(-60.0, 60.0, (2000, 6))
    result = forward_kinematics(design, dq)
    ok = result.converged
    assert 0.5 < ok.mean() < 1.0  # some of these leg combinations have no assembly
    np.testing.assert_allclose(inverse_kinematics(design, result.poses[ok]), dq[ok], atol=1e-10)
    assert np.all(np.isnan(result.poses[~ok]))
    assert np.all(result.residual[~ok] > 1e-3)


def test_reference_encoders_poses_and_probe(reference_machine, reference_poses):
    poses, dq, probe = reference_poses["poses"], reference_poses["dq"], reference_poses["probe"]
    np.testing.assert_allclose(inverse_kinematics(reference_machine, poses), dq, rtol=0, atol=1e-9)
    result = forward_kinematics(reference_machine, dq)
    assert result.success, result.message
    np.testing.assert_allclose(result.poses[:, 3:], poses[:, 3:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.poses[:, :3], poses[:, :3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(probe_position(reference_machine, poses), probe, rtol=0, atol=1e-9)


def test_batch_shapes_and_guess(design, rng):
    poses = sample_poses(design, 24, rng).reshape(2, 3, 4, 6)
    dq = inverse_kinematics(design, poses)
    assert dq.shape == (2, 3, 4, 6)
    result = forward_kinematics(design, dq, guess=poses + 1e-3)
    assert result.poses.shape == (2, 3, 4, 6) and result.converged.shape == (2, 3, 4)
    np.testing.assert_allclose(result.poses, poses, atol=1e-9)
    single = forward_kinematics(design, dq[0, 0, 0])
    assert single.poses.shape == (6,) and bool(single.converged)
    assert probe_position(design, poses).shape == (2, 3, 4, 3)
    assert indicator_positions(design, poses).shape == (2, 3, 4, 3, 3)
    with pytest.raises(ValueError, match=r"guess: expected shape"):
        forward_kinematics(design, dq, guess=np.zeros((5, 6)))


def test_failures_are_flagged_never_passed_off_as_poses(design):
    dq = np.zeros((4, 6))
    dq[1] = inverse_kinematics(design, design.home_pose - [0, 0, 0, 0, 0, 200.0])  # below the stroke
    dq[2] = [150.0, -150.0, 150.0, -150.0, 150.0, -150.0]  # inside the stroke, no assembly
    dq[3, 0] = np.nan
    with pytest.raises(ValueError, match="dq: expected finite"):
        forward_kinematics(design, dq)
    result = forward_kinematics(design, dq[:3])
    assert result.converged.tolist() == [True, False, False]
    assert result.status[1] == FKStatus.OUTSIDE_STROKE
    assert result.status[2] != FKStatus.CONVERGED
    assert np.all(np.isnan(result.poses[1:])) and not np.any(np.isnan(result.poses[0]))
    assert not result.success and "2 of 3 configurations failed" in result.message
    # without the stroke check, an out-of-stroke reading that closes is solved
    relaxed = forward_kinematics(design, dq[:2], check_stroke=False)
    assert relaxed.success
    np.testing.assert_allclose(inverse_kinematics(design, relaxed.poses), dq[:2], atol=1e-9)


def test_other_assembly_mode_is_flagged(design):
    """Started on the mirror image above the base, Newton converges there: flagged."""
    mirror = np.array(design.home_pose)
    mirror[5] = 2 * design.base_origin[2] - mirror[5]
    result = forward_kinematics(design, np.zeros(6), guess=mirror)
    assert result.status == FKStatus.OTHER_ASSEMBLY and not result.converged


def test_non_convergence_is_flagged(design):
    result = forward_kinematics(design, np.full(6, 30.0), max_iterations=1)
    assert result.status == FKStatus.MAX_ITERATIONS and np.isnan(result.poses).all()


def test_leg_jacobian_matches_finite_differences(design, rng):
    poses = sample_poses(design, 5, rng)
    analytic = leg_jacobian(design, poses)
    step = 1e-6
    for k in range(6):
        shift = np.zeros(6)
        shift[k] = step
        numeric = inverse_kinematics(design, poses + shift) - inverse_kinematics(design, poses - shift)
        numeric /= 2 * step
        np.testing.assert_allclose(analytic[:, :, k], numeric, rtol=1e-6, atol=1e-7)


def test_rotation_convention_is_z_y_x(rng):
    angles = rng.uniform(-1.0, 1.0, (50, 3))
    R = rotation_matrix(angles)
    cx, cy, cz = np.cos(angles).T
    sx, sy, sz = np.sin(angles).T
    zero, one = np.zeros(50), np.ones(50)
    Rx = np.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], -1).reshape(-1, 3, 3)
    Ry = np.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], -1).reshape(-1, 3, 3)
    Rz = np.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], -1).reshape(-1, 3, 3)
    np.testing.assert_allclose(R, Rz @ Ry @ Rx, atol=1e-15)
    np.testing.assert_allclose(angles_from_matrix(R), angles, atol=1e-12)


def test_workspace_summary(design):
    summary = workspace_summary(design)
    assert np.all(summary.reach[:, 0] < 0.0) and np.all(summary.reach[:, 1] > 0.0)
    for axis in (3, 5):
        for end in (0, 1):
            pose = np.array(design.home_pose)
            pose[axis] += summary.reach[axis, end] * (1 - 1e-6)
            assert within_stroke(design, inverse_kinematics(design, pose))
            pose[axis] += summary.reach[axis, end] * 1e-3
            assert not within_stroke(design, inverse_kinematics(design, pose))


def test_sample_poses_is_seeded(design):
    np.testing.assert_array_equal(sample_poses(design, 10, 3), sample_poses(design, 10, 3))
    with pytest.raises(ValueError, match="within the stroke"):
        sample_poses(design, 10, 0, half_widths=(0, 0, 0, 0, 0, 0), margin=200.0)


def test_geometry_home_pose_is_cached_and_read_only(design):
    assert design.home_pose is design.home_pose
    with pytest.raises(ValueError):
        design.home_pose[0] = 1.0
    # the cached pose is the one every encoder at zero reaches
    np.testing.assert_allclose(inverse_kinematics(design, design.home_pose), 0.0, atol=1e-9)
    assert design.home_pose[5] < design.base_origin[2]  # hanging below the base
