"""`hexcal commission` with its defaults: wall time and its split, identification alone, peak memory.

Targets: the whole run ≤ 60 s on this 2-core machine (the design computed, not
cached); identification ≤ 2 s, printed beside ``least_squares`` with a
finite-difference Jacobian on the same data; peak memory of the run ≤ 1.5 GB.
Then ``hexcal commission --setup plate+square`` on the physics end to end (its
mixed design computed): ≤ 90 s, beside the default run's time as its baseline.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from calib import Geometry
from calib.identification import identify
from calib.measurements import read_measurements
from calib.record import RunRecord


def main() -> None:
    with tempfile.TemporaryDirectory() as scratch:
        run = Path(scratch) / "run"
        environment = {**os.environ, "HEXCAL_CACHE": str(Path(scratch) / "cache")}
        wall = _timed(["commission", "--out", str(run)], environment)
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        setup_wall = _timed(["commission", "--setup", "plate+square", "--out", str(run) + "-setup"], environment)
        setup_summary = json.loads((Path(str(run) + "-setup") / "summary.json").read_text())
        record = RunRecord.load(run)
        model = Geometry.load(run / "design" / "machine.toml")
        data = read_measurements(run / "measurements.csv")
        exact = identify(model, data)
        numeric = identify(model, data, jacobian="2-point")
    moved = record.evaluation.displacement_error_um
    split = ", ".join(f"{name} {seconds:.1f} s" for name, seconds in record.timings.wall_split_s.items())
    print(
        f"hexcal commission (defaults: C1, 3 × 60, physics, paper sensing, backlash): "
        f"{wall:.1f} s wall including start-up (target ≤ 60 s)"
    )
    print(f"  split: {split}")
    print(
        f"  identification, exact Jacobian: {exact.wall:.3f} s, {exact.nfev} evaluations, {exact.status} (target ≤ 2 s)"
    )
    print(
        f"  least_squares with a 2-point finite-difference Jacobian: {numeric.wall:.3f} s, "
        f"{numeric.nfev} evaluations, {numeric.status} → {numeric.wall / exact.wall:.0f}× slower"
    )
    print(f"  peak memory of the run: {peak:.0f} MB (target ≤ 1500 MB)")
    accuracy = setup_summary["accuracy"]
    print(
        f"hexcal commission --setup plate+square (physics): {setup_wall:.1f} s wall including start-up "
        f"(target ≤ 90 s; the default run above: {wall:.1f} s); {setup_summary['status']}, "
        f"{setup_summary['configurations_measured']} of {setup_summary['configurations_planned']} configurations, "
        f"predicted {accuracy['predicted']['max_um']:.1f} µm, true {accuracy['true']['max_um']:.1f} µm"
    )
    print(
        f"  result: validation P-V design {record.validation.design_pv_um:.0f} µm → calibrated "
        f"{record.validation.calibrated_pv_um:.1f} µm; displacement errors "
        f"{moved['design']:.0f} → {moved['calibrated']:.1f} µm"
    )


def _timed(arguments: list[str], environment: dict[str, str]) -> float:
    """Wall time, s, of one hexcal command (start-up included)."""
    hexcal = Path(sys.executable).with_name("hexcal")
    started = time.perf_counter()
    subprocess.run(
        [str(hexcal), *arguments], env=environment, check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    return time.perf_counter() - started


if __name__ == "__main__":
    main()
