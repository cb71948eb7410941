"""Calibration equations and the observation matrix (conventions §5, paper eqs. 4–5 and 18).

For configuration c on constraint plane k the held quantities keep their
plane's value: with h the operator's observables (:meth:`ConstraintOperator.observables`),
x_c = x(Δq_c, ρ) the forward kinematics and η_k the unknown held values of
plane k (one set per plane, conventions §8),

    g_c(ρ, η) = [h(x_c, ρ) − η_k − n̂_c] / σ = 0,

where n̂_c is the measured deviation of the held quantities from their set
values and σ the measurement standard deviation. The observation matrix
∂h/∂ρ is computed exactly by implicit differentiation of the leg-loop
equations Φ(x, ρ, Δq) = |B_i P_i| − q_off,i − Δq_i = 0:

    ∂x/∂ρ = −(∂Φ/∂x)⁻¹ ∂Φ/∂ρ,

and, for cross-checking, by finite differences of the forward kinematics.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Literal

import numpy as np

from calib._checks import check_array, check_encoder_readings, check_poses
from calib.errors import HexcalError
from calib.machine import _kernels
from calib.machine.geometry import Geometry
from calib.machine.kinematics import forward_kinematics
from calib.machine.parameters import ALL_PARAMETER_NAMES, parameter_index
from calib.machine.rotation import rotation_matrix
from calib.setup.constraints import ConstraintOperator

#: Step of the accurate central finite differences, mm (truncation and rounding balanced).
FD_STEP_MM = 1e-4
#: The paper's finite-difference step ε, mm (paper §2).
PAPER_FD_STEP_MM = 1e-6


class KinematicsError(HexcalError):
    """The forward kinematics failed for some configurations."""


def _parameter_layout() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each name of :data:`ALL_PARAMETER_NAMES`: (leg, kind, axis) for the compiled loop derivative.

    kind: q_off, base joint, platform joint, base origin (all legs) or probe ball
    (not in the loops); see :func:`calib.machine._kernels.pose_parameter_jacobian_batch`.
    """

    def layout(name: str) -> tuple[int, int, int]:
        if name.startswith("q_off"):
            return int(name[5:]) - 1, _kernels.KIND_OFFSET, 0
        if name.startswith(("W_B1", "PE")):
            return 0, _kernels.KIND_ORIGIN if name[0] == "W" else _kernels.KIND_PROBE, "xyz".index(name[-1])
        return int(name[1]) - 1, _kernels.KIND_BASE if name[0] == "B" else _kernels.KIND_PLATFORM, "xyz".index(name[2])

    leg, kind, axis = zip(*(layout(name) for name in ALL_PARAMETER_NAMES), strict=True)
    return np.array(leg), np.array(kind), np.array(axis)


_LEG, _KIND, _AXIS = _parameter_layout()
_PROBE_START = ALL_PARAMETER_NAMES.index("PEx")


def pose_parameter_jacobian(
    geometry: Geometry, poses: np.ndarray, parameters: Sequence[str] | None = None
) -> np.ndarray:
    """∂x/∂ρ with the encoder readings held: how the pose moves as parameters change.

    Parameters
    ----------
    geometry : Geometry
    poses : (..., 6) array_like, rad and mm
        Poses of {P} in {W} that close the leg loops (forward kinematics results).
    parameters : sequence of str
        Parameter names (default the machine's 39; the probe ball's columns are zero).

    Returns
    -------
    jacobian : (..., 6, p) ndarray
        Rows Ω_x, Ω_y, Ω_z (rad/mm), P_x, P_y, P_z (mm/mm); NaN at a singular pose.
    """
    poses = check_poses(poses)
    flat = _kernels.arg(poses.reshape(-1, 6))
    names = geometry.parameter_names if parameters is None else tuple(parameters)
    # with shared joints tied, a leader's coordinate moves its followers too: their columns add to its own
    followers = [
        (j, f"{name[0]}{follower + 1}{name[2]}")
        for j, name in enumerate(names)
        if name[0] in "BP" and not name.startswith("PE")
        for follower, leader in (geometry.tied_base if name[0] == "B" else geometry.tied_platform).items()
        if leader == int(name[1]) - 1
    ]
    columns = parameter_index([*names, *(follower for _, follower in followers)])
    out = np.empty((flat.shape[0], 6, columns.size))
    joints = _kernels.arg(geometry.base_joints_world), _kernels.arg(geometry.platform_joints)
    _kernels.pose_parameter_jacobian_batch(*joints, flat, _LEG[columns], _KIND[columns], _AXIS[columns], out)
    for k, (j, _) in enumerate(followers):
        out[:, :, j] += out[:, :, len(names) + k]
    return out[:, :, : len(names)].reshape((*poses.shape[:-1], 6, len(names)))


