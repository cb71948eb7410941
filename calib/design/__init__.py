"""Calibration design (conventions §11): which configurations to visit, found off-line on the design model.

- :mod:`~calib.design.record` — :class:`Design`, what a design is and what it predicts;
- :mod:`~calib.design.selection` — the selection both design searches share: greedy QR, then
  condition-number augmentation (:class:`~calib.design.selection.Selection`), among a pool or an optimiser's candidates;
- :mod:`~calib.design.search` — the plate's design: the two phases over each plane's free vector
  (:func:`design_configurations`), and a uniform baseline;
- :mod:`~calib.design.folder` — the design folder a user keeps (:func:`save_design`, :func:`load_design`);
- :mod:`~calib.design.cache` — designs computed once per set of settings, in the user's cache;
- :mod:`~calib.design.mixed` — one design over a set-up of several references: the two phases among drawn candidates.

Layer 5: may import :mod:`calib.estimation` and every layer below it, numpy and scipy (matplotlib for the
folder's plot, when drawn).
"""

from calib.design.cache import cached_design, design_key
from calib.design.folder import CONFIGURATION_COLUMNS, load_design, save_design
from calib.design.record import Design, DesignError, DesignStep


def __getattr__(name: str) -> object:
    """The design search (scipy.optimize and all) loads when it is first asked for, not with a design's record."""
    if name in ("design_configurations", "uniform_design"):
        from calib.design import search

        return getattr(search, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "CONFIGURATION_COLUMNS",
    "Design",
    "DesignError",
    "DesignStep",
    "cached_design",
    "design_configurations",
    "design_key",
    "load_design",
    "save_design",
    "uniform_design",
]
