"""Constraint operators, the exact observation matrix and the calibration equations."""

from __future__ import annotations

import numpy as np
import pytest

from calib import (
    C1,
    C3,
    CalibrationEquations,
    ConstraintOperator,
    KinematicsError,
    forward_kinematics,
    inverse_kinematics,
    observation_matrix,
    pose_parameter_jacobian,
    probe_position,
)
from calib.estimation.equations import FD_STEP_MM, PAPER_FD_STEP_MM
from calib.machine.workspace import sample_poses

TILT_AND_HEIGHT = ConstraintOperator("tilt-height", (1, 1, 0, 0, 0, 1), frame="platform")


def test_presets():
    assert C3.n_equations == 3 and C3.held_coordinates == ("wx", "wy", "pz")
    assert C3.free_coordinates == ("wz", "px", "py")
    np.testing.assert_array_equal(np.diag(C3.matrix), [1, 1, 0, 0, 0, 1])
    assert C1.n_equations == 1 and C1.equation_names == ("E_pz",)
    assert len(C3.parameter_names) == 36 and len(C1.parameter_names) == 39
    assert ConstraintOperator.from_name("c1") is C1
    with pytest.raises(ValueError, match="expected one of"):
        ConstraintOperator.from_name("C2")
    with pytest.raises(ValueError, match="at least one"):
        ConstraintOperator("none", (0, 0, 0, 0, 0, 0))
    with pytest.raises(ValueError, match="exactly"):
        ConstraintOperator("bad", (1, 0, 0, 0, 0, 1), via_indicators=True)


def test_observables(design, rng):
    poses = sample_poses(design, 20, rng)
    heights = C3.observables(design, poses)
    assert heights.shape == (20, 3)
    # three ball heights determine tilt and height: same tilt and height, same heights
    moved = poses.copy()
    moved[:, 2:5] += rng.normal(size=(20, 3))  # Ω_z, P_x, P_y free
    np.testing.assert_allclose(C3.observables(design, moved), heights, atol=1e-9)
    np.testing.assert_array_equal(C1.observables(design, poses)[:, 0], probe_position(design, poses)[:, 2])
    np.testing.assert_array_equal(TILT_AND_HEIGHT.observables(design, poses), poses[:, [0, 1, 5]])


def test_exact_jacobians_match_the_reference(reference_machine, reference_poses, reference_dir):
    dq = reference_poses["dq"][:20]
    expected = np.loadtxt(reference_dir / "probe-height-jacobian.csv", delimiter=",", skiprows=1)
    probe = observation_matrix(reference_machine, C1, dq)
    scale = np.abs(expected).max()
    np.testing.assert_allclose(probe.matrix, expected, rtol=0, atol=1e-9 * scale)
    held = np.loadtxt(reference_dir / "held-coordinates-jacobian.csv", delimiter=",", skiprows=1)
    assert held[:, 0].tolist() == np.repeat(np.arange(20), 3).tolist()
    held = held[:, 2:].reshape(20, 3, 36)
    tilt = observation_matrix(reference_machine, TILT_AND_HEIGHT, dq)
    np.testing.assert_allclose(tilt.jacobian, held, rtol=0, atol=1e-9 * np.abs(held).max())


@pytest.mark.parametrize("operator", [C1, C3, TILT_AND_HEIGHT], ids=lambda o: o.name)
@pytest.mark.parametrize("machine", ["design", "perturbed"])
def test_exact_matches_finite_differences(design, operator, machine):
    geometry = design if machine == "design" else design.perturbed(11)
    poses = sample_poses(geometry, 30, rng=5)
    dq = inverse_kinematics(geometry, poses)
    exact = observation_matrix(geometry, operator, dq).matrix
    norm = np.linalg.norm(exact, 2)
    central = observation_matrix(geometry, operator, dq, method="central", step=FD_STEP_MM).matrix
    accurate_error = np.abs(central - exact).max() / norm
    assert accurate_error <= 1e-6
    paper = observation_matrix(geometry, operator, dq, method="forward", step=PAPER_FD_STEP_MM).matrix
    paper_error = np.abs(paper - exact).max() / norm
    assert paper_error <= 1e-6
    # the paper's forward step loses digits to rounding: visibly worse than the central one
    assert paper_error > 3 * accurate_error


def test_sigma_weights_rows(design, rng):
    dq = inverse_kinematics(design, sample_poses(design, 4, rng))
    plain = observation_matrix(design, C3, dq).jacobian
    weighted = observation_matrix(design, C3, dq, sigma=[0.001, 0.002, 0.004]).jacobian
    np.testing.assert_allclose(weighted, plain / np.array([0.001, 0.002, 0.004])[None, :, None])
    with pytest.raises(ValueError, match="sigma"):
        observation_matrix(design, C3, dq, sigma=-1.0)


def test_pose_parameter_jacobian_moves_the_pose(design, rng):
    """First-order prediction of the pose change when parameters change, readings held."""
    poses = sample_poses(design, 10, rng)
    dq = inverse_kinematics(design, poses)
    delta = rng.normal(scale=1e-3, size=39)
    changed = design.from_parameters(design.parameters() + delta, design)
    moved = forward_kinematics(changed, dq).poses
    predicted = poses + pose_parameter_jacobian(design, poses) @ delta
    np.testing.assert_allclose(moved, predicted, atol=1e-7)


def test_unreachable_configurations_raise(design):
    dq = np.zeros((2, 6))
    dq[1, 0] = 500.0
    with pytest.raises(KinematicsError, match="configurations \\[1\\]"):
        observation_matrix(design, C1, dq)


@pytest.mark.parametrize("operator", [C1, C3], ids=lambda o: o.name)
def test_calibration_equations(design, operator):
    """Residuals vanish at the truth; the exact Jacobian matches finite differences."""
    truth = design.perturbed(3)
    rng = np.random.default_rng(9)
    planes = np.repeat([0, 1, 2], 8)
    poses = sample_poses(truth, planes.size, rng)
    dq = inverse_kinematics(truth, poses)
    # deviations: what the truth's held quantities do relative to a per-plane value
    set_values = np.array([[0.5] * operator.n_equations, [-1.0] * operator.n_equations, [2.0] * operator.n_equations])
    deviations = operator.observables(truth, poses) - set_values[planes]
    sigma = 0.0005
    equations = CalibrationEquations(design, operator, dq, planes, deviations, sigma=sigma)
    theta_true = np.concatenate([truth.parameters(operator.parameter_names), set_values.reshape(-1)])
    np.testing.assert_allclose(equations.residuals(theta_true), 0.0, atol=1e-9 / sigma)
    theta = equations.initial_unknowns()
    assert theta.size == equations.n_unknowns == len(operator.parameter_names) + 3 * operator.n_equations
    jacobian = equations.jacobian(theta)
    numeric = np.empty_like(jacobian)
    for j in range(theta.size):
        step = np.zeros(theta.size)
        step[j] = 1e-4
        numeric[:, j] = (equations.residuals(theta + step) - equations.residuals(theta - step)) / 2e-4
    np.testing.assert_allclose(jacobian, numeric, rtol=0, atol=1e-6 * np.linalg.norm(jacobian, 2))
    with pytest.raises(ValueError, match="planes: expected one label"):
        CalibrationEquations(design, operator, dq, planes[:-1])
