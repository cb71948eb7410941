"""Observability of a set of calibration configurations (conventions §11).

Given the observation matrix of configurations on constraint planes, this
module answers: what is its rank, which parameters are identifiable, which
combinations are not (named, with a plain-language reading where the
direction is a known motion of the machine relative to the table), which
parameters to fix so that the rest are identifiable (the gauge), and how well
the identifiable ones are determined (observability indices, predicted
standard errors).

Rows are divided by their measurement σ (conventions §5). With one unknown held value
per plane, what the data determine is the spread of the rows about their
plane's mean: :func:`centered_rows` removes the plane means, which is the same
as eliminating the held values from the least-squares problem.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Sequence

import numpy as np
import scipy.linalg

from calib.errors import HexcalError
from calib.machine.geometry import Geometry
from calib.machine.parameters import parameter_index
from calib.setup.constraints import ConstraintOperator

#: Singular values (and QR diagonals) below this fraction of the largest count as zero.
RANK_TOLERANCE = 1e-8
#: Entries of a null-space direction at least this fraction of its largest are named.
DOMINANT_FRACTION = 0.1
#: Structural gauge: the base origin in {W} and the turn about the table normal (conventions §9).
BASE_ORIGIN = ("W_B1x", "W_B1y", "W_B1z")


def centered_rows(jacobian: np.ndarray, planes: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Rows (n·k, p) with the held values eliminated: each plane's (weighted) mean row removed.

    Parameters
    ----------
    jacobian : (n, k, p) ndarray
        ∂h/∂ρ per configuration and equation, divided by σ.
    planes : (n,) array_like of int
        Plane of each configuration.
    weights : (n, k) array_like, optional
        1/σ of every equation when the σ differ: a held value's column is then
        −1/σ, and its elimination projects the rows off that vector, plane by
        plane and equation by equation. Default: equal weights (plain means).
    """
    planes = np.asarray(planes)
    centred = np.array(jacobian, dtype=float)
    weights = np.ones(centred.shape[:2]) if weights is None else np.asarray(weights, dtype=float)
    for plane in np.unique(planes):
        mask = planes == plane
        w = weights[mask]  # (m, k)
        projection = np.einsum("mk,mkp->kp", w, centred[mask]) / np.sum(w**2, axis=0)[:, None]
        centred[mask] -= w[:, :, None] * projection[None]
    return centred.reshape(centred.shape[0] * centred.shape[1], centred.shape[-1])


def numerical_rank(matrix: np.ndarray) -> tuple[int, np.ndarray]:
    """Rank and singular values of ``matrix`` (relative tolerance :data:`RANK_TOLERANCE`)."""
    if matrix.size == 0:
        return 0, np.zeros(0)
    singular = np.linalg.svd(matrix, compute_uv=False)
    if singular.size == 0 or singular[0] == 0.0:
        return 0, singular
    return int(np.sum(singular > RANK_TOLERANCE * singular[0])), singular


# ---------------------------------------------------------------------- known motions
class MotionKind(enum.Enum):
    """Motions of the whole machine relative to the table that no plate-based reference sees (conventions §9)."""

    BASE_TRANSLATION_X = "base translation X_W"
    BASE_TRANSLATION_Y = "base translation Y_W"
    BASE_TRANSLATION_Z = "base translation Z_W"
    TURN_ABOUT_TABLE_NORMAL = "turn about the table normal"


_ALONG = "translation of the base relative to the table along"
_MOTION_READING = {
    MotionKind.BASE_TRANSLATION_X: f"{_ALONG} X_W (sideways); a flat table looks the same everywhere",
    MotionKind.BASE_TRANSLATION_Y: f"{_ALONG} Y_W (sideways); a flat table looks the same everywhere",
    MotionKind.BASE_TRANSLATION_Z: f"{_ALONG} Z_W (vertical); absorbed by the unknown held height of each plane",
    MotionKind.TURN_ABOUT_TABLE_NORMAL: "rotation of the whole machine about the table normal Z_W (through B1): "
    "heights on the table do not change",
}


class GaugeKind(enum.Enum):
    """Why a parameter is fixed."""

    STRUCTURAL = "structural"  # the set-up cannot see it, whatever the data (conventions §9)
    DESIGN = "design"  # this design leaves it unobservable
    USER = "user"  # the user fixed it


