"""Calibration configuration design: the paper's greedy QR design and condition-number augmentation.

conventions §11. On each constraint plane, configurations are chosen by the free
vector F (eq. 6). The greedy phase (eqs. 8–10) adds, one at a time, the
configuration whose k new rows of the observation matrix are most independent
of the rows so far: it minimises M(F) = Σ 1/|r_jj| over the new rows' diagonal
entries of R in J_{i+1}ᵀ = QR. When some r_jj vanish for every F, the t
smallest are dropped from M and the search goes on; it stops when no F adds
rank. The rank then says which parameters the set-up can identify. The
augmentation phase (eq. 11) adds configurations that minimise the condition
number N(F) = σ_1/σ_min of the stacked matrix over the identifiable parameters,
until every plane holds its planned number of configurations.

The search over F is a real optimiser: differential evolution (scipy), whose
population is evaluated in one batch and spans the plane's reachable set,
with the plane itself an integer variable. Configurations are found off-line
on the design model and visited in nearest-neighbour order (conventions §11).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence

import numpy as np
import scipy.linalg
import scipy.optimize

from calib.design.record import Design, DesignError, DesignStep
from calib.estimation.equations import observable_jacobian
from calib.estimation.observability import RANK_TOLERANCE, analyse, centered_rows, numerical_rank, operator_sigma
from calib.machine.geometry import Geometry
from calib.machine.kinematics import inverse_kinematics
from calib.machine.rotation import TWIST_COORDINATES
from calib.setup.constraints import ConstraintOperator
from calib.setup.planes import (
    SEPARATION_LEVER_MM,
    CalibrationSetup,
    ConstraintPlane,
    Reachability,
    frame_coordinates,
    free_indices,
    poses_from_frame,
    reference_coordinates,
    search_box,
    set_readings,
)

logger = logging.getLogger(__name__)

_PENALTY = 1e30
#: Differential evolution: population per variable and generations, per phase.
GREEDY_POPULATION, GREEDY_GENERATIONS = 8, 30
AUGMENT_POPULATION, AUGMENT_GENERATIONS = 5, 8
#: Reachable samples kept per plane to seed the optimiser's population, drawn in batches.
POOL_SIZE, POOL_BATCH, POOL_DRAWS = 400, 4096, 400_000
#: Greedy phase gives up on a rank step after this many failed searches.
_GREEDY_RETRIES = 2


class Search:
    """State of a design in progress: planes, configurations so far, their rows."""

    def __init__(
        self,
        machine: Geometry,
        operator: ConstraintOperator,
        planes: Sequence[ConstraintPlane],
        setup: CalibrationSetup,
        free: Sequence[str] | None,
        rng: np.random.Generator,
    ) -> None:
        self.machine, self.operator, self.setup, self.rng = machine, operator, setup, rng
        self.planes = list(planes)
        if not self.planes:
            raise DesignError("planes: expected at least one constraint plane")
        self.free = free_indices(operator, free)
        self.reach = Reachability(machine, operator, setup)
        self.names = operator.parameters_for(machine)
        self.sigma = operator_sigma(operator, setup.measurement_sigma, SEPARATION_LEVER_MM)
        self.k = operator.n_equations
        self.references, self.boxes = [], []
        for index, plane in enumerate(self.planes):
            reference = reference_coordinates(machine, operator, plane, setup)
            pose = poses_from_frame(machine, operator, reference)
            self._check_reference(index, plane, pose)
            self.references.append(reference)
            self.boxes.append(search_box(machine, operator, setup, self.free, reference))
        self.pools = [self._reachable_units(index) for index in range(len(self.planes))]
        self.plane_of: list[int] = []
        self.coordinates: list[np.ndarray] = []
        self.poses: list[np.ndarray] = []
        self.rows: list[np.ndarray] = []  # (k, p) per configuration, σ-weighted
        self.history: list[DesignStep] = []
        for index in range(len(self.planes)):
            self.add(index, poses_from_frame(machine, operator, self.references[index]), "reference", np.nan)

    def _check_reference(self, index: int, plane: ConstraintPlane, pose: np.ndarray) -> None:
        where = f"plane {index} (table at {plane.table_height:g} mm, held tilt {list(plane.held_tilt)} rad)"
        if not self.reach.readings_within_travel(plane, pose):
            readings = set_readings(self.machine, self.operator, plane, self.setup, pose)
            raise DesignError(
                f"{where}: the set readings {np.round(readings, 3).tolist()} mm fall outside the "
                f"indicator travel [0, {self.setup.indicator_travel:g}] mm; reduce the held tilt"
            )
        reasons = self.reach.explain(pose)
        if reasons:
            standing = (
                f"; machine '{self.machine.name}' is {self.machine.assembly} (conventions §2): the plate of "
                "--constraint lies under a hanging platform, so give a set-up with a plate above it "
                "(--setup FILE, a reference with normal [0, 0, -1]: docs/linuxcnc.md)"
                if self.machine.assembly != "hanging"
                else ""
            )
            raise DesignError(
                f"{where}: the configuration at the table centre is not reachable: "
                + "; ".join(reasons)
                + ". Choose a table height inside the workspace, or change the set-up"
                + standing
            )

    def _reachable_units(self, plane: int) -> np.ndarray:
        """Reachable unit coordinates of a plane's search box (a pool that seeds the optimiser)."""
        kept, drawn = [], 0
        while sum(len(k) for k in kept) < POOL_SIZE and drawn < POOL_DRAWS:
            units = self.rng.uniform(-1.0, 1.0, (POOL_BATCH, self.free.size))
            poses = self.candidates(np.full(POOL_BATCH, plane), units)
            kept.append(units[self.reach.reachable(poses)])
            drawn += POOL_BATCH
        pool = np.concatenate(kept)[:POOL_SIZE]
        if len(pool) == 0:
            plane_spec = self.planes[plane]
            raise DesignError(
                f"plane {plane} (table at {plane_spec.table_height:g} mm): no reachable configuration "
                f"moves the free coordinates {[TWIST_COORDINATES[i] for i in self.free]} away from the "
                "centre; the free vector or the workspace at this height is empty"
            )
        return pool

    # -- bookkeeping
    def count(self, plane: int) -> int:
        return self.plane_of.count(plane)

    def add(self, plane: int, pose: np.ndarray, phase: str, score: float) -> None:
        self.plane_of.append(plane)
        self.poses.append(pose)
        self.coordinates.append(frame_coordinates(self.machine, self.operator, pose))
        self.rows.append(self.jacobian(pose[None])[0])
        rank = self.rank()
        equations = self.k * (len(self.plane_of) - len(self.planes))
        self.history.append(DesignStep(phase, plane, rank, float(score), max(equations, 0)))

    def rank(self) -> int:
        return numerical_rank(self.centred(self.names_index()))[0] if self.rows else 0

    def names_index(self) -> np.ndarray:
        return np.arange(len(self.names))

    def centred(self, columns: np.ndarray) -> np.ndarray:
        jacobian = np.array(self.rows)[:, :, columns]
        return centered_rows(jacobian, np.array(self.plane_of))

    def jacobian(self, poses: np.ndarray) -> np.ndarray:
        return observable_jacobian(self.machine, self.operator, poses) / self.sigma[None, :, None]

    # -- candidates (vectorised over planes: ``planes`` (S,) gives each candidate's plane)
    def candidates(self, planes: np.ndarray, units: np.ndarray) -> np.ndarray:
        """Poses (S, 6) for unit coordinates (S, nf) in [−1, 1] of each plane's search box."""
        boxes = np.array(self.boxes)[planes]  # (S, nf, 2)
        coordinates = np.array(self.references)[planes]
        coordinates[:, self.free] = boxes[:, :, 0] + 0.5 * (units + 1.0) * (boxes[:, :, 1] - boxes[:, :, 0])
        return poses_from_frame(self.machine, self.operator, coordinates)

    def feasible(self, planes: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Reachable and at least ``min_separation`` from the configurations of the same plane."""
        ok = self.reach.reachable(poses)
        if self.setup.min_separation > 0.0:
            scale = np.array([SEPARATION_LEVER_MM] * 3 + [1.0] * 3)
            coordinates = frame_coordinates(self.machine, self.operator, poses) * scale
            existing = np.array(self.coordinates) * scale
            distance = np.linalg.norm(coordinates[:, None, :] - existing[None], axis=-1)
            same = planes[:, None] == np.array(self.plane_of)[None, :]
            ok &= np.where(same, distance, np.inf).min(axis=1) >= self.setup.min_separation
        return ok

    def optimise(
        self,
        score: Callable[[np.ndarray, np.ndarray], np.ndarray],
        open_planes: list[int],
        population: int,
        generations: int,
    ) -> tuple[int, np.ndarray, float] | None:
        """Minimise ``score(planes, poses)`` over (plane, F) by differential evolution."""
        nf = self.free.size
        multi = len(open_planes) > 1
        bounds = [(-1.0, 1.0)] * nf
        if multi:
            bounds = [(0.0, len(open_planes) - 1.0), *bounds]
        open_array = np.array(open_planes)

        def decode(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            if multi:
                return open_array[np.rint(x[0]).astype(int)], x[1:].T
            return np.full(x.shape[1], open_planes[0]), x.T

        def objective(x: np.ndarray) -> np.ndarray:
            x = x.reshape(len(bounds), -1)
            planes, units = decode(x)
            poses = self.candidates(planes, units)
            ok = self.feasible(planes, poses)
            values = np.full(x.shape[1], _PENALTY)
            if np.any(ok):
                values[ok] = score(planes[ok], poses[ok])
            return values

        # the initial population: reachable samples of the open planes
        size = population * len(bounds)
        slots = self.rng.integers(0, len(open_planes), size)
        units = np.array(
            [self.pools[open_planes[s]][self.rng.integers(len(self.pools[open_planes[s]]))] for s in slots]
        )
        init = np.column_stack([slots.astype(float), units]) if multi else units
        result = scipy.optimize.differential_evolution(
            objective,
            bounds,
            popsize=population,
            maxiter=generations,
            tol=1e-3,
            mutation=(0.5, 1.0),
            recombination=0.7,
            rng=self.rng,
            polish=False,
            vectorized=True,
            updating="deferred",
            integrality=[True] + [False] * nf if multi else None,
            init=init,
        )
        if not result.fun < _PENALTY:
            return None
        planes, units = decode(np.asarray(result.x).reshape(len(bounds), 1))
        return int(planes[0]), self.candidates(planes, units)[0], float(result.fun)


def _greedy_scores(search: Search, basis: np.ndarray, dropped: int):
    """M_t(F) of paper eq. 10 for candidate poses: Σ 1/|r_jj| over the k − t largest diagonals."""
    keep = search.k - dropped

    references = np.array([search.rows[search.plane_of.index(p)] for p in range(len(search.planes))])

    def score(planes: np.ndarray, poses: np.ndarray) -> np.ndarray:
        rows = search.jacobian(poses) - references[planes]
        projected = rows - (rows @ basis) @ basis.T if basis.size else rows
        diagonal = np.abs(np.diagonal(np.linalg.qr(np.swapaxes(projected, 1, 2), mode="r"), axis1=1, axis2=2))
        diagonal = -np.sort(-diagonal, axis=1)[:, :keep]
        scale = np.linalg.norm(rows, axis=(1, 2))
        vanishing = diagonal[:, -1] <= RANK_TOLERANCE * np.maximum(scale, 1e-300)
        values = np.sum(1.0 / np.maximum(diagonal, 1e-300), axis=1)
        values[vanishing] = _PENALTY
        return values

    return score


def _extend_basis(basis: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Orthonormal basis of span(basis) + span(rows), rows (k, p); QR with column pivoting."""
    projected = rows - (rows @ basis) @ basis.T if basis.size else rows
    q, r, _ = scipy.linalg.qr(projected.T, pivoting=True, mode="economic")
    diagonal = np.abs(np.diag(r))
    scale = max(np.linalg.norm(rows), 1e-300)
    new = q[:, diagonal > RANK_TOLERANCE * scale]
    return np.column_stack([basis, new]) if basis.size else new


def _augment_scores(search: Search, columns: np.ndarray):
    """N(F) of paper eq. 11: condition number after adding the candidate, held values eliminated."""
    centred = search.centred(columns)
    gram = centred.T @ centred
    plane_of = np.array(search.plane_of)
    rows = np.array(search.rows)[:, :, columns]
    counts = np.array([np.sum(plane_of == p) for p in range(len(search.planes))])
    means = np.array([rows[plane_of == p].mean(axis=0) for p in range(len(search.planes))])

    def score(planes: np.ndarray, poses: np.ndarray) -> np.ndarray:
        n = counts[planes]
        deviation = search.jacobian(poses)[:, :, columns] - means[planes]  # (S, k, m)
        update = np.einsum("ski,skj->sij", deviation, deviation) * (n / (n + 1.0))[:, None, None]
        eigen = np.linalg.eigvalsh(gram[None] + update)
        with np.errstate(divide="ignore", invalid="ignore"):
            values = np.sqrt(eigen[:, -1] / eigen[:, 0])
        return np.where(np.isfinite(values) & (eigen[:, 0] > 0.0), values, _PENALTY)

    return score


def design_configurations(
    machine: Geometry,
    operator: ConstraintOperator,
    planes: Sequence[ConstraintPlane],
    per_plane: int | None = None,
    *,
    free: Sequence[str] | None = None,
    setup: CalibrationSetup | None = None,
    fixed: Sequence[str] | None = None,
    rng: np.random.Generator | int | None = None,
    progress: Callable[[str], None] | None = None,
) -> Design:
    """Design calibration configurations on constraint planes (paper eqs. 8–11).

    Parameters
    ----------
    machine : Geometry
        The design model.
    operator : ConstraintOperator
    planes : sequence of ConstraintPlane
    per_plane : int, optional
        Configurations per plane, the plane centre included. ``None``: stop
        after the greedy phase (the minimal design that reaches the set-up's rank).
    free : sequence of str, optional
        The free vector F (default: every free coordinate of the operator).
    setup : CalibrationSetup, optional
    fixed : sequence of str, optional
        The user's gauge instead of the proposed one.
    rng : numpy.random.Generator, int or None
        Seeds the optimiser: same seed, same design.
    progress : callable, optional
        Receives one line per configuration.

    Returns
    -------
    Design

    Raises
    ------
    DesignError
        If a plane's centre cannot be reached, the free vector is empty, or a
        plane cannot hold ``per_plane`` separated reachable configurations.
    """
    seed = rng if isinstance(rng, int) else None
    rng = np.random.default_rng(rng)
    setup = setup or CalibrationSetup()
    if per_plane is not None and per_plane < 2:
        raise DesignError(f"per_plane: expected at least 2 configurations per plane, got {per_plane}")
    try:
        search = Search(machine, operator, planes, setup, free, rng)
    except DesignError:
        raise
    except ValueError as error:
        raise DesignError(str(error)) from None
    say = progress or (lambda line: logger.info(line))
    capacity = per_plane if per_plane is not None else 10**6
    total = None if per_plane is None else per_plane * len(search.planes)
    started = time.perf_counter()

    # greedy QR phase (eqs. 8-10)
    basis = np.zeros((len(search.names), 0))  # the references add no difference rows
    dropped, failures = 0, 0
    while dropped < search.k and basis.shape[1] < len(search.names):
        open_planes = [p for p in range(len(search.planes)) if search.count(p) < capacity]
        if not open_planes:
            break
        found = search.optimise(
            _greedy_scores(search, basis, dropped), open_planes, GREEDY_POPULATION, GREEDY_GENERATIONS
        )
        if found is None:
            failures += 1
            if failures > _GREEDY_RETRIES:
                dropped, failures = dropped + 1, 0
            continue
        plane, pose, value = found
        difference = search.jacobian(pose[None])[0] - search.rows[search.plane_of.index(plane)]
        before = basis.shape[1]
        basis = _extend_basis(basis, difference)
        if basis.shape[1] == before:
            failures += 1
            if failures > _GREEDY_RETRIES:
                dropped, failures = dropped + 1, 0
            continue
        failures = 0
        search.add(plane, pose, "greedy", value)
        say(f"greedy: configuration {len(search.plane_of)} on plane {plane}, M = {value:.4g}, rank {basis.shape[1]}")

    centred = search.centred(search.names_index())
    report = analyse(centred, search.names, machine, fixed=fixed)
    say(
        f"greedy phase: rank {report.rank} of {len(search.names)} with {len(search.plane_of)} "
        f"configurations; gauge {list(report.gauge.fixed)}"
    )
    if per_plane is not None and basis.shape[1] < len(search.names) and dropped < search.k:
        logger.warning(
            "the planes filled up (%d per plane) before the greedy design reached the set-up's rank; "
            "the design's gauge fixes more than the structural one",
            per_plane,
        )

    # condition-number augmentation (eq. 11)
    if per_plane is not None:
        columns = np.array([search.names.index(n) for n in report.estimated], dtype=int)
        if columns.size == 0:
            raise DesignError(
                "the reachable set is too small: no configuration adds information to the plane centres "
                f"(free vector {[TWIST_COORDINATES[i] for i in search.free]}, at least {setup.min_separation:g} mm "
                "apart); enlarge the table, the free vector or the workspace"
            )
        while True:
            open_planes = [p for p in range(len(search.planes)) if search.count(p) < per_plane]
            if not open_planes:
                break
            found = search.optimise(
                _augment_scores(search, columns), open_planes, AUGMENT_POPULATION, AUGMENT_GENERATIONS
            )
            if found is None:
                counts = {p: search.count(p) for p in open_planes}
                raise DesignError(
                    f"planes {open_planes}: could not place another reachable configuration at least "
                    f"{setup.min_separation:g} mm from the others (configurations so far {counts}, "
                    f"asked for {per_plane} per plane); the reachable set is too small for this many"
                )
            plane, pose, value = found
            search.add(plane, pose, "augment", value)
            say(f"augment: configuration {len(search.plane_of)}/{total} on plane {plane}, N = {value:.4g}")
    logger.info("design finished in %.1f s", time.perf_counter() - started)

    plane_of = np.array(search.plane_of)
    poses = np.array(search.poses)
    order = _visiting_order(machine, plane_of, poses)
    return Design(
        machine=machine,
        operator=operator,
        setup=setup,
        planes=tuple(search.planes),
        free=tuple(TWIST_COORDINATES[i] for i in search.free),
        plane_of=plane_of[order],
        poses=poses[order],
        dq=inverse_kinematics(machine, poses[order]),
        report=report,
        history=tuple(search.history),
        seed=seed,
    )


def _visiting_order(machine: Geometry, plane_of: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Per plane, nearest neighbour in encoder space starting at the plane centre (its reference)."""
    order = []
    dq = inverse_kinematics(machine, poses)
    for plane in np.unique(plane_of):
        members = list(np.flatnonzero(plane_of == plane))
        current = members.pop(0)  # the reference was added first
        order.append(current)
        while members:
            distance = np.linalg.norm(dq[members] - dq[current], axis=1)
            current = members.pop(int(np.argmin(distance)))
            order.append(current)
    return np.array(order, dtype=int)


def uniform_design(
    machine: Geometry,
    operator: ConstraintOperator,
    planes: Sequence[ConstraintPlane],
    per_plane: int,
    *,
    free: Sequence[str] | None = None,
    setup: CalibrationSetup | None = None,
    fixed: Sequence[str] | None = None,
    rng: np.random.Generator | int | None = None,
) -> Design:
    """A design of the same size drawn uniformly from each plane's reachable set (a baseline)."""
    rng = np.random.default_rng(rng)
    setup = setup or CalibrationSetup()
    search = Search(machine, operator, planes, setup, free, rng)
    for plane in range(len(search.planes)):
        drawn = 0
        while search.count(plane) < per_plane:
            units = rng.uniform(-1.0, 1.0, (256, search.free.size))
            poses = search.candidates(np.full(256, plane), units)
            for pose in poses[search.reach.reachable(poses)]:
                if search.count(plane) < per_plane and search.feasible(np.array([plane]), pose[None])[0]:
                    search.add(plane, pose, "uniform", np.nan)
            drawn += 256
            if drawn > 200_000:
                raise DesignError(f"plane {plane}: the reachable set is too small for {per_plane} configurations")
    centred = search.centred(search.names_index())
    report = analyse(centred, search.names, machine, fixed=fixed)
    plane_of = np.array(search.plane_of)
    poses = np.array(search.poses)
    return Design(
        machine,
        operator,
        setup,
        tuple(search.planes),
        tuple(TWIST_COORDINATES[i] for i in search.free),
        plane_of,
        poses,
        inverse_kinematics(machine, poses),
        report,
        tuple(search.history),
    )
