"""A calibration design: the configurations to visit, per plane, and what they can identify."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from calib import defaults
from calib.errors import HexcalError
from calib.estimation.accuracy import (
    MeasurementBias,
    PredictedAccuracy,
    fitted_shift,
    predict_accuracy,
    probe_height_standard_errors,
)
from calib.estimation.adequacy import error_columns
from calib.estimation.backlash import LostMotions, to_reported
from calib.estimation.equations import observable_jacobian
from calib.estimation.observability import (
    IdentifiabilityReport,
    ObservabilityIndices,
    RankDeficientError,
    centered_rows,
    observability_indices,
    operator_sigma,
    parameter_covariance,
)
from calib.estimation.result import EQUATIONS_PER_UNKNOWN
from calib.estimation.use import UseConditions, predicted_play, systematic_leg_errors
from calib.machine.geometry import Geometry
from calib.machine.kinematics import inverse_kinematics, point_positions
from calib.machine.workspace import Workspace
from calib.setup.budget import ErrorBudget
from calib.setup.constraints import C1, ConstraintOperator
from calib.setup.planes import SEPARATION_LEVER_MM, CalibrationSetup, ConstraintPlane, Reachability

#: Probe positions of the accuracy map: a grid over the table at these heights above each plane, mm.
ACCURACY_GRID = 5


class DesignError(HexcalError):
    """A design request that the set-up cannot satisfy."""


@dataclasses.dataclass(frozen=True)
class DesignAssessment:
    """What a design can support (:meth:`Design.assessment`): counts, the predicted statement, the problems."""

    equations: int
    unknowns: int
    predicted: PredictedAccuracy | None
    tolerance: float
    problems: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class DesignStep:
    """One configuration added to a design."""

    phase: str  # "reference", "greedy" or "augment"
    plane: int
    rank: int  # rank of the observation matrix after this configuration
    score: float  # M(F) in the greedy phase, N(F) when augmenting, nan for references
    equations: int  # difference equations so far: k · (configurations − planes)


@dataclasses.dataclass(frozen=True)
class Design:
    """A calibration design: configurations per plane, in visiting order, and their observability.

    Attributes
    ----------
    machine : Geometry
        The design model the configurations were computed on.
    operator : ConstraintOperator
    setup : CalibrationSetup
    planes : tuple of ConstraintPlane
    free : tuple of str
        The free vector F.
    plane_of : (n,) ndarray of int
        Plane of each configuration; rows are grouped by plane, each plane
        starting at its centre (the reference, touch-off configuration).
    poses : (n, 6) ndarray, rad and mm
        Commanded poses of {P} in {W}.
    dq : (n, 6) ndarray, mm
        Encoder targets (design model).
    report : IdentifiabilityReport
    history : tuple of DesignStep
        In the order the configurations were chosen.
    folder : Path or None
        The design folder it was read from (:func:`calib.design.folder.load_design`): a copy of it takes the
        folder's plot, not a new drawing.
    """

    machine: Geometry
    operator: ConstraintOperator
    setup: CalibrationSetup
    planes: tuple[ConstraintPlane, ...]
    free: tuple[str, ...]
    plane_of: np.ndarray
    poses: np.ndarray
    dq: np.ndarray
    report: IdentifiabilityReport
    history: tuple[DesignStep, ...]
    seed: int | None = None
    folder: Path | None = dataclasses.field(default=None, compare=False)

    @property
    def sigma(self) -> np.ndarray:
        """σ (k,) of the equations: mm for heights (conventions §5)."""
        return operator_sigma(self.operator, self.setup.measurement_sigma, SEPARATION_LEVER_MM)

    def matrix(self, parameters: Sequence[str] | None = None) -> np.ndarray:
        """σ-weighted, plane-centred observation matrix of the design (held values eliminated)."""
        jacobian = observable_jacobian(self.machine, self.operator, self.poses, parameters)
        return centered_rows(jacobian / self.sigma[None, :, None], self.plane_of)

    def indices(self) -> ObservabilityIndices:
        """Observability indices over the parameters left free by the gauge."""
        return observability_indices(self.matrix(self.report.estimated))

    def covariance(self) -> np.ndarray:
        """Predicted covariance (m, m), mm², of the parameters left free by the gauge."""
        return parameter_covariance(self.matrix(self.report.estimated))

    def standard_errors(self) -> dict[str, float]:
        """Predicted standard error of every estimated parameter, mm."""
        return dict(zip(self.report.estimated, np.sqrt(np.diag(self.covariance())).tolist(), strict=True))

    def assessment(
        self,
        budget: ErrorBudget | None = None,
        workspace: Workspace | None = None,
        tolerance: float | None = None,
        lost_motions: int = 6,
        use: UseConditions | None = None,
    ) -> DesignAssessment:
        """What an identification from this design can support, before anything is measured.

        The same rules and error model as :func:`calib.estimation.identification.identify`:
        equations against unknowns (the free parameters, a held value per plane and
        equation, ``lost_motions`` estimated lost motions), and the accuracy statement
        over the working volume from the generalised least-squares covariance at the
        design's poses (the table's map correlated over the readings).
        """
        budget = budget or ErrorBudget()
        if lost_motions == 6:  # every leg's lost motion estimated: the budget's backlash term drops out
            budget = dataclasses.replace(budget, lost_motion=0.0)
        workspace = workspace or Workspace()
        tolerance = defaults.SENSING.tolerance if tolerance is None else float(tolerance)
        names = self.report.estimated
        k, n = self.operator.n_equations, len(self.poses)
        planes = len(np.unique(self.plane_of))
        unknowns = len(names) + planes * k + lost_motions
        problems = []
        if n * k < EQUATIONS_PER_UNKNOWN * unknowns:
            problems.append(
                f"{n * k} equations for {unknowns} unknowns ({len(names)} parameters, {planes * k} held values, "
                f"{lost_motions} lost motions): the identification needs {EQUATIONS_PER_UNKNOWN:g} per unknown "
                "and will refuse the data (too-few-equations)"
            )
        predicted = None
        try:
            covariance, bias, use = self._generalised_least_squares(budget, use or UseConditions(), lost_motions == 6)
        except RankDeficientError:
            problems.append("the design does not determine every parameter outside the gauge")
        else:
            poses = workspace.poses(self.machine)
            predicted = predict_accuracy(
                self.machine,
                covariance,
                names,
                poses,
                lead_sigma=budget.lead_sigma,
                bias=bias,
                use=use or UseConditions(),
                budget=budget,
                grid_per_axis=workspace.per_axis,
            )
            if predicted.max_um > tolerance * 1e3:
                problems.append(
                    f"predicted accuracy over the working volume {predicted.max_um:.3g} µm exceeds the tolerance "
                    f"{tolerance * 1e3:.3g} µm (over-tolerance): add configurations or planes"
                )
        return DesignAssessment(n * k, unknowns, predicted, tolerance, tuple(problems))

    def _generalised_least_squares(
        self, budget: ErrorBudget, use: UseConditions, lost_motions: bool = False
    ) -> tuple[np.ndarray, MeasurementBias, UseConditions]:
        """Predicted covariance (m, m), mm², of the estimated parameters under the full error model, how the
        legs' lead during the measurement would shift them (:class:`calib.estimation.accuracy.MeasurementBias`), and
        ``use`` with the play compensated as the fit would estimate it.

        ``lost_motions``: every leg's lost motion is an unknown, as the paper's approach has the fit estimate it
        from the directions it records — each leg's last move runs from its plane's first configuration to the
        row's (:func:`approach_directions`); the leg offsets then as the fit reports them, q_off − β.
        """
        names = tuple(self.report.estimated)
        n, k = len(self.poses), self.operator.n_equations
        all_names = self.operator.parameters_for(self.machine)
        jacobian = observable_jacobian(self.machine, self.operator, self.poses, all_names)  # (n, k, p)
        offsets = jacobian[:, :, [all_names.index(f"q_off{i}") for i in range(1, 7)]]
        contacts = point_positions(self.poses, self.operator.sensing_points(self.machine))[..., :2]
        whitener = np.linalg.cholesky(budget.covariance(-offsets, contacts))
        plane_index = np.unique(self.plane_of, return_inverse=True)[1]
        held = np.zeros((n, k, plane_index.max() + 1, k))
        for j in range(k):
            held[np.arange(n), j, plane_index, j] = -1.0
        estimated = jacobian[:, :, [all_names.index(name) for name in names]]
        legs = list(range(6)) if lost_motions and use.compensate_play and use.lost_motion > 0.0 else []
        lags = (
            LostMotions(self.approach_directions(), legs).columns(offsets.reshape(-1, 6)[:, legs], k)
            if legs
            else np.zeros((n * k, 0))  # no lag unknowns: no directions to predict
        )
        rows = np.concatenate([estimated.reshape(n * k, -1), lags, held.reshape(n * k, -1)], axis=1)
        whitened = np.linalg.solve(whitener, rows)
        lead = error_columns(offsets.reshape(-1, 6), inverse_kinematics(self.machine, self.poses), None, k)["lead"]
        systematic = systematic_leg_errors(self.machine, self.poses)  # (n, 6, 6)
        columns = np.einsum("mi,mie->me", offsets.reshape(-1, 6), np.repeat(systematic, k, axis=0))
        p, reported = len(names), len(names) + len(legs)
        covariance = parameter_covariance(whitened)[:reported, :reported]
        use = use.with_play(predicted_play(legs, covariance, p, use))
        transform = to_reported(p, reported, [names.index(f"q_off{leg + 1}") for leg in legs], p)
        shift = transform @ fitted_shift(whitened, np.linalg.solve(whitener, lead))[:reported]
        at_use = transform @ fitted_shift(whitened, np.linalg.solve(whitener, columns))[:reported]
        return transform @ covariance @ transform.T, MeasurementBias(shift, at_use), use

    def approach_directions(self) -> np.ndarray:
        """Each leg's last direction (n, 6), ±1, as the paper's approach will record it at this design's poses: from
        its plane's first configuration to the row's (98 % of a default run's recorded directions agree)."""
        legs = inverse_kinematics(self.machine, self.poses)
        first = {plane: legs[np.flatnonzero(self.plane_of == plane)[0]] for plane in np.unique(self.plane_of)}
        moved = legs - np.array([first[plane] for plane in self.plane_of])
        return np.where(moved < 0.0, -1, 1)

    def accuracy_poses(self) -> np.ndarray:
        """Level poses putting the probe ball on a grid over the table at each plane's height.

        The grid covers the table as placed for the single probe (conventions §7), whatever the
        operator: it is where work sits.
        """
        setup = dataclasses.replace(self.setup, table_centre=None)
        centre = setup.centre(self.machine, C1)
        half = setup.usable_half_extent()
        xs = np.linspace(-half[0], half[0], ACCURACY_GRID) + centre[0]
        ys = np.linspace(-half[1], half[1], ACCURACY_GRID) + centre[1]
        grid = np.array([[x, y, plane.table_height] for plane in self.planes for x in xs for y in ys])
        poses = np.column_stack([np.zeros((len(grid), 3)), grid - self.machine.probe_ball])
        return poses[Reachability(self.machine, C1, setup).reachable(poses)]

    def height_standard_errors(self, poses: np.ndarray | None = None) -> np.ndarray:
        """Predicted standard error (n,), mm, of the probe ball's height at poses, relative to home.

        Heights are measured from the home pose, as machining works from a
        reference pose: the base's height over the table (ᵂB_1z) drops out.
        """
        poses = self.accuracy_poses() if poses is None else np.asarray(poses, dtype=float)
        return probe_height_standard_errors(self.machine, self.covariance(), self.report.estimated, poses)