def gauge_reason(kind: GaugeKind, motion: MotionKind | None = None) -> str:
    """The sentence that says why a parameter of this kind (and, structural, for this motion) is fixed."""
    if kind is GaugeKind.DESIGN:
        return "left unobservable by this design (QR with column pivoting)"
    if kind is GaugeKind.USER:
        return "fixed by the user"
    if motion is MotionKind.TURN_ABOUT_TABLE_NORMAL:
        return "turn about the table normal: structural (conventions §9; paper eq. 21)"
    return "base position relative to the table: structural (conventions §9)"  # one sentence for X, Y and Z


@dataclasses.dataclass(frozen=True)
class KnownMotion:
    """A motion of the machine relative to the table, as a direction in parameter space."""

    kind: MotionKind
    direction: np.ndarray


def known_motions(geometry: Geometry, names: Sequence[str]) -> list[KnownMotion]:
    """Directions a plate-based set-up cannot see (conventions §9), in the parameters ``names``.

    - translation of the base relative to the table along X_W, Y_W, Z_W (ᵂB_1);
    - rotation of the whole machine about the table normal Z_W through B_1: base
      joints move by e_z × ᴮB_i; {P}, its joints and balls ride along unchanged.
    """
    names = tuple(names)
    index = {n: k for k, n in enumerate(names)}
    translations = (MotionKind.BASE_TRANSLATION_X, MotionKind.BASE_TRANSLATION_Y, MotionKind.BASE_TRANSLATION_Z)
    unit = np.eye(len(names))
    motions = [KnownMotion(k, unit[index[n]]) for k, n in zip(translations, BASE_ORIGIN, strict=True) if n in index]
    turn = np.zeros(len(names))
    for i in range(1, 6):
        bx, by, _ = geometry.base_joints[i]
        for axis, weight in (("x", -by), ("y", bx)):
            name = f"B{i + 1}{axis}"
            if name in index:
                turn[index[name]] = weight
    if np.any(turn):
        motions.append(KnownMotion(MotionKind.TURN_ABOUT_TABLE_NORMAL, turn / np.linalg.norm(turn)))
    return motions


# ---------------------------------------------------------------------- report
@dataclasses.dataclass(frozen=True)
class NullDirection:
    """One unobservable combination of parameters (a unit vector of the null space)."""

    weights: dict[str, float]
    kind: MotionKind | None = None  # a known motion of the machine, or None (no simple reading)

    @property
    def reading(self) -> str | None:
        """The plain-language reading of a known motion."""
        return None if self.kind is None else _MOTION_READING[self.kind]

    def dominant(self, fraction: float = DOMINANT_FRACTION) -> list[tuple[str, float]]:
        """The entries at least ``fraction`` of the largest, largest first."""
        largest = max(abs(w) for w in self.weights.values())
        items = [(n, w) for n, w in self.weights.items() if abs(w) >= fraction * largest]
        return sorted(items, key=lambda item: -abs(item[1]))

    def describe(self) -> str:
        terms = " ".join(f"{w:+.3f}·{n}" for n, w in self.dominant())
        return f"{self.reading}: {terms}" if self.reading else f"no simple reading: {terms}"


@dataclasses.dataclass(frozen=True)
class Gauge:
    """Parameters fixed at given values so that the others are identifiable.

    Attributes
    ----------
    fixed : tuple of str
        Names, structural ones first.
    values : tuple of float, mm
        Their values (from the model).
    kinds : tuple of GaugeKind
        Why each is fixed: the set-up, the design, or the user.
    reasons : tuple of str
        The same, said in words.
    """

    fixed: tuple[str, ...]
    values: tuple[float, ...]
    kinds: tuple[GaugeKind, ...]
    reasons: tuple[str, ...]

    def beyond_structural(self) -> tuple[str, ...]:
        """Parameters fixed for any other reason than the set-up's structural gauge."""
        return tuple(n for n, k in zip(self.fixed, self.kinds, strict=True) if k is not GaugeKind.STRUCTURAL)

    def to_dict(self) -> dict[str, object]:
        data = {field.name: list(getattr(self, field.name)) for field in dataclasses.fields(self)}
        return data | {"kinds": [k.value for k in self.kinds]}

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> Gauge:
        kinds = tuple(GaugeKind(k) for k in data["kinds"])
        return cls(
            tuple(map(str, data["fixed"])), tuple(map(float, data["values"])), kinds, tuple(map(str, data["reasons"]))
        )