def point_jacobian(poses: np.ndarray, pose_jacobian: np.ndarray, points: np.ndarray) -> np.ndarray:
    """∂(ᵂ point)/∂ρ (n, 3, p) of points fixed in {P}, (3,) or one per configuration (n, 3)."""
    points = np.broadcast_to(np.asarray(points, dtype=float), (poses.shape[0], 3))
    out = np.empty((poses.shape[0], 3, pose_jacobian.shape[2]))
    _kernels.point_jacobian_batch(_kernels.arg(poses), _kernels.arg(pose_jacobian), _kernels.arg(points), out)
    return out


def observable_jacobian(
    geometry: Geometry,
    operator: ConstraintOperator,
    poses: np.ndarray,
    parameters: Sequence[str] | None = None,
    offsets: np.ndarray | None = None,
) -> np.ndarray:
    """Exact ∂h/∂ρ of the operator's observables, the encoder readings held.

    Parameters
    ----------
    geometry : Geometry
    operator : ConstraintOperator
    poses : (n, 6) array_like, rad and mm
        Poses that close the leg loops.
    parameters : sequence of str, optional
        Default: ``operator.parameter_names``.
    offsets : (n, m) array_like, optional, mm
        Per configuration, how far each contact point sits from its ball point
        along Z_P (see :meth:`ConstraintOperator.observables`).

    Returns
    -------
    jacobian : (n, k, p) ndarray
        Units: the observable's (mm or rad) per mm.
    """
    poses = check_array(poses, "poses", (6,)).reshape(-1, 6)
    names = operator.parameters_for(geometry) if parameters is None else tuple(parameters)
    columns = parameter_index(names)
    dx = pose_parameter_jacobian(geometry, poses, names)
    points = contact_points(geometry, operator, poses.shape[0], offsets)
    if operator.via_indicators:
        return np.stack([point_jacobian(poses, dx, points[:, m])[:, 2, :] for m in range(3)], axis=1)
    if operator.frame == "platform":
        return dx[:, operator.held_indices, :]
    ball = point_jacobian(poses, dx, points[:, 0])
    probe_columns = columns >= _PROBE_START
    if np.any(probe_columns):  # the probe ball's offset in {P} turns with the platform
        ball[:, :, probe_columns] += rotation_matrix(poses[:, :3])[:, :, _AXIS[columns[probe_columns]]]
    return np.concatenate([dx[:, :3, :], ball], axis=1)[:, operator.held_indices, :]


def contact_points(geometry: Geometry, operator: ConstraintOperator, n: int, offsets: np.ndarray | None) -> np.ndarray:
    """Contact points (n, m, 3) in {P}: the sensing balls moved by ``offsets`` (n, m) mm along Z_P."""
    balls = operator.sensing_points(geometry)
    points = np.broadcast_to(balls, (n, *balls.shape)).copy()
    if offsets is not None:
        points[:, :, 2] += np.asarray(offsets, dtype=float).reshape(n, len(balls))
    return points


@dataclasses.dataclass(frozen=True)
class ObservationMatrix:
    """The observation matrix of a set of configurations.

    Attributes
    ----------
    jacobian : (n, k, p) ndarray
        ∂h/∂ρ per configuration, equation and parameter, divided by σ.
    parameters : tuple of str
        Column names.
    equations : tuple of str
        Names of the k equations of a configuration.
    poses : (n, 6) ndarray
        Poses of {P} in {W} at which it was evaluated.
    values : (n, k) ndarray
        The observables h at those poses (not divided by σ).
    method : str
        ``"exact"`` or the finite-difference scheme and step.
    """

    jacobian: np.ndarray
    parameters: tuple[str, ...]
    equations: tuple[str, ...]
    poses: np.ndarray
    values: np.ndarray
    method: str

    @property
    def matrix(self) -> np.ndarray:
        """J (n·k, p): rows configuration-major, k equations each."""
        return self.jacobian.reshape(-1, self.jacobian.shape[-1])


def _solve_poses(geometry: Geometry, dq: np.ndarray, guess: np.ndarray | None) -> np.ndarray:
    result = forward_kinematics(geometry, dq, guess)
    if not result.success:
        failed = np.flatnonzero(~result.converged)
        raise KinematicsError(
            f"forward kinematics of machine '{geometry.name}': {result.message} "
            f"(configurations {failed[:10].tolist()}{' …' if failed.size > 10 else ''})"
        )
    return result.poses


