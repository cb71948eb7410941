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

The two phases are :class:`calib.design.selection.Selection`'s, which a
set-up's design shares; here the candidates are a plane's: each plane is a group
whose held value is eliminated, its centre the reference, and the search over F
is a real optimiser (:class:`Search`): differential evolution (scipy), whose
population is evaluated in one batch and spans the plane's reachable set, with
the plane itself an integer variable. Configurations are found off-line on the
design model and visited in nearest-neighbour order (conventions §11).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence

import numpy as np
import scipy.optimize

from calib.design.record import Design, DesignError, DesignStep
from calib.design.selection import PENALTY, Score, Selection
from calib.estimation.equations import observable_jacobian
from calib.estimation.observability import IdentifiabilityReport, analyse, operator_sigma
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

#: Differential evolution: population per variable and generations, per phase.
EVOLUTION = {"greedy": (8, 30), "augment": (5, 8)}
#: Its other settings: one batch of the population per generation, no polishing.
DE_OPTIONS = dict(tol=1e-3, mutation=(0.5, 1.0), recombination=0.7, polish=False, vectorized=True, updating="deferred")
#: Reachable samples kept per plane to seed the optimiser's population, drawn in batches.
POOL_SIZE, POOL_BATCH, POOL_DRAWS = 400, 4096, 400_000
#: Greedy phase gives up on a rank step after this many failed searches.
GREEDY_RETRIES = 2


