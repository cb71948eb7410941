"""Configuration design: the paper's simulation sizes, against a uniform random design.

Targets: C1 3 planes × 60 and C3 3 planes × 20 each designed in ≤ 10 s on this
2-core machine; the design clearly better than a design of the same size drawn
uniformly from the reachable set (condition number, O1–O5, predicted standard errors).
One design over a mixed set-up (plate+square: the plate at three heights and two faces
of a square, 300 configurations) in ≤ 15 s with a cold design cache (the plate's C1
design computed inside), against the same counts drawn at random on the faces.
"""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np

from calib import C1, C3, Geometry
from calib.design import design_configurations, uniform_design
from calib.setup.planes import default_planes


def summary(design) -> str:
    indices = design.indices()
    errors = np.array(list(design.standard_errors().values())) * 1e3
    heights = design.height_standard_errors() * 1e3
    return (
        f"N {indices.condition_number:8.1f}  O1 {indices.O1:7.3f}  O2 {indices.O2:.2e}  "
        f"O3 {indices.O3:7.3f}  O4 {indices.O4:.2e}  O5 {indices.O5:6.3f}  "
        f"σ(ρ) median {np.median(errors):6.2f} max {errors.max():7.1f} µm  "
        f"σ(height) max {heights.max():5.2f} µm"
    )


def main() -> None:
    machine = Geometry.load("pmc-design")
    _ = machine.home_pose  # kernels compiled / loaded from cache before timing
    design_configurations(machine, C3, default_planes(C3, 1), None, free=["px", "py"], rng=0)
    for operator, per_plane in ((C1, 60), (C3, 20)):
        planes = default_planes(operator, 3)
        start = time.perf_counter()
        ours = design_configurations(machine, operator, planes, per_plane, rng=0)
        wall = time.perf_counter() - start
        uniform = uniform_design(machine, operator, planes, per_plane, rng=0)
        print(
            f"{operator.name}: 3 planes × {per_plane} configurations, rank {ours.report.rank}, "
            f"designed in {wall:.1f} s (target ≤ 10 s)"
        )
        print(f"  greedy QR + augmentation: {summary(ours)}")
        print(f"  uniform random (baseline): {summary(uniform)}")
    mixed_setup(machine)


def mixed_setup(machine: Geometry) -> None:
    from calib.design.mixed import design_setup
    from calib.estimation.reference_equations import SetupRows, setup_rows
    from calib.estimation.setup_fit import assess_setup
    from calib.setup.references import SETUPS

    setup = SETUPS["plate+square"]
    with tempfile.TemporaryDirectory() as scratch:
        os.environ["HEXCAL_CACHE"] = scratch  # cold: the plate's C1 design is part of the time
        start = time.perf_counter()
        design = design_setup(machine, setup, rng=0)
        wall = time.perf_counter() - start
    drawn = setup_rows(machine, setup, rng=0)
    plate = design.rows.touch == 0
    random_faces = SetupRows(
        np.r_[design.rows.touch[plate], drawn.touch[drawn.touch > 0]],
        np.r_[design.rows.level[plate], drawn.level[drawn.touch > 0]],
        np.vstack([design.rows.poses[plate], drawn.poses[drawn.touch > 0]]),
    )
    ours, baseline = assess_setup(machine, setup, design.rows), assess_setup(machine, setup, random_faces)
    print(
        f"mixed set-up {setup.name}: {len(design.rows.poses)} configurations, rank {design.rank} of "
        f"{design.unknowns}, designed in {wall:.1f} s (target ≤ 15 s; cold cache)"
    )
    print(
        f"  predicted max_um {ours.accuracy.max_um:.1f} µm (X {ours.accuracy.x_um:.1f}, Y {ours.accuracy.y_um:.1f}); "
        f"faces drawn at random (baseline): {baseline.accuracy.max_um:.1f} µm "
        f"(X {baseline.accuracy.x_um:.1f}, Y {baseline.accuracy.y_um:.1f})"
    )


if __name__ == "__main__":
    main()
