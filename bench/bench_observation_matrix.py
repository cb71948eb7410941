"""Exact observation matrix vs central finite differences, 180 configurations.

Target: the exact matrix (implicit differentiation) ≥ 30× faster than finite
differences of the forward kinematics (central, step 1e-4 mm, the same batched
FK warm-started at the solution), for C1 (39 parameters) and C3 (36).
"""

from __future__ import annotations

import time

import numpy as np

from calib import C1, C3, Geometry, inverse_kinematics, observation_matrix
from calib.estimation.equations import FD_STEP_MM, PAPER_FD_STEP_MM
from calib.machine.workspace import sample_poses


def best_of(repeats: int, function, *args, **kwargs):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = function(*args, **kwargs)
        times.append(time.perf_counter() - start)
    return min(times), result


def main() -> None:
    geometry = Geometry.load("pmc-design")
    dq = inverse_kinematics(geometry, sample_poses(geometry, 180, rng=0))
    print("observation matrix of 180 configurations, pmc-design")
    for operator in (C1, C3):
        observation_matrix(geometry, operator, dq[:2])
        observation_matrix(geometry, operator, dq[:2], method="central")
        exact_time, exact = best_of(20, observation_matrix, geometry, operator, dq)
        fd_time, central = best_of(5, observation_matrix, geometry, operator, dq, method="central")
        _, paper = best_of(1, observation_matrix, geometry, operator, dq, method="forward", step=PAPER_FD_STEP_MM)
        norm = np.linalg.norm(exact.matrix, 2)
        central_error = np.abs(central.matrix - exact.matrix).max() / norm
        paper_error = np.abs(paper.matrix - exact.matrix).max() / norm
        print(
            f"  {operator.name} ({exact.matrix.shape[0]} × {exact.matrix.shape[1]}):"
            f" exact {exact_time * 1e3:7.2f} ms, central differences {fd_time * 1e3:7.1f} ms"
            f"  → {fd_time / exact_time:5.0f}× (target ≥ 30×)"
        )
        print(
            f"      max |FD − exact| / ‖J‖₂: central step {FD_STEP_MM:g} mm {central_error:.1e},"
            f" paper's forward step {PAPER_FD_STEP_MM:g} mm {paper_error:.1e}"
        )


if __name__ == "__main__":
    main()