@dataclasses.dataclass(frozen=True)
class ObservabilityIndices:
    """Observability indices of Sun & Hollerbach for the identifiable parameters.

    With singular values σ_1 ≥ … ≥ σ_m of the (σ-weighted) observation matrix
    over m parameters and n equations: O1 = (σ_1⋯σ_m)^(1/m)/√n, O2 = σ_m/σ_1,
    O3 = σ_m, O4 = σ_m²/σ_1, O5 = 1/Σ(1/σ_i); the condition number is 1/O2.
    """

    n_equations: int
    n_parameters: int
    singular_values: np.ndarray
    O1: float
    O2: float
    O3: float
    O4: float
    O5: float

    @property
    def condition_number(self) -> float:
        return 1.0 / self.O2 if self.O2 > 0.0 else np.inf

    def to_dict(self) -> dict[str, float]:
        indices = {name: getattr(self, name) for name in ("O1", "O2", "O3", "O4", "O5")}
        sizes = {"equations": self.n_equations, "parameters": self.n_parameters}
        return {**sizes, "condition_number": self.condition_number, **indices}


def observability_indices(matrix: np.ndarray) -> ObservabilityIndices:
    """O1–O5 of a σ-weighted observation matrix (n × m), every column identifiable."""
    singular = np.linalg.svd(matrix, compute_uv=False)
    n, m = matrix.shape
    if singular.size < m or singular[-1] <= 0.0:
        singular = np.r_[singular, np.zeros(m - singular.size)]
        return ObservabilityIndices(n, m, singular, 0.0, 0.0, 0.0, 0.0, 0.0)
    first, last = singular[0], singular[-1]
    o1 = np.exp(np.mean(np.log(singular))) / np.sqrt(n)
    indices = (o1, last / first, last, last**2 / first, 1.0 / np.sum(1.0 / singular))  # O1 … O5
    return ObservabilityIndices(n, m, singular, *(float(value) for value in indices))


@dataclasses.dataclass(frozen=True)
class IdentifiabilityReport:
    """Rank, identifiable parameters, unobservable directions and a gauge.

    Attributes
    ----------
    parameters : tuple of str
        The operator's parameters (columns).
    rank : int
        Rank of the observation matrix (held values eliminated).
    identifiable : tuple of str
        Parameters determined by the data alone (no null-space component).
    unobservable : tuple of NullDirection
        An orthonormal basis of the null space: known motions first.
    gauge : Gauge
        Parameters to fix; with them fixed, the rest has full column rank.
    singular_values : ndarray
    """

    parameters: tuple[str, ...]
    rank: int
    identifiable: tuple[str, ...]
    unobservable: tuple[NullDirection, ...]
    gauge: Gauge
    singular_values: np.ndarray

    @property
    def estimated(self) -> tuple[str, ...]:
        """Parameters left free once the gauge is fixed."""
        return tuple(n for n in self.parameters if n not in self.gauge.fixed)

    def to_dict(self) -> dict[str, object]:
        return {
            "rank": self.rank,
            "parameters": len(self.parameters),
            "parameter_names": list(self.parameters),
            "identifiable": list(self.identifiable),
            "unobservable": [d.weights for d in self.unobservable],
            "unobservable_readings": [d.reading for d in self.unobservable],
            "gauge": list(self.gauge.fixed),
            "gauge_values": list(self.gauge.values),
            "gauge_reasons": list(self.gauge.reasons),
        }

    def format(self) -> str:
        lines = [
            f"rank {self.rank} of {len(self.parameters)} parameters "
            f"({len(self.parameters) - self.rank} unobservable direction(s))",
            f"identifiable on their own ({len(self.identifiable)}): {', '.join(self.identifiable)}",
        ]
        if self.unobservable:
            lines.append("unobservable directions (null-space basis, dominant entries):")
            lines += [f"  {k + 1}. {d.describe()}" for k, d in enumerate(self.unobservable)]
        lines.append("proposed gauge (fixed at the model's values):")
        lines += [
            f"  {name} = {value:.6g} mm  ({reason})"
            for name, value, reason in zip(self.gauge.fixed, self.gauge.values, self.gauge.reasons, strict=True)
        ]
        return "\n".join(lines)


