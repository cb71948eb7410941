"""True machines: the geometry the calibration core does not know."""

from __future__ import annotations

import numpy as np

from calib import PARAMETER_NAMES, Geometry

#: The paper's errors (SPEC §6): uniform ±5 mm on every q_off,i, ±3 mm on every other parameter.
PAPER_OFFSET_ERROR, PAPER_OTHER_ERROR = 5.0, 3.0


def draw_true_machine(
    design: Geometry,
    rng: np.random.Generator | int | None = None,
    offset_error: float = PAPER_OFFSET_ERROR,
    other_error: float = PAPER_OTHER_ERROR,
) -> Geometry:
    """A true machine drawn uniformly around ``design`` (all 39 parameters, the probe ball included).

    The three-indicator fixture's balls stay where the design puts them: they come
    from the fixture's drawing and are not calibration parameters (SPEC §7).
    """
    return design.perturbed(rng, offset_error, other_error, names=PARAMETER_NAMES, name=f"{design.name}-true")