def _sigma_row(sigma: float | np.ndarray | None, k: int) -> np.ndarray:
    if sigma is None:
        return np.ones(k)
    sigma = np.broadcast_to(np.asarray(sigma, dtype=float), (k,)).copy()
    if not np.all(np.isfinite(sigma) & (sigma > 0.0)):
        raise HexcalError(f"sigma: expected positive finite standard deviations, got {sigma.tolist()}")
    return sigma


def observation_matrix(
    geometry: Geometry,
    operator: ConstraintOperator,
    dq: np.ndarray,
    *,
    parameters: Sequence[str] | None = None,
    sigma: float | np.ndarray | None = None,
    method: Literal["exact", "central", "forward"] = "exact",
    step: float = FD_STEP_MM,
    guess: np.ndarray | None = None,
) -> ObservationMatrix:
    """Observation matrix ∂h/∂ρ of encoder readings under a constraint operator.

    Parameters
    ----------
    geometry : Geometry
        The model at which to linearise (ρ_0).
    operator : ConstraintOperator
    dq : (n, 6) array_like, mm
        Encoder readings of the configurations.
    parameters : sequence of str, optional
        Columns; default ``operator.parameter_names`` (36 or 39).
    sigma : float or (k,) array_like, optional
        Measurement standard deviation of each equation, in the equation's unit;
        rows are divided by it. Default: 1 (rows in the equations' own units).
    method : {"exact", "central", "forward"}
        Implicit differentiation, or central / forward finite differences of the
        forward kinematics with ``step`` (the paper used forward, ε = 1e-6).
    step : float, mm
        Finite-difference step.
    guess : (n, 6) array_like, optional
        Starting poses for the forward kinematics.

    Returns
    -------
    ObservationMatrix

    Raises
    ------
    KinematicsError
        If the forward kinematics fails for a configuration.

    Examples
    --------
    >>> from calib import C1, Geometry, inverse_kinematics
    >>> g = Geometry.load("pmc-design")
    >>> dq = inverse_kinematics(g, g.home_pose + [[0, 0, 0, 0, 0, 0], [0.01, 0, 0, 20, 0, 0]])
    >>> observation_matrix(g, C1, dq).matrix.shape
    (2, 39)
    """
    dq = check_encoder_readings(dq).reshape(-1, 6)
    names = operator.parameters_for(geometry) if parameters is None else tuple(parameters)
    columns = parameter_index(names)
    weights = 1.0 / _sigma_row(sigma, operator.n_equations)
    poses = _solve_poses(geometry, dq, guess)
    values = operator.observables(geometry, poses)
    if method == "exact":
        jacobian = observable_jacobian(geometry, operator, poses, names)
        label = "exact"
    elif method in ("central", "forward"):
        if not step > 0.0:
            raise HexcalError(f"step: expected a positive finite-difference step in mm, got {step}")
        rho = geometry.parameters(names)
        jacobian = np.empty((dq.shape[0], operator.n_equations, columns.size))
        for j in range(columns.size):

            def shifted(delta: float, j: int = j) -> np.ndarray:
                values_j = rho.copy()
                values_j[j] += delta
                model = Geometry.from_parameters(values_j, geometry, names)
                return operator.observables(model, _solve_poses(model, dq, poses))

            if method == "central":
                jacobian[:, :, j] = (shifted(step) - shifted(-step)) / (2.0 * step)
            else:
                jacobian[:, :, j] = (shifted(step) - values) / step
        label = f"{method} differences, step {step:g} mm"
    else:
        raise HexcalError(f"method: expected 'exact', 'central' or 'forward', got {method!r}")
    return ObservationMatrix(jacobian * weights[None, :, None], names, operator.equation_names, poses, values, label)


