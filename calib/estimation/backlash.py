"""Each leg's lost motion as an unknown of a fit: the plate's and a set-up's alike (conventions §10, §19).

A leg lags its encoder by β = lost / 2 against its last direction s (±1, recorded per row as
``dir1..dir6``): its true extension is Δq − s·β. Where a leg was approached both ways
(:func:`backlash_legs`), a fit takes its β as an unknown (:class:`LostMotions`: the lag on the
readings and its Jacobian columns), bounded at 0 (:func:`solve_at_bound`), reports each leg's lost
motion (:func:`lost_motions`) and the leg offsets as q_off − β (:func:`to_reported`): what an
extending approach reaches. The plate's equations
(:mod:`calib.estimation.identification`) and a set-up's (:mod:`calib.estimation.setup_fit`) take
them through here.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

#: Rows each way a leg needs for its lost motion to be estimated.
ROWS_EACH_WAY = 3


def backlash_legs(directions: np.ndarray | None, minimum: int = ROWS_EACH_WAY) -> list[int]:
    """Legs whose recorded last direction (``directions`` (n, 6), or None) takes both signs ``minimum`` times each."""
    if directions is None:
        return []
    signs = np.asarray(directions)
    return [leg for leg in range(6) if min(np.sum(signs[:, leg] > 0), np.sum(signs[:, leg] < 0)) >= minimum]


def lag_names(legs: Sequence[int]) -> tuple[str, ...]:
    """The lost-motion unknowns' names (each leg's lag β, half its lost motion, mm)."""
    return tuple(f"leg{leg + 1}.lag" for leg in legs)


class LostMotions:
    """The legs whose lag β a fit estimates: what it does to the readings, and its Jacobian columns.

    ``directions`` (n, 6): each row's last direction per leg; ``legs``: those estimated
    (:func:`backlash_legs`).
    """

    def __init__(self, directions: np.ndarray, legs: Sequence[int]) -> None:
        self.legs = list(legs)
        self.signs = np.asarray(directions)[:, self.legs].astype(float)

    def __len__(self) -> int:
        return len(self.legs)

    def extensions(self, dq: np.ndarray, lags: np.ndarray) -> np.ndarray:
        """The legs' true extensions (n, 6) from the readings ``dq`` and the lags β (one per estimated leg)."""
        dq = dq.copy()
        dq[:, self.legs] -= self.signs * lags
        return dq

    def columns(self, offsets: np.ndarray, per_row: int = 1) -> np.ndarray:
        """∂(equations)/∂β (n·per_row, legs) from the estimated legs' ∂/∂q_off columns: −s each, as ∂q/∂β = −s."""
        return -offsets * np.repeat(self.signs, per_row, axis=0)


def to_reported(reported: int, unknowns: int, offsets: Sequence[int], first: int) -> np.ndarray:
    """(reported, unknowns): a fit's unknowns, the lags from column ``first`` on, to what it reports, the leg
    offsets (its columns ``offsets``, one per estimated leg) as q_off − β."""
    transform = np.eye(reported, unknowns)
    for j, column in enumerate(offsets):
        transform[column, first + j] = -1.0
    return transform


def lost_motions(
    legs: Sequence[int], solution, covariance: np.ndarray, first: int
) -> tuple[dict[str, tuple[float, float]], tuple[str, ...]]:
    """Each estimated leg's lost motion and its standard error (mm), and the legs whose lag ended at its bound,
    from ``solution`` (:func:`solve_at_bound`) and the unknowns' ``covariance``, the lags from column ``first`` on."""
    backlash = {
        f"leg{leg + 1}": (2.0 * float(solution.x[first + j]), 2.0 * float(np.sqrt(covariance[first + j, first + j])))
        for j, leg in enumerate(legs)
    }
    at_bound = tuple(f"leg{leg + 1}" for j, leg in enumerate(legs) if solution.active_mask[first + j])
    return backlash, at_bound


def solve_at_bound(solve: Callable[[np.ndarray, np.ndarray], object], start: np.ndarray, lags: slice):
    """``solve(start, lower)`` unbounded first (fast); where a lag came out negative, again from there with every
    lag held at its bound, 0. The solution's ``nfev`` counts both, its ``active_mask`` the bound's."""
    free = np.full(start.shape, -np.inf)
    solution = solve(start, free)
    if solution.status > 0 and np.any(solution.x[lags] < 0.0):
        start, lower = solution.x.copy(), free.copy()
        lower[lags] = 0.0
        start[lags] = np.maximum(start[lags], 1e-9)  # strictly inside the bound
        nfev = solution.nfev
        solution = solve(start, lower)
        solution.nfev += nfev
    else:
        solution.active_mask = np.zeros(solution.x.shape, dtype=int)
    return solution


def one_sided(source: str, legs: Sequence[int]) -> str:
    """The warning for the legs not in ``legs``: approached one side only, their play counted by the budget."""
    missing = ", ".join(f"leg{leg + 1}" for leg in range(6) if leg not in legs)
    return (
        f"{source}: {missing} approached from one side only (fewer than {ROWS_EACH_WAY} rows each way): their "
        "backlash is not estimated; the error budget counts it instead"
    )


def at_bound_note(at_bound: Sequence[str]) -> str:
    """The warning for legs whose lost motion ended at its bound."""
    return (
        f"the lost motion of {', '.join(at_bound)} ended at its bound, 0: that leg shows no backlash "
        "(or the data hold an error that looks like negative play)"
    )
