"""Monte Carlo studies: runs per second per worker, speed-up from 1 to 2 workers, memory per worker.

Targets: speed-up from 1 to 2 workers ≥ 1.8× on a study of 48 twin runs
(C1, 3 × 20), on the local process pool and on a Dask LocalCluster (workers
warm up once; start-up included); peak memory per worker ≤ 1 GB. Also printed:
runs per second per worker for the kinematic twin and the physics testbed
(C1, 3 × 20). The designs are computed (and cached) before timing: a study
computes each cell's design once. Run it on a quiet machine: the speed-up of
two workers on two cores is what a busy core takes away.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from calib import Geometry
from calib.design import cached_design
from testbed.lab.study import run_study
from testbed.lab.study_factors import Study


def timed(study: Study, workers: int, folder: Path, scheduler: str | None = None) -> tuple[float, list[dict]]:
    started = time.perf_counter()
    rows = run_study(study, folder, workers=workers, scheduler=scheduler)
    return time.perf_counter() - started, rows


def main() -> None:
    with tempfile.TemporaryDirectory() as scratch:
        os.environ["HEXCAL_CACHE"] = str(Path(scratch) / "cache")
        model = Geometry.load("pmc-design")
        cached_design(model, "C1", 3, 20)
        twin = Study({"constraint": ["C1"], "per_plane": [20], "testbed": ["twin"]}, runs=48, seed=1)
        one, rows_one = timed(twin, 1, Path(scratch) / "twin-1")
        two, rows_two = timed(twin, 2, Path(scratch) / "twin-2")
        dask_one, _ = timed(twin, 1, Path(scratch) / "dask-1", scheduler="local")
        dask_two, _ = timed(twin, 2, Path(scratch) / "dask-2", scheduler="local")
        physics = Study({"constraint": ["C1"], "per_plane": [20], "testbed": ["physics"]}, runs=4, seed=1)
        physics_time, rows_physics = timed(physics, 2, Path(scratch) / "physics-2")
    memory = max(r["worker_peak_mb"] for r in rows_one + rows_two + rows_physics)
    per_run_twin = sum(r["wall_s"] for r in rows_two) / len(rows_two)
    per_run_physics = sum(r["wall_s"] for r in rows_physics) / len(rows_physics)
    print(
        f"twin study, {twin.runs} runs (C1, 3 × 20), process pool: 1 worker {one:.1f} s, 2 workers {two:.1f} s "
        f"→ speed-up {one / two:.2f}× (target ≥ 1.8×; start-up included)"
    )
    print(
        f"  the same on a Dask LocalCluster: 1 worker {dask_one:.1f} s, 2 workers {dask_two:.1f} s "
        f"→ speed-up {dask_one / dask_two:.2f}× (target ≥ 1.8×)"
    )
    print(
        f"  per worker: twin {1 / per_run_twin:.2f} runs/s ({per_run_twin:.2f} s per run), "
        f"physics (C1, 3 × 20) {1 / per_run_physics:.3f} runs/s ({per_run_physics:.1f} s per run)"
    )
    print(f"  physics study, {physics.runs} runs on 2 workers: {physics_time:.1f} s")
    print(f"  peak memory per worker: {memory:.0f} MB (target ≤ 1024 MB)")


if __name__ == "__main__":
    main()