class Search(Selection):
    """A plate design in progress: its planes (the groups, each centre the reference), the configurations so far.

    Its candidates are a plane's poses (:meth:`candidates`), found by differential evolution over
    (plane, F) (:meth:`optimise`); ``per_plane`` is every plane's quota (None: the greedy phase's own).
    """

    def __init__(
        self,
        machine: Geometry,
        operator: ConstraintOperator,
        planes: Sequence[ConstraintPlane],
        setup: CalibrationSetup,
        free: Sequence[str] | None,
        rng: np.random.Generator,
        per_plane: int | None = None,
        say: Callable[[str], None] | None = None,
    ) -> None:
        self.machine, self.operator, self.setup, self.rng = machine, operator, setup, rng
        self.planes = list(planes)
        if not self.planes:
            raise DesignError("planes: expected at least one constraint plane")
        self.free, self.reach = free_indices(operator, free), Reachability(machine, operator, setup)
        self.names = operator.parameters_for(machine)
        self.sigma = operator_sigma(operator, setup.measurement_sigma, SEPARATION_LEVER_MM)
        quotas = [per_plane] * len(self.planes)
        super().__init__(len(self.names), operator.n_equations, quotas, eliminate=True, retries=GREEDY_RETRIES, say=say)
        self.reference_coordinates, self.boxes, self.coordinates = [], [], []
        for index, plane in enumerate(self.planes):
            reference = reference_coordinates(machine, operator, plane, setup)
            pose = poses_from_frame(machine, operator, reference)
            self._check_reference(index, plane, pose)
            self.reference_coordinates.append(reference)
            self.boxes.append(search_box(machine, operator, setup, self.free, reference))
            self.add(index, pose, "reference", np.nan)
        self.pools = [self._reachable_units(index) for index in range(len(self.planes))]

    def _check_reference(self, index: int, plane: ConstraintPlane, pose: np.ndarray) -> None:
        where = f"plane {index} (table at {plane.table_height:g} mm, held tilt {list(plane.held_tilt)} rad)"
        readings = set_readings(self.machine, self.operator, plane, self.setup, pose)
        if not np.all((readings >= 0.0) & (readings <= self.setup.indicator_travel)):  # conventions §8
            raise DesignError(
                f"{where}: the set readings {np.round(readings, 3).tolist()} mm fall outside the "
                f"indicator travel [0, {self.setup.indicator_travel:g}] mm; reduce the held tilt"
            )
        reasons = self.reach.explain(pose)
        if reasons:
            message = f"{where}: the configuration at the table centre is not reachable: " + "; ".join(reasons)
            message += ". Choose a table height inside the workspace, or change the set-up"
            if self.machine.assembly != "hanging":
                message += (
                    f"; machine '{self.machine.name}' is {self.machine.assembly} (conventions §2): the plate of "
                    "--constraint lies under a hanging platform, so give a set-up with a plate above it "
                    "(--setup FILE, a reference with normal [0, 0, -1]: docs/linuxcnc.md)"
                )
            raise DesignError(message)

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
            raise DesignError(
                f"plane {plane} (table at {self.planes[plane].table_height:g} mm): no reachable configuration "
                f"moves the free coordinates {[TWIST_COORDINATES[i] for i in self.free]} away from the "
                "centre; the free vector or the workspace at this height is empty"
            )
        return pool

    # -- what the selection asks of its candidates (:class:`calib.design.selection.Selection`)
    def add(self, plane: int, pose: np.ndarray, phase: str, score: float, rows: np.ndarray | None = None) -> None:
        self.coordinates.append(frame_coordinates(self.machine, self.operator, pose))
        super().add(plane, pose, phase, score, rows)

    def rows_of(self, pose: np.ndarray) -> np.ndarray:
        return self.jacobian(pose[None])[0]

    def step(self, phase: str, plane: int, score: float) -> DesignStep:
        equations = max(self.k * (len(self.group_of) - len(self.planes)), 0)
        return DesignStep(phase, plane, self.rank(), float(score), equations)

    def label(self, plane: int) -> str:
        return f"plane {plane}"

    def best(self, score: Score, planes: list[int], phase: str) -> tuple[int, np.ndarray, float] | None:
        return self.optimise(score, planes, *EVOLUTION[phase])

    def cannot_fill(self, planes: list[int]) -> DesignError:
        counts = {p: self.count(p) for p in planes}
        return DesignError(
            f"planes {planes}: could not place another reachable configuration at least "
            f"{self.setup.min_separation:g} mm from the others (configurations so far {counts}, "
            f"asked for {self.quotas[0]} per plane); the reachable set is too small for this many"
        )

    def jacobian(self, poses: np.ndarray) -> np.ndarray:
        return observable_jacobian(self.machine, self.operator, poses) / self.sigma[None, :, None]

    # -- candidates (vectorised over planes: ``planes`` (S,) gives each candidate's plane)
    def candidates(self, planes: np.ndarray, units: np.ndarray) -> np.ndarray:
        """Poses (S, 6) for unit coordinates (S, nf) in [−1, 1] of each plane's search box."""
        boxes = np.array(self.boxes)[planes]  # (S, nf, 2)
        coordinates = np.array(self.reference_coordinates)[planes]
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
            same = planes[:, None] == np.array(self.group_of)[None, :]
            ok &= np.where(same, distance, np.inf).min(axis=1) >= self.setup.min_separation
        return ok

    def optimise(
        self, score: Score, open_planes: list[int], population: int, generations: int
    ) -> tuple[int, np.ndarray, float] | None:
        """Minimise ``score(planes, rows)`` over (plane, F) by differential evolution: (plane, pose, score) or None."""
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
            values = np.full(x.shape[1], PENALTY)
            if np.any(ok):
                values[ok] = score(planes[ok], self.jacobian(poses[ok]))
            return values

        # the initial population: reachable samples of the open planes
        slots = self.rng.integers(0, len(open_planes), population * len(bounds))
        pools = [self.pools[plane] for plane in open_planes]
        units = np.array([pools[s][self.rng.integers(len(pools[s]))] for s in slots])
        result = scipy.optimize.differential_evolution(
            objective,
            bounds,
            popsize=population,
            maxiter=generations,
            rng=self.rng,
            integrality=[True] + [False] * nf if multi else None,
            init=np.column_stack([slots.astype(float), units]) if multi else units,
            **DE_OPTIONS,
        )
        if not result.fun < PENALTY:
            return None
        planes, units = decode(np.asarray(result.x).reshape(len(bounds), 1))
        return int(planes[0]), self.candidates(planes, units)[0], float(result.fun)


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
    say = progress or (lambda line: logger.info(line))
    try:
        search = Search(machine, operator, planes, setup, free, rng, per_plane, say)
    except DesignError:
        raise
    except ValueError as error:
        raise DesignError(str(error)) from None
    started = time.perf_counter()

    rank = search.greedy()
    report = analyse(search.matrix(), search.names, machine, fixed=fixed)
    say(
        f"greedy phase: rank {report.rank} of {len(search.names)} with {len(search.rows)} "
        f"configurations; gauge {list(report.gauge.fixed)}"
    )
    if per_plane is not None:
        if rank < len(search.names) and not search.open_groups():
            logger.warning(
                "the planes filled up (%d per plane) before the greedy design reached the set-up's rank; "
                "the design's gauge fixes more than the structural one",
                per_plane,
            )
        columns = np.array([search.names.index(n) for n in report.estimated], dtype=int)
        if columns.size == 0:
            raise DesignError(
                "the reachable set is too small: no configuration adds information to the plane centres "
                f"(free vector {[TWIST_COORDINATES[i] for i in search.free]}, at least {setup.min_separation:g} mm "
                "apart); enlarge the table, the free vector or the workspace"
            )
        search.augment(columns)
    logger.info("design finished in %.1f s", time.perf_counter() - started)

    return _design(search, report, _visiting_order(search), seed)


def _design(search: Search, report: IdentifiabilityReport, order: np.ndarray, seed: int | None = None) -> Design:
    """The design ``search`` chose, its configurations in ``order``."""
    plane_of, poses = np.array(search.group_of)[order], np.array(search.items)[order]
    machine, planes, free = search.machine, tuple(search.planes), tuple(TWIST_COORDINATES[i] for i in search.free)
    dq, history = inverse_kinematics(machine, poses), tuple(search.history)
    return Design(machine, search.operator, search.setup, planes, free, plane_of, poses, dq, report, history, seed)


def _visiting_order(search: Search) -> np.ndarray:
    """Per plane, nearest neighbour in encoder space starting at the plane centre (its reference)."""
    order = []
    plane_of = np.array(search.group_of)
    dq = inverse_kinematics(search.machine, np.array(search.items))
    for plane in np.unique(plane_of):
        members = list(np.flatnonzero(plane_of == plane))
        order.append(members.pop(0))  # the reference was added first
        while members:  # then the nearest of the rest to the last visited
            distance = np.linalg.norm(dq[members] - dq[order[-1]], axis=1)
            order.append(members.pop(int(np.argmin(distance))))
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
    return _design(search, analyse(search.matrix(), search.names, machine, fixed=fixed), np.arange(len(search.items)))
