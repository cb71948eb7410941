"""The selection both design searches share: greedy QR, then condition-number augmentation (paper eqs. 8–11).

conventions §11, §19. A design in progress (:class:`Selection`) holds the
configurations chosen so far and their whitened rows, in groups that each hold
a planned number (a plate's planes; a set-up's touches and levels). Its two
phases are written here once:

1. **Greedy QR** (eqs. 8–10, :meth:`Selection.greedy`): the candidate whose k
   new rows are most independent of the rows so far, the smallest
   M = Σ 1/|r_jj| over the new diagonal entries of R, is added one at a time
   from the groups not yet full. When some r_jj vanish for every candidate, the
   t smallest are dropped from M; the phase ends when no candidate adds rank.
2. **Augmentation** (eq. 11, :meth:`Selection.augment`): until every group is
   full, the candidate that minimises the condition number N of the stacked rows
   over the determined directions.

Where the candidates come from is a subclass's (:meth:`Selection.best`): an
optimiser over each plane's free vector (:class:`calib.design.search.Search`,
the plate's), or candidates drawn beforehand (:class:`Pool`, a set-up's). What
the two searches differ in are parameters: whether a group's held value is
eliminated (a plate's plane: its first configuration is its reference, and rows
count as differences from the plane's) or is an unknown of its own (a set-up's);
prior rows that count from the start (a set-up's squareness priors and length
standards); whether M weighs a candidate's new diagonal entries by the norm of
its rows (a set-up's references differ in scale) or as they are (the paper's);
how often a stochastic search may fail before a rank step is given up.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import scipy.linalg

from calib.design.record import DesignError
from calib.estimation.observability import RANK_TOLERANCE, centered_rows, numerical_rank

#: The score of a candidate that cannot be taken (unreachable, or adding no rank).
PENALTY = 1e30
#: Scores of a pool's candidates this close, relatively, are equal: the first drawn is taken.
TIE = 1e-12


class Selection:
    """A design in progress: its groups and their quotas, the chosen configurations and their rows, the history.

    Subclasses say where the candidates come from (:meth:`best`), what a chosen one's rows are
    (:meth:`rows_of`), what the history records (:meth:`step`) and how a group is named (:meth:`label`).

    Parameters
    ----------
    unknowns : int
        Columns of the rows.
    k : int
        Rows per configuration.
    quotas : sequence of int or None
        Configurations each group is to hold; None: as many as the greedy phase adds.
    priors : (r, unknowns) ndarray, optional
        Rows that count from the start, before any configuration.
    eliminate : bool
        Each group's held value is eliminated: the group's first configuration is its reference (added
        before the greedy phase), greedy rows are differences from it, and the stacked rows are centred
        per group.
    tolerance : float
        A new diagonal entry of R adds rank above this fraction of the norm of the candidate's rows.
    relative : bool
        M weighs a candidate's new diagonal entries by the norm of its rows (else as they are).
    retries : int
        Failed greedy searches before a rank step is given up (a stochastic search retries; a pool need not).
    every : int
        A progress line every this many configurations.
    say : callable, optional
        Receives the progress lines.
    """

    def __init__(
        self,
        unknowns: int,
        k: int,
        quotas: Sequence[int | None],
        *,
        priors: np.ndarray | None = None,
        eliminate: bool = False,
        tolerance: float = RANK_TOLERANCE,
        relative: bool = False,
        retries: int = 0,
        every: int = 1,
        say: Callable[[str], None] | None = None,
    ) -> None:
        self.unknowns, self.k, self.quotas = unknowns, k, list(quotas)
        self.priors = np.zeros((0, unknowns)) if priors is None else np.asarray(priors, dtype=float)
        self.eliminate, self.tolerance, self.relative = eliminate, tolerance, relative
        self.retries, self.every, self.say = retries, every, say or (lambda line: None)
        self.group_of: list[int] = []
        self.items: list[Any] = []  # what each chosen configuration is to its subclass: a pose, a pool index
        self.rows: list[np.ndarray] = []  # (k, unknowns) per configuration, whitened
        self.history: list[Any] = []

    # -- what a subclass says
    def best(self, score: Score, groups: list[int], phase: str) -> tuple[int, Any, float] | None:
        """The candidate of ``groups`` with the smallest ``score``: (group, item, score); None if none can be taken."""
        raise NotImplementedError

    def rows_of(self, item: Any) -> np.ndarray:
        """A candidate's rows (k, unknowns)."""
        raise NotImplementedError

    def step(self, phase: str, group: int, score: float) -> Any:
        """The history's entry for a configuration just added."""
        raise NotImplementedError

    def label(self, group: int) -> str:
        """A group as the progress lines name it."""
        return f"group {group}"

    def cannot_fill(self, groups: list[int]) -> DesignError:
        """The error when no candidate of ``groups`` can be added while they are not yet full."""
        counts = {g: self.count(g) for g in groups}
        return DesignError(f"{', '.join(self.label(g) for g in groups)}: no candidate left (so far {counts})")

    # -- bookkeeping
    def count(self, group: int) -> int:
        return self.group_of.count(group)

    def open_groups(self) -> list[int]:
        """The groups not yet holding their quota."""
        return [g for g, quota in enumerate(self.quotas) if quota is None or self.count(g) < quota]

    def add(self, group: int, item: Any, phase: str, score: float, rows: np.ndarray | None = None) -> None:
        """Add a configuration (its ``rows`` when already computed) and its history entry."""
        self.group_of.append(group)
        self.items.append(item)
        self.rows.append(self.rows_of(item) if rows is None else rows)
        self.history.append(self.step(phase, group, score))

    def references(self) -> np.ndarray:
        """Each group's first rows (its reference, when held values are eliminated): (groups, k, unknowns)."""
        return np.array([self.rows[self.group_of.index(g)] for g in range(len(self.quotas))])

    def matrix(self, columns: np.ndarray | None = None) -> np.ndarray:
        """The stacked rows over ``columns`` (default all): priors, then the rows, centred per group if eliminated."""
        columns = np.arange(self.unknowns) if columns is None else columns
        if not self.rows:
            return self.priors[:, columns]
        rows = np.array(self.rows)[:, :, columns]
        body = centered_rows(rows, np.array(self.group_of)) if self.eliminate else rows.reshape(-1, len(columns))
        return np.vstack([self.priors[:, columns], body]) if len(self.priors) else body

    def gram(self, columns: np.ndarray) -> np.ndarray:
        matrix = self.matrix(columns)
        return matrix.T @ matrix

    def rank(self) -> int:
        return numerical_rank(self.matrix())[0] if self.rows or len(self.priors) else 0

    def _progress(self, line: str) -> None:
        if len(self.rows) % self.every == 0:
            self.say(line)

    # -- the two phases
    def greedy(self) -> int:
        """Add the most independent candidate, one at a time, until none adds rank (eqs. 8–10); the rank reached."""
        basis = np.zeros((self.unknowns, 0))  # a plate's references add no difference rows; priors do
        for row in self.priors:
            basis = extend_basis(basis, row[None], self.tolerance)
        dropped, failures = 0, 0
        while dropped < self.k and basis.shape[1] < self.unknowns and (groups := self.open_groups()):
            found = self.best(GreedyScore(self, basis, dropped), groups, "greedy")
            if found is not None:
                group, item, value = found
                rows = self.rows_of(item)
                difference = rows - self.rows[self.group_of.index(group)] if self.eliminate else rows
                extended = extend_basis(basis, difference, self.tolerance)
                if extended.shape[1] > basis.shape[1]:
                    basis, failures = extended, 0
                    self.add(group, item, "greedy", value, rows)
                    where, rank = self.label(group), basis.shape[1]
                    self._progress(f"greedy: configuration {len(self.rows)} on {where}, M = {value:.4g}, rank {rank}")
                    continue
            failures += 1  # no candidate, or one that adds no rank after all
            if failures > self.retries:
                dropped, failures = dropped + 1, 0
        return basis.shape[1]

    def augment(self, columns: np.ndarray, rank: int | None = None) -> None:
        """Fill every group with the candidate of smallest N over ``columns``' ``rank`` largest directions (eq. 11).

        Every quota must be a number.
        """
        total = sum(self.quotas)
        while groups := self.open_groups():
            found = self.best(ConditionScore(self, columns, rank), groups, "augment")
            if found is None:
                raise self.cannot_fill(groups)
            group, item, value = found
            self.add(group, item, "augment", value)
            self._progress(f"augment: configuration {len(self.rows)}/{total} on {self.label(group)}, N = {value:.4g}")