class CalibrationEquations:
    """Weighted calibration equations with one unknown held value per plane.

    The unknowns θ = (ρ_free, η): the free parameters ``parameters`` (mm), then the
    held values η (n_planes × k, plane-major, in the equations' units). Parameters
    not in ``parameters`` keep their value in ``model`` (the gauge).

    Parameters
    ----------
    model : Geometry
        Supplies the fixed parameters, the stroke and the indicator balls.
    operator : ConstraintOperator
    dq : (n, 6) array_like, mm
        Encoder readings.
    planes : (n,) array_like of int
        Constraint-plane label of every configuration.
    deviations : (n, k) array_like, optional
        n̂: measured deviation of the held quantities from their set values
        (heights in mm: positive when the ball is higher). Default zeros.
    sigma : float or (k,) array_like, optional
        Standard deviation of each equation, in its unit (default 1).
    parameters : sequence of str, optional
        Free parameters; default ``operator.parameter_names``.
    offsets : (n, m) array_like, optional, mm
        Contact offsets along Z_P from the readings, r − r_ref (see
        :meth:`ConstraintOperator.observables`): the exact way indicator readings
        enter (the held quantity is then the table height under the contact).

    Examples
    --------
    >>> from calib import C1, Geometry, inverse_kinematics
    >>> g = Geometry.load("pmc-design")
    >>> poses = g.home_pose + np.array([[0, 0, 0, 0, 0, 0], [0.02, 0, 0, 30, 0, 0]])
    >>> eq = CalibrationEquations(g, C1, inverse_kinematics(g, poses), planes=[0, 0])
    >>> theta = eq.initial_unknowns()
    >>> eq.residuals(theta).shape, eq.jacobian(theta).shape
    ((2,), (2, 40))
    """

    def __init__(
        self,
        model: Geometry,
        operator: ConstraintOperator,
        dq: np.ndarray,
        planes: np.ndarray,
        deviations: np.ndarray | None = None,
        sigma: float | np.ndarray | None = None,
        parameters: Sequence[str] | None = None,
        offsets: np.ndarray | None = None,
    ) -> None:
        self.model, self.operator = model, operator
        self.dq = check_encoder_readings(dq).reshape(-1, 6)
        n, k = self.dq.shape[0], operator.n_equations
        planes = np.asarray(planes).reshape(-1)
        if planes.shape != (n,):
            raise HexcalError(f"planes: expected one label per configuration ({n},), got {planes.shape}")
        self.plane_labels, self.plane_of = np.unique(planes, return_inverse=True)
        self.deviations = check_array(np.zeros((n, k)) if deviations is None else deviations, "deviations", (k,))
        if self.deviations.shape != (n, k):
            raise HexcalError(f"deviations: expected shape ({n}, {k}), got {self.deviations.shape}")
        self.offsets = None if offsets is None else np.asarray(offsets, dtype=float).reshape(n, -1)
        sigma = np.asarray(1.0 if sigma is None else sigma, dtype=float)
        if sigma.ndim == 2:  # one σ per equation
            if sigma.shape != (n, k) or not np.all(np.isfinite(sigma) & (sigma > 0.0)):
                raise HexcalError(f"sigma: expected positive standard deviations of shape ({n}, {k})")
            self.sigma = sigma
        else:
            self.sigma = np.broadcast_to(_sigma_row(sigma, k), (n, k))
        self.parameters = operator.parameters_for(model) if parameters is None else tuple(parameters)
        parameter_index(self.parameters)
        self._poses: np.ndarray | None = None

    @property
    def n_planes(self) -> int:
        return self.plane_labels.size

    @property
    def n_unknowns(self) -> int:
        return len(self.parameters) + self.n_planes * self.operator.n_equations

    def geometry(self, theta: np.ndarray) -> Geometry:
        """The machine with the free parameters of θ."""
        return Geometry.from_parameters(theta[: len(self.parameters)], self.model, self.parameters)

    def held_values(self, theta: np.ndarray) -> np.ndarray:
        """η (n_planes, k) from θ."""
        return np.asarray(theta[len(self.parameters) :]).reshape(self.n_planes, -1)

    def initial_unknowns(self, rho: np.ndarray | None = None) -> np.ndarray:
        """θ_0: the model's parameters and each plane's mean held value under them."""
        rho = self.model.parameters(self.parameters) if rho is None else np.asarray(rho, float)
        values = self.values(Geometry.from_parameters(rho, self.model, self.parameters)) - self.deviations
        held = np.array([values[self.plane_of == p].mean(axis=0) for p in range(self.n_planes)])
        return np.concatenate([rho, held.reshape(-1)])

    def _poses_for(self, geometry: Geometry) -> np.ndarray:
        # Warm-start from the last solution: parameters change little between evaluations.
        self._poses = _solve_poses(geometry, self.dq, self._poses)
        return self._poses

    def values(self, geometry: Geometry) -> np.ndarray:
        """The observables h (n, k) of every configuration under ``geometry``."""
        return self.operator.observables(geometry, self._poses_for(geometry), self.offsets)

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        """g(θ) (n·k,): weighted residuals, configuration-major."""
        values = self.values(self.geometry(theta))
        return ((values - self.held_values(theta)[self.plane_of] - self.deviations) / self.sigma).reshape(-1)

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        """∂g/∂θ (n·k, p + n_planes·k), exact."""
        geometry = self.geometry(theta)
        poses = self._poses_for(geometry)
        n, k = self.dq.shape[0], self.operator.n_equations
        d_params = observable_jacobian(geometry, self.operator, poses, self.parameters, self.offsets)
        d_held = np.zeros((n, k, self.n_planes, k))
        d_held[np.arange(n), :, self.plane_of, :] = -np.eye(k)
        full = np.concatenate([d_params, d_held.reshape(n, k, -1)], axis=-1)
        return (full / self.sigma[:, :, None]).reshape(n * k, -1)
