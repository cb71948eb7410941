"""Plots as PNG files (matplotlib, no display needed).

matplotlib is imported when a plot is drawn, not with :mod:`calib`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def condition_number_curve(design) -> tuple[np.ndarray, np.ndarray]:
    """(equations ÷ parameters, N) after each augmentation step of a design (paper Fig. 4)."""
    steps = [s for s in design.history if s.phase == "augment"]
    parameters = len(design.report.estimated)
    ratio = np.array([s.equations / parameters for s in steps])
    return ratio, np.array([s.score for s in steps])


def plot_condition_numbers(designs: Sequence, labels: Sequence[str], path: str | os.PathLike[str]) -> Path:
    """N(F) against equations ÷ parameters for several designs (the paper's Fig. 4)."""
    plt = _pyplot()
    figure, axes = plt.subplots(figsize=(6.4, 4.2))
    for design, label in zip(designs, labels, strict=True):
        ratio, condition = condition_number_curve(design)
        axes.semilogy(ratio, condition, label=label)
    axes.axvline(4.0, color="grey", linestyle=":", linewidth=1)
    axes.set_xlabel("equations ÷ identifiable parameters")
    axes.set_ylabel("condition number N = σ₁ / σ_min")
    axes.set_title("Condition-number augmentation (paper Fig. 4)")
    axes.grid(True, which="both", alpha=0.3)
    axes.legend()
    figure.tight_layout()
    path = Path(path)
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path
