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


#: An axes title's height, in axes coordinates, given to ``set_title``: left to matplotlib, it measures the
#: axes' tick labels with one more pass over them for every title at every draw.
TITLE_Y = 1.0


def fixed_margins(
    figure, left: float, right: float, bottom: float, top: float, wspace: float = 0.2, hspace: float = 0.2
) -> None:
    """Set ``figure``'s margins, in inches from each edge, once, in place of ``tight_layout``.

    ``tight_layout`` measures every label by drawing the figure once more, and leaves a layout engine behind
    that makes ``savefig`` draw it yet again before the real draw: fixed margins draw each figure once.
    ``wspace``, ``hspace``: the gaps between axes, as fractions of their average width and height (matplotlib's).
    """
    width, height = figure.get_size_inches()
    figure.subplots_adjust(
        left=left / width,
        right=1.0 - right / width,
        bottom=bottom / height,
        top=1.0 - top / height,
        wspace=wspace,
        hspace=hspace,
    )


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
    axes.set_title("Condition-number augmentation (paper Fig. 4)", y=TITLE_Y)
    axes.grid(True, which="both", alpha=0.3)
    axes.legend()
    fixed_margins(figure, left=1.0, right=0.15, bottom=0.6, top=0.4)
    path = Path(path)
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path