class GreedyScore:
    """M_t of paper eq. 10 for candidates: Σ 1/|r_jj| over the k − t largest new diagonal entries of R."""

    leverage = None  # no cheap shortlist: every candidate is scored

    def __init__(self, selection: Selection, basis: np.ndarray, dropped: int) -> None:
        self.basis, self.keep = basis, selection.k - dropped
        self.tolerance, self.relative = selection.tolerance, selection.relative
        self.references = selection.references() if selection.eliminate else None

    def __call__(self, groups: np.ndarray, rows: np.ndarray) -> np.ndarray:
        if self.references is not None:
            rows = rows - self.references[groups]
        projected = rows - (rows @ self.basis) @ self.basis.T if self.basis.size else rows
        diagonal = np.abs(np.diagonal(np.linalg.qr(np.swapaxes(projected, 1, 2), mode="r"), axis1=1, axis2=2))
        diagonal = -np.sort(-diagonal, axis=1)[:, : self.keep]
        scale = np.maximum(np.linalg.norm(rows, axis=(1, 2)), 1e-300)
        vanishing = diagonal[:, -1] <= self.tolerance * scale
        if self.relative:
            diagonal = diagonal / scale[:, None]
        values = np.sum(1.0 / np.maximum(diagonal, 1e-300), axis=1)
        values[vanishing] = PENALTY
        return values


