"""Regenerate docs/ballbar.md: does the virtual ballbar tell the truth, and what does it see?

Run from the repository root with the project installed::

    .venv/bin/python docs/ballbar.py            # a few minutes on 2 cores; resumable

Three questions, each over seeded true machines:

1. An exact machine, calibrated with exact sensing (``--ideal`` twin, seeds 0–4): is the calibrated
   circular deviation G ≤ 0.1 µm in every plane?
2. The default sensing and the ``precision`` profile (twin seeds 0–19, physics seeds 0–2): does the
   virtual bar's G of the calibrated model agree with the G the same processing gives from the true
   tool points along the same circle, within 10 % + 0.5 µm?
3. A hidden in-plane error — per-leg lead errors N(0, 200 ppm) on a machine commanded with its own
   true geometry (seeds 0–9): does the bar's elliptic diagnostic (scale mismatch, squareness) have
   the sign and size (within 20 %) of the in-plane linear map fitted to the true tool points?

Runs go to ``runs/ballbar/`` (re-running resumes); tables and a plot come here.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from calib import Geometry, point_positions
from calib.checks.ballbar import PLANES, circle_angles, circle_poses, evaluate_trace
from calib.run.contents import ballbar_traces
from calib.run.figures import plot_ballbar
from testbed import HardwareOptions, KinematicTwin, draw_true_machine
from testbed.imperfections import Imperfections, LeadError
from testbed.lab.ballbar import VirtualBallbar, run_circle
from testbed.lab.commission import CommissionSettings, run_commissioning
from testbed.lab.study import read_rows, run_study
from testbed.lab.study_factors import Study

DOCS = Path(__file__).resolve().parent
RUNS = Path("runs") / "ballbar"
IDEAL_SEEDS, TWIN_SEEDS, PHYSICS_SEEDS, LEAD_SEEDS = 5, 20, 3, 10
LEAD_SD_PPM = 200.0
#: A diagnostic smaller than this (ppm or µrad) is within the bar's noise: its sign is not judged.
JUDGED = 10.0


def ideal_runs() -> list[dict[str, float]]:
    rows = []
    for seed in range(IDEAL_SEEDS):
        folder = RUNS / f"ideal-{seed}"
        if not (folder / "summary.json").exists():
            print(f"ideal twin, seed {seed} → {folder}", file=sys.stderr)
            run_commissioning(CommissionSettings(physics=False, ideal=True, recording=False, seed=seed), folder)
        ballbar = json.loads((folder / "summary.json").read_text())["ballbar"]
        rows.append({plane: ballbar[plane]["calibrated_um"] for plane in PLANES})
    return rows


def study_rows(label: str, factors: dict[str, list[object]], runs: int) -> list[dict[str, object]]:
    folder = RUNS / label
    print(f"{label} → {folder}", file=sys.stderr)
    run_study(Study(factors, runs=runs, plain_seeds=True), folder, progress=lambda line: print(f"  {line}"))
    return sorted(read_rows(folder), key=lambda row: row["run"])


def agreement(rows: list[dict[str, object]]) -> tuple[list[str], bool]:
    lines, holds = [], True
    for row in rows:
        cells = []
        for plane in PLANES:
            bar, truth = row.get(f"ballbar_{plane}_um"), row.get(f"ballbar_{plane}_truth_um")
            if bar is None or truth is None:
                cells.append("—")
                holds = False
                continue
            ok = abs(bar - truth) <= 0.1 * truth + 0.5
            holds &= ok
            cells.append(f"{bar:.2f} / {truth:.2f}{'' if ok else ' **✗**'}")
        lines.append(f"| {row['seed']} | {row['status']} | " + " | ".join(cells) + " |")
    return lines, holds


def lead_diagnostics() -> tuple[list[str], bool]:
    design = Geometry.load("pmc-design")
    lines, holds = [], True
    for seed in range(LEAD_SEEDS):
        rng = np.random.default_rng(seed)
        truth = draw_true_machine(design, seed)
        lead = Imperfections(lead=LeadError(scale_ppm=rng.normal(0.0, LEAD_SD_PPM, 6)))
        for plane, (a, b) in PLANES.items():
            with KinematicTwin(truth, HardwareOptions(), rng=seed, imperfections=lead) as machine:
                run = run_circle(machine, truth, truth, plane, "ccw", VirtualBallbar(), rng=seed)
            poses, centre = circle_poses(truth, plane, 100.0, circle_angles("ccw"))
            commanded = point_positions(poses, truth.probe_ball)
            design_matrix = np.column_stack([commanded[:, [a, b]] - centre[[a, b]], np.ones(len(commanded))])
            linear, *_ = np.linalg.lstsq(design_matrix, (run.tool_points - commanded)[:, [a, b]], rcond=None)
            expected = ((linear[0, 0] - linear[1, 1]) * 1e6, (linear[1, 0] + linear[0, 1]) * 1e6)
            result = evaluate_trace(run.trace)
            measured = (result.scale_mismatch_ppm, result.squareness_urad)
            cells = []
            for got, want in zip(measured, expected, strict=True):
                judged = abs(want) > JUDGED
                ok = not judged or (np.sign(got) == np.sign(want) and abs(got - want) <= 0.2 * abs(want))
                holds &= ok
                cells.append(f"{got:+.1f} / {want:+.1f}{'' if ok else ' **✗**'}{'' if judged else ' (small)'}")
            lines.append(f"| {seed} | {plane.upper()} | {cells[0]} | {cells[1]} | {result.circular_deviation_um:.1f} |")
    return lines, holds


def main() -> None:
    started = time.perf_counter()
    RUNS.mkdir(parents=True, exist_ok=True)
    ideal = ideal_runs()
    ideal_holds = all(value <= 0.1 for row in ideal for value in row.values())
    twin = study_rows("precision-twin", {"testbed": ["twin"]}, TWIN_SEEDS)
    physics = study_rows("precision-physics", {"testbed": ["physics"]}, PHYSICS_SEEDS)
    twin_lines, twin_holds = agreement(twin)
    physics_lines, physics_holds = agreement(physics)
    lead_lines, lead_holds = lead_diagnostics()
    example = RUNS / "example"
    if not (example / "summary.json").exists():
        run_commissioning(CommissionSettings(physics=False, recording=False, seed=0), example)
    plot_ballbar(ballbar_traces(example)["calibrated"], DOCS / "ballbar-traces.png", "Ballbar, twin seed 0, calibrated")
    header = "| seed | status | XY bar / truth (µm) | YZ bar / truth (µm) | ZX bar / truth (µm) |"
    lines = [
        "# The virtual ballbar against the truth",
        "",
        "Generated by `docs/ballbar.py`. The bar (`testbed/lab/ballbar.py`): 0.1 µm noise and resolution, ±1 mm "
        "range, its centre ball placed where the machine puts the tool, off by N(0, 20 µm) per axis; circles of "
        "100 mm radius about the tool's home position, both directions, 360 points (72 on the physics); evaluated "
        "as ISO 230-4 does (`calib/checks/ballbar.py`, conventions §18). G is the larger of the two directions.",
        "",
        "## 1. An exact machine, exact sensing",
        "",
        f"Ideal twin, seeds 0–{IDEAL_SEEDS - 1}: largest calibrated G over the planes and seeds "
        f"{max(v for row in ideal for v in row.values()):.4f} µm (acceptance ≤ 0.1 µm: "
        f"{'holds' if ideal_holds else '**does not hold**'}).",
        "",
        "## 2. The bar against the truth (default sensing, `precision` profile)",
        "",
        "The truth's G is the same circle from the true tool points about the true centre ball, with no "
        "instrument error. Acceptance: |bar − truth| ≤ 10 % of the truth + 0.5 µm in every plane of every run: "
        f"twin {'holds' if twin_holds else '**does not hold**'}, physics "
        f"{'holds' if physics_holds else '**does not hold**'}.",
        "",
        "Twin:",
        "",
        header,
        "|---|---|---|---|---|",
        *twin_lines,
        "",
        "Physics (the default `hexcal commission`):",
        "",
        header,
        "|---|---|---|---|---|",
        *physics_lines,
        "",
        "![ballbar traces](ballbar-traces.png)",
        "",
        "## 3. A hidden in-plane error in the elliptic diagnostic",
        "",
        f"Per-leg lead errors N(0, {LEAD_SD_PPM:g} ppm), the machine commanded with its own true geometry (so "
        "the only error is the leads'). Bar: the trace's second harmonic; map: the linear map fitted to the true "
        "tool points against the commanded, in the plane (scale mismatch = ε_first − ε_second, squareness = the "
        f"shear). Acceptance: same sign and within 20 % where the map's value exceeds {JUDGED:g} "
        f"(smaller ones are the bar's noise): {'holds' if lead_holds else '**does not hold**'}.",
        "",
        "| seed | plane | scale mismatch, bar / map (ppm) | squareness, bar / map (µrad) | G (µm) |",
        "|---|---|---|---|---|",
        *lead_lines,
        "",
        f"_Regenerated in {time.perf_counter() - started:.0f} s (finished runs are read back, not rerun)._",
        "",
    ]
    (DOCS / "ballbar.md").write_text("\n".join(lines))
    print(f"wrote {DOCS / 'ballbar.md'}", file=sys.stderr)


if __name__ == "__main__":
    main()