def _named_null_basis(null: np.ndarray, names: Sequence[str], motions: Sequence[KnownMotion]) -> list[NullDirection]:
    """Orthonormal null-space basis: known motions it contains first, then the rest."""
    basis, kinds = [], []  # unit vectors, and the known motion (or None) each is
    for motion in motions:
        if np.linalg.norm(null @ (null.T @ motion.direction) - motion.direction) > 1e-6:
            continue  # not (entirely) unobservable
        vector = motion.direction.copy()
        for b in basis:
            vector -= (b @ vector) * b
        if np.linalg.norm(vector) > 1e-6:
            basis.append(vector / np.linalg.norm(vector))
            kinds.append(motion.kind)
    if len(basis) < null.shape[1]:
        known = np.array(basis).T if basis else np.zeros((null.shape[0], 0))
        u = np.linalg.svd(null - known @ (known.T @ null), full_matrices=False)[0]  # of what the known leave
        for k in range(null.shape[1] - len(basis)):
            basis.append(u[:, k] * np.sign(u[np.argmax(np.abs(u[:, k])), k]))  # its largest entry positive
            kinds.append(None)
    named = zip(basis, kinds, strict=True)
    return [NullDirection(dict(zip(names, vector.tolist(), strict=True)), kind) for vector, kind in named]


def structural_gauge(geometry: Geometry, names: Sequence[str]) -> list[tuple[str, MotionKind]]:
    """The set-up's gauge (conventions §9): ᵂB_1, and B2y for the turn about the table normal.

    Returns (parameter, the motion it stands for) pairs.
    """
    names = tuple(names)
    gauge = []
    for motion in known_motions(geometry, names):
        choice = names[int(np.argmax(np.abs(motion.direction)))]
        if motion.kind is MotionKind.TURN_ABOUT_TABLE_NORMAL and "B2y" in names:
            choice = "B2y" if abs(motion.direction[names.index("B2y")]) > 0.1 else choice
        gauge.append((choice, motion.kind))
    return gauge


#: The structural gauge of a set-up over the default machine (:func:`structural_gauge_of`).
STRUCTURAL_GAUGE = (*BASE_ORIGIN, "B2y")


def structural_gauge_of(geometry: Geometry) -> tuple[str, ...]:
    """A set-up's structural gauge for ``geometry``: ᵂB_1, and for the turn about the table normal a coordinate
    of the first base joint apart from B1 (B2y for the default machine; base joints shared in pairs move it on).

    The gauge of every fit over a set-up of references (:mod:`calib.estimation.setup_fit`, and its design,
    :mod:`calib.design.mixed`). Not :func:`structural_gauge`'s rule, which the plate's identification keeps:
    that one picks among the parameters present by the turn's direction and can choose another joint's
    coordinate for a machine other than the default one.
    """
    base = np.asarray(geometry.base_joints, dtype=float)
    for i in range(1, len(base)):
        x, y = base[i, :2]
        if math.hypot(x, y) >= 1.0:  # mm: a joint this far from B1 in the table plane shows the turn
            return (*BASE_ORIGIN, f"B{i + 1}{'y' if abs(x) >= abs(y) else 'x'}")
    raise HexcalError(f"machine '{geometry.name}': every base joint is above B1: the turn about the table normal")