class ConditionScore:
    """N of paper eq. 11 for candidates: the condition number once the candidate is added (held values eliminated)."""

    def __init__(self, selection: Selection, columns: np.ndarray, rank: int | None = None) -> None:
        self.columns, self.gram, self.eliminate = columns, selection.gram(columns), selection.eliminate
        self.rank = len(columns) if rank is None else rank
        if self.eliminate:  # a candidate's deviation from its group's mean, weighted n/(n+1), updates the gram
            group_of = np.array(selection.group_of)
            rows = np.array(selection.rows)[:, :, columns]
            groups = range(len(selection.quotas))
            self.counts = np.array([np.sum(group_of == g) for g in groups])
            self.means = np.array([rows[group_of == g].mean(axis=0) for g in groups])

    def _deviations(self, groups: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The rows (S, k, m) that update the gram, and their weight (S,) (None: 1)."""
        if not self.eliminate:
            return rows[:, :, self.columns], None
        n = self.counts[groups]
        return rows[:, :, self.columns] - self.means[groups], n / (n + 1.0)

    def __call__(self, groups: np.ndarray, rows: np.ndarray) -> np.ndarray:
        deviation, weight = self._deviations(groups, rows)
        update = np.einsum("ski,skj->sij", deviation, deviation)
        if weight is not None:
            update = update * weight[:, None, None]
        values = conditions(self.gram[None] + update, self.rank)
        return np.where(np.isfinite(values), values, PENALTY)

    def leverage(self, groups: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Each candidate's leverage on the weakest directions so far (a cheap shortlist for N)."""
        inverse = np.linalg.pinv(self.gram, rcond=1e-12, hermitian=True)
        deviation, weight = self._deviations(groups, rows)
        flat = deviation.reshape(-1, len(self.columns))
        leverage = np.sum((flat @ inverse) * flat, axis=1).reshape(len(groups), -1).sum(axis=1)
        return leverage if weight is None else leverage * weight


#: A candidate's score: ``score(groups (S,), rows (S, k, p))`` → (S,), the smallest best; ``score.leverage``, when
#: not None, ranks candidates cheaply for a shortlist.
Score = GreedyScore | ConditionScore


def conditions(grams: np.ndarray, rank: int) -> np.ndarray:
    """σ_max/σ_min of the rows whose normal matrices are ``grams`` (S, m, m), over their ``rank`` largest directions.

    inf where that smallest direction vanishes.
    """
    if rank < 1:
        return np.full(len(grams), np.inf)
    eigen = np.linalg.eigvalsh(grams)
    low = eigen[:, -rank]
    with np.errstate(divide="ignore", invalid="ignore"):
        values = np.sqrt(eigen[:, -1] / low)
    return np.where(np.isfinite(values) & (low > 0.0), values, np.inf)


def extend_basis(basis: np.ndarray, rows: np.ndarray, tolerance: float = RANK_TOLERANCE) -> np.ndarray:
    """Orthonormal basis of span(basis) + span(rows), rows (k, p); QR with column pivoting."""
    projected = rows - (rows @ basis) @ basis.T if basis.size else rows
    q, r, _ = scipy.linalg.qr(projected.T, pivoting=True, mode="economic")
    diagonal = np.abs(np.diag(r))
    scale = max(np.linalg.norm(rows), 1e-300)
    new = q[:, diagonal > tolerance * scale]
    return np.column_stack([basis, new]) if basis.size else new


class Pool(Selection):
    """A selection among candidates drawn beforehand: their rows and groups, each candidate taken at most once.

    Parameters
    ----------
    rows : (N, k, p) ndarray
        Every candidate's rows.
    group_of : (N,) array of int
        Every candidate's group.
    quotas : sequence of int
    step : callable
        ``step(phase, group, score)``: the history's entry.
    label : callable
        ``label(group)``: a group as the progress lines name it.
    shortlist : int, optional
        Augmenting, N is computed for only this many candidates, those with the largest leverage on the
        weakest directions (default: every candidate).
    **options
        As :class:`Selection`'s.
    """

    def __init__(
        self,
        rows: np.ndarray,
        group_of: np.ndarray,
        quotas: Sequence[int],
        *,
        step: Callable[[str, int, float], Any],
        label: Callable[[int], str],
        shortlist: int | None = None,
        **options: Any,
    ) -> None:
        super().__init__(rows.shape[2], rows.shape[1], quotas, **options)
        self.pool, self.pool_group = rows, np.asarray(group_of)
        self.available = np.ones(len(rows), dtype=bool)
        self.step, self.label, self.shortlist = step, label, shortlist  # the caller's, in place of the methods

    def best(self, score: Score, groups: list[int], phase: str) -> tuple[int, int, float] | None:
        candidates = np.flatnonzero(self.available & np.isin(self.pool_group, groups))
        if candidates.size == 0:
            return None
        if self.shortlist is not None and score.leverage is not None:
            leverage = score.leverage(self.pool_group[candidates], self.pool[candidates])
            candidates = candidates[np.argsort(leverage)[::-1][: self.shortlist]]
        values = score(self.pool_group[candidates], self.pool[candidates])
        # the first of those equal to rounding (drawn order, or leverage order when shortlisted): a choice
        # among equals does not hang on the arithmetic's last bits
        best = int(np.argmax(values <= values.min() * (1.0 + TIE)))
        if not values[best] < PENALTY:
            return None
        return int(self.pool_group[candidates[best]]), int(candidates[best]), float(values[best])

    def rows_of(self, item: int) -> np.ndarray:
        return self.pool[item]

    def add(self, group: int, item: int, phase: str, score: float, rows: np.ndarray | None = None) -> None:
        self.available[item] = False
        super().add(group, item, phase, score, rows)
