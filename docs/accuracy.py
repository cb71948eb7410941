"""Regenerate docs/accuracy.md: is the accuracy statement honest, and does a bad fit get refused?

Run from the repository root with the project installed::

    .venv/bin/python docs/accuracy.py            # about 20 minutes on 2 cores; resumable

Each case commissions seeds 0–19 (``plain_seeds``: the same true machines in every
case) with the ``precision`` profile unless it says otherwise, and compares, run by
run, the statement the identification makes over the working volume (predicted
``max_um``, 95th percentile of the largest 3-D tool-point error over the draws)
with the truth measured on the virtual machine itself (conventions §16, §17).
Runs go to ``runs/accuracy/`` (re-running resumes); tables and plots come here.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from calib import Geometry
from calib.acquisition.measurements import MeasurementWriter, read_measurements
from calib.design import cached_design
from calib.estimation.identification import identify
from calib.run.procedure import run_procedure
from testbed import HardwareOptions, KinematicTwin, draw_true_machine
from testbed.lab.study import read_rows, run_study
from testbed.lab.study_factors import Study
from testbed.profiles import Profile

DOCS = Path(__file__).resolve().parent
RUNS = Path("runs") / "accuracy"
SEEDS = 20
PHYSICS_SEEDS = 5
#: A profile of its own for the uneven heat: three legs growing 50 µm over the run's hour, on the ideal machine.
UNEVEN_THERMAL = DOCS / "profiles" / "uneven-thermal.toml"

#: Honest-statement cases: label → (factors, runs). The acceptance: at most one refused; of the others, true ≤
#: predicted in ≥ 17 of 20 and ≤ 1.5× in every one.
HONEST = {
    "C1, 3 × 60 (default)": ({"testbed": ["twin"]}, SEEDS),
    "C1, 5 × 120": ({"testbed": ["twin"], "planes": [5], "per_plane": [120]}, SEEDS),
    "C3, 3 × 20 (tolerance 1 mm)": ({"testbed": ["twin"], "constraint": ["C3"], "tolerance_um": [1000.0]}, SEEDS),
    "C3, 3 × 20 (tolerance 50 µm)": ({"testbed": ["twin"], "constraint": ["C3"]}, SEEDS),
}
#: Harmful sources: every run either refused as model-inadequate or true ≤ 1.5× predicted.
HARMFUL = {
    "lead ±200 ppm per leg (twin)": ({"testbed": ["twin"], "profile": ["ideal"], "lead.scale_sd_ppm": [200.0]}, SEEDS),
    "uneven heat, 50 µm on three legs (twin)": ({"testbed": ["twin"], "profile": [str(UNEVEN_THERMAL)]}, SEEDS),
    "joints at worn, e and ε ~ N(0, 50 µm) (twin)": (
        {
            "testbed": ["twin"],
            "profile": ["ideal"],
            "joints.axis_offset_sd_um": [50.0],
            "joints.eccentricity_sd_um": [50.0],
        },
        SEEDS,
    ),
    "paper-hardware (physics)": ({"testbed": ["physics"], "profile": ["paper-hardware"]}, PHYSICS_SEEDS),
    "precision (physics: the default commission)": ({"testbed": ["physics"]}, PHYSICS_SEEDS),
}


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in text).strip("-")[:60]


def _run(label: str, factors: dict[str, list[object]], runs: int) -> list[dict[str, object]]:
    folder = RUNS / _slug(label)
    print(f"{label} → {folder}", file=sys.stderr)
    study = Study(factors, runs=runs, plain_seeds=True)
    run_study(study, folder, progress=lambda line: print(f"  {line}", file=sys.stderr))
    return sorted(read_rows(folder), key=lambda row: row["run"])


def _ratios(rows) -> np.ndarray:
    return np.array(
        [r["true_max_um"] / r["predicted_max_um"] for r in rows if r.get("accepted") and r.get("true_max_um")]
    )


def honest_row(label: str, rows) -> tuple[str, bool]:
    refused = [r for r in rows if not r.get("accepted")]
    ratios = _ratios(rows)
    within, bounded = int(np.sum(ratios <= 1.0)), bool(ratios.size and ratios.max() <= 1.5)
    holds = len(refused) <= 1 and within >= len(ratios) - 3 and bounded
    statuses = ", ".join(sorted({str(r["status"]) for r in refused})) or "—"
    predicted = np.array([r["predicted_max_um"] for r in rows if r.get("accepted")])
    true = np.array([r["true_max_um"] for r in rows if r.get("accepted")])
    text = (
        f"| {label} | {len(rows)} | {len(refused)} ({statuses}) | "
        + (f"{np.median(predicted):.3g} | {np.median(true):.3g} | " if predicted.size else "— | — | ")
        + f"{within} of {ratios.size} | {ratios.max() if ratios.size else float('nan'):.2f} | "
        f"{'yes' if holds else '**no**'} |"
    )
    return text, holds


def harmful_row(label: str, rows) -> tuple[str, bool]:
    inadequate = [r for r in rows if r.get("status") == "model-inadequate"]
    other_refusals = [r for r in rows if not r.get("accepted") and r.get("status") != "model-inadequate"]
    accepted = [r for r in rows if r.get("accepted")]
    ratios = _ratios(rows)
    holds = all(
        r in inadequate or (r.get("accepted") and r["true_max_um"] <= 1.5 * r["predicted_max_um"]) for r in rows
    )
    text = (
        f"| {label} | {len(rows)} | {len(inadequate)} | {len(other_refusals)} | {len(accepted)} | "
        f"{ratios.max() if ratios.size else float('nan'):.2f} | "
        f"{np.median([r['chi2_over_dof'] for r in rows if r.get('chi2_over_dof') is not None]):.2f} | "
        f"{'yes' if holds else '**no**'} |"
    )
    return text, holds


def plot(results: dict[str, list[dict[str, object]]]) -> None:
    from calib.plots import _pyplot

    plt = _pyplot()
    figure, ax = plt.subplots(figsize=(6.5, 6))
    for label, rows in results.items():
        accepted = [r for r in rows if r.get("accepted") and r.get("true_max_um")]
        refused = [r for r in rows if not r.get("accepted") and r.get("true_max_um") and r.get("predicted_max_um")]
        line = ax.loglog(
            [r["predicted_max_um"] for r in accepted], [r["true_max_um"] for r in accepted], "o", alpha=0.7, label=label
        )
        if refused:
            ax.loglog(
                [r["predicted_max_um"] for r in refused],
                [r["true_max_um"] for r in refused],
                "x",
                color=line[0].get_color(),
                alpha=0.7,
            )
    limits = np.array(ax.get_xlim())
    ax.plot(limits, limits, "k--", linewidth=1, label="true = predicted")
    ax.plot(limits, 1.5 * limits, "k:", linewidth=1, label="true = 1.5 × predicted")
    ax.set_xlabel("predicted max_um (95 % statement over the working volume)")
    ax.set_ylabel("true max_um (the virtual machine)")
    ax.set_title("Accuracy statements against the truth (× refused)")
    ax.legend(fontsize=6)
    ax.grid(True, which="both", alpha=0.3)
    figure.tight_layout()
    figure.savefig(DOCS / "accuracy-predicted-vs-true.png", dpi=110)
    plt.close(figure)


def refusals() -> list[str]:
    """The manual-session and one-plane refusals, and the design flag, on the twin."""
    design = Geometry.load("pmc-design")
    truth = draw_true_machine(design, 0)
    lines = ["| data | status | message (start) |", "|---|---|---|"]
    with tempfile.TemporaryDirectory() as scratch:
        for planes, per_plane in ((3, 15), (1, 60)):
            plan = cached_design(design, "C1", planes, per_plane)
            path = Path(scratch) / f"{planes}x{per_plane}.csv"
            with MeasurementWriter(path, 1) as writer:
                run_procedure(KinematicTwin(truth, HardwareOptions(), rng=0), plan, writer)
            result = identify(design, read_measurements(path), source=f"C1 {planes} × {per_plane}")
            lines.append(f"| C1, {planes} plane(s) × {per_plane} | {result.status.label} | {result.message[:160]}… |")
    assessment = cached_design(design, "C1", 3, 15).assessment()
    lines += ["", "`hexcal design --planes 3 --per-plane 15` (45 configurations) says, before measuring:", ""]
    lines += [f"- {problem}" for problem in assessment.problems]
    return lines


def main() -> None:
    started = time.perf_counter()
    Profile.load(UNEVEN_THERMAL)  # a profile that cannot be read is an error now
    honest = {label: _run(label, factors, runs) for label, (factors, runs) in HONEST.items()}
    harmful = {label: _run(label, factors, runs) for label, (factors, runs) in HARMFUL.items()}
    plot({**honest, **harmful})
    honest_lines, honest_holds = zip(*(honest_row(label, rows) for label, rows in honest.items()), strict=True)
    harmful_lines, harmful_holds = zip(*(harmful_row(label, rows) for label, rows in harmful.items()), strict=True)
    lines = [
        "# Accuracy you can trust: the statement against the truth",
        "",
        "Generated by `docs/accuracy.py` (seeds 0–19 in every case, the same true machines; "
        f"{PHYSICS_SEEDS} seeds on the physics). Every run is a default commissioning (C1 on 3 planes × 60 unless "
        "said, the paper's sensing and approach, `precision` profile unless said), identified by generalised least "
        "squares under the error model of conventions §17 and held to its rules: enough equations per unknown, a "
        "χ² test and signature tests of model adequacy (p ≥ 0.001), the predicted accuracy over the working volume "
        "within the "
        "tolerance (50 µm unless said). The statement (*predicted*) is the 95th percentile over 400 draws from the "
        "identification's covariance (and each leg's declared lead at use) of the largest 3-D tool-point error over "
        "the working volume (±150 × ±150 × ±100 mm about home, level and tilted ±0.1 rad); the *true* figure is "
        "the same statistic measured on the virtual machine itself, every imperfection at work (conventions §16).",
        "",
        "## Is the statement honest?",
        "",
        "Acceptance: at most one run refused; of the others, true ≤ predicted in at least 17 of 20 and ≤ 1.5× in "
        "every one.",
        "",
        "| case | runs | refused (status) | predicted, median (µm) | true, median (µm) | true ≤ predicted | "
        "largest true ÷ predicted | holds |",
        "|---|---|---|---|---|---|---|---|",
        *honest_lines,
        "",
        "C3 does not identify the tool point (a preset tool, its true position used) and determines the machine "
        "much less well over a tilted volume: its honest statement (the predicted median of the 1 mm row) is "
        "several times the default 50 µm tolerance, so at that tolerance every C3 run is refused as "
        "over-tolerance — rightly: its true errors (same row) reach the tolerance too. Its statement's honesty is "
        "tested with the tolerance relaxed to 1 mm.",
        "",
        "## Harmful sources: refused, or still honest?",
        "",
        "Acceptance: every run is refused as model-inadequate or has true ≤ 1.5× predicted. A run is "
        "model-inadequate when χ² is improbable or when a signature test fires: its residual follows the legs' "
        "extensions (lead) or machine time (drift) beyond what is declared (conventions §17).",
        "",
        "| source | runs | model-inadequate | other refusals | accepted | largest true ÷ predicted (accepted) | "
        "χ²/ν, median | holds |",
        "|---|---|---|---|---|---|---|---|",
        *harmful_lines,
        "",
        "![predicted against true](accuracy-predicted-vs-true.png)",
        "",
        "## Data that cannot support a calibration",
        "",
        *refusals(),
        "",
        "## What it says",
        "",
        f"- Honest-statement cases that hold: {sum(honest_holds)} of {len(honest_holds)}; harmful-source cases "
        f"that hold: {sum(harmful_holds)} of {len(harmful_holds)}. Where a case does not hold, the table says by "
        "how much: that is the size of a claim hexcal would make wrongly, and what the error model lacks.",
        "- The physics' `precision` machine (the default `hexcal commission`) sags under its payload: the "
        "deflection is smooth in the pose, the kinematic fit absorbs it, and neither the χ² test nor any "
        "plate-based residual sees it (`docs/error-sources.md`). Its row is the honest measure of that blind spot.",
        "",
        f"_Runs: {sum(len(rows) for rows in {**honest, **harmful}.values())}, "
        f"{sum(float(r.get('wall_s') or 0.0) for rows in {**honest, **harmful}.values() for r in rows) / 60:.0f} "
        f"worker-minutes in all; this regeneration took {time.perf_counter() - started:.0f} s (finished runs are "
        "read back, not rerun)._",
    ]
    (DOCS / "accuracy.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {DOCS / 'accuracy.md'}", file=sys.stderr)


if __name__ == "__main__":
    if "--clean" in sys.argv:
        shutil.rmtree(RUNS, ignore_errors=True)
    main()