def analyse(
    matrix: np.ndarray,
    names: Sequence[str],
    geometry: Geometry,
    fixed: Sequence[str] | None = None,
) -> IdentifiabilityReport:
    """Identifiability of the parameters ``names`` from a σ-weighted, plane-centred matrix.

    Parameters
    ----------
    matrix : (n, p) ndarray
        Observation rows with the held values eliminated (:func:`centered_rows`).
    names : sequence of str
        Column names.
    geometry : Geometry
        The model: supplies the values of fixed parameters and the known motions.
    fixed : sequence of str, optional
        The user's gauge instead of the proposed one. It must leave the rest
        with full column rank.

    Raises
    ------
    ValueError
        If the user's gauge leaves parameters unobservable.
    """
    names = tuple(names)
    rank, singular = numerical_rank(matrix)
    null = np.linalg.svd(matrix, full_matrices=True)[2][rank:].T  # (p, p − rank)
    directions = _named_null_basis(null, names, known_motions(geometry, names))
    identifiable = tuple(n for k, n in enumerate(names) if np.linalg.norm(null[k]) < 1e-6)

    if fixed is None:
        structural = GaugeKind.STRUCTURAL
        chosen = [(n, structural, gauge_reason(structural, m)) for n, m in structural_gauge(geometry, names)]
        free = [k for k, n in enumerate(names) if n not in {c for c, _, _ in chosen}]
        sub = matrix[:, free]
        sub_rank, _ = numerical_rank(sub)
        if sub_rank < len(free):
            _, _, pivots = scipy.linalg.qr(sub, pivoting=True, mode="economic")
            chosen += [(names[free[k]], GaugeKind.DESIGN, gauge_reason(GaugeKind.DESIGN)) for k in pivots[sub_rank:]]
    else:
        parameter_index(list(fixed))
        unknown = [n for n in fixed if n not in names]
        if unknown:
            raise HexcalError(f"gauge: {unknown} are not parameters of this set-up")
        chosen = [(n, GaugeKind.USER, gauge_reason(GaugeKind.USER)) for n in fixed]
    fixed_names = [n for n, _, _ in chosen]
    free = [k for k, n in enumerate(names) if n not in fixed_names]
    free_rank, _ = numerical_rank(matrix[:, free])
    if free_rank < len(free):
        raise HexcalError(
            f"gauge: fixing {fixed_names} leaves {len(free) - free_rank} direction(s) unobservable; "
            f"the design has rank {rank} of {len(names)}, so {len(names) - rank} parameters must be fixed"
        )
    values = tuple(float(v) for v in geometry.parameters(fixed_names)) if fixed_names else ()
    gauge = Gauge(tuple(fixed_names), values, tuple(k for _, k, _ in chosen), tuple(r for _, _, r in chosen))
    return IdentifiabilityReport(names, rank, identifiable, tuple(directions), gauge, singular)


class RankDeficientError(HexcalError):
    """A covariance asked of rows that do not determine every parameter."""


def parameter_covariance(matrix: np.ndarray) -> np.ndarray:
    """Covariance (m, m) of unknowns estimated from σ-weighted rows (n, m): (JᵀJ)⁻¹ by SVD.

    The one covariance of hexcal: of a design (plane-centred rows, mm²) and of an
    identification (its weighted Jacobian at the solution, held values and lost
    motions included).

    Raises
    ------
    RankDeficientError
        If the rows do not have full column rank (relative tolerance :data:`RANK_TOLERANCE`).
    """
    _, singular, vt = np.linalg.svd(matrix, full_matrices=False)
    if singular.size < matrix.shape[1] or singular[-1] <= RANK_TOLERANCE * singular[0]:
        raise RankDeficientError("covariance: the observation matrix does not have full column rank")
    return (vt.T / singular**2) @ vt


def fit_covariance(matrix: np.ndarray, chi2: float, expected: float) -> np.ndarray:
    """The covariance of a solved fit's unknowns from its whitened Jacobian (n, m): :func:`parameter_covariance`,
    inflated by χ² over its ``expected`` value where that exceeds 1 (the data scatter more than the error model
    says). ``expected``: ν and what the declared sources the statement holds add (``ResidualNull.mean``), so
    those are not counted twice. One rule for the plate's fit and a set-up's."""
    return parameter_covariance(matrix) * (max(1.0, chi2 / expected) if expected > 0 else 1.0)


def operator_sigma(operator: ConstraintOperator, height_sigma: float, lever: float) -> np.ndarray:
    """σ (k,) of each equation: ``height_sigma`` mm for heights, height_sigma/lever rad for angles."""
    return np.array([height_sigma if u == "mm" else height_sigma / lever for u in operator.equation_units])
