"""Regenerate docs/error-sources.md: what each imperfection does to a plate calibration.

Run from the repository root with the project installed::

    .venv/bin/python docs/error_sources.py            # about 15 minutes on 2 cores; resumable

Every source of the ``precision`` profile alone (its table of that profile on the
``ideal`` machine), then the embedded profiles whole, each commissioned with the
default design and sensing (C1, 3 planes × 60; 1 µm indicators, 5 µm table) on the
kinematic twin (20 runs) and on the physics testbed (4 runs), the same true
machines (seeds) in every case. A run's true accuracy is measured on the virtual
machine itself, commanded with the calibrated model over the working volume
(conventions §16). Then the leg stiffness alone on the physics, and the paper's
C1-against-C3 check on the ``ideal`` and ``paper-hardware`` profiles. Runs go to
``runs/error-sources/`` (re-running resumes), figures and tables come here.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from testbed.lab.study import read_rows, run_study
from testbed.lab.study_factors import Study
from testbed.profiles import Profile

DOCS = Path(__file__).resolve().parent
RUNS = Path("runs") / "error-sources"
SEED = 2026
TWIN_RUNS, PHYSICS_RUNS = 20, 4
#: Each single source: the ``precision`` profile's tables it is made of.
SOURCES = {
    "lead": ("lead",),
    "thermal": ("thermal", "timing"),  # heat needs time: the precision timing comes with it
    "joints": ("joints",),
    "backlash": ("backlash",),
    "compliance": ("compliance",),
}
PROFILES = ("precision", "paper-hardware", "worn")
STIFFNESS = (50.0, 100.0, 200.0, 400.0)  # N/µm, the compliance source with only the stiffness changed


def source_overrides(name: str) -> dict[str, object]:
    """The precision profile's values of one source, as profile overrides of the ideal machine."""
    tables = Profile.load("precision").tables
    return {f"{table}.{key}": value for table in SOURCES[name] for key, value in tables.get(table, {}).items()}


def cases() -> list[tuple[str, str, dict[str, object], tuple[str, ...]]]:
    """(label, profile, overrides, testbeds) of every case; the twin has no masses, so compliance is physics only."""
    both = ("twin", "physics")
    found = [("sensing only (ideal)", "ideal", {}, both)]
    for name in SOURCES:
        found.append((name, "ideal", source_overrides(name), ("physics",) if name == "compliance" else both))
    found += [(f"profile {name}", name, {}, both) for name in PROFILES]
    return found


def _study(profile: str, overrides: dict[str, object], testbed: str, runs: int, constraint: str = "C1") -> Study:
    factors: dict[str, list[object]] = {"profile": [profile], "testbed": [testbed], "constraint": [constraint]}
    factors.update({key: [value] for key, value in overrides.items()})
    return Study(factors, runs=runs, seed=SEED)


def _run(name: str, study: Study) -> list[dict[str, object]]:
    folder = RUNS / name
    print(f"{name} → {folder}", file=sys.stderr)
    run_study(study, folder, progress=lambda line: print(f"  {line}", file=sys.stderr))
    return sorted(read_rows(folder), key=lambda row: row["run"])


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in text).strip("-")


def _values(rows, key):
    return np.array([r[key] for r in rows if r.get("converged") and r.get(key) is not None], dtype=float)


def _cell(values: np.ndarray) -> str:
    return "—" if values.size == 0 else f"{np.median(values):.3g} / {np.percentile(values, 95):.3g}"


def _row(label: str, testbed: str, rows: list[dict[str, object]]) -> str:
    converged = [r for r in rows if r.get("converged")]
    ratio = _values(rows, "residual_over_budget")
    true, predicted = _values(rows, "tool_error_um"), _values(rows, "displacement_predicted_um")
    over = true / predicted if true.size == predicted.size and true.size else np.array([])
    return (
        f"| {label} | {testbed} | {len(rows)} | {len(rows) - len(converged)} | "
        f"{_cell(ratio)} | {int(np.sum(ratio > 1.0))} | {_cell(predicted)} | "
        + " | ".join(_cell(_values(rows, f"tool_error_{axis}_um")) for axis in "xyz")
        + f" | {_cell(true)} | {_cell(over)} | {_cell(_values(rows, 'validation_calibrated_pv_um'))} |"
    )


HEADER = [
    "| case | testbed | runs | refused | residual ÷ budget | flagged | reported (µm) | true X (µm) | true Y (µm) | "
    "true Z (µm) | true 3-D (µm) | true ÷ reported | validation P-V (µm) |",
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
]


def plots(results: dict[tuple[str, str], list[dict[str, object]]]) -> None:
    from calib.plots import _pyplot

    plt = _pyplot()
    labels = sorted({label for label, _ in results}, key=[c[0] for c in cases()].index)
    figure, ax = plt.subplots(figsize=(9, 0.55 * len(labels) + 1.5))
    for offset, testbed, colour in ((-0.18, "twin", "tab:blue"), (0.18, "physics", "tab:orange")):
        data, where = [], []
        for k, label in enumerate(labels):
            values = _values(results.get((label, testbed), []), "tool_error_um")
            if values.size:
                data.append(values)
                where.append(k + offset)
        parts = ax.boxplot(data, positions=where, orientation="horizontal", widths=0.3, patch_artist=True)
        for box in parts["boxes"]:
            box.set_facecolor(colour)
            box.set_alpha(0.6)
        ax.plot([], [], "s", color=colour, label=testbed)
    for k, label in enumerate(labels):
        reported = np.concatenate([_values(results.get((label, t), []), "displacement_predicted_um") for t in TESTBEDS])
        if reported.size:
            ax.plot(np.median(reported), k, "k|", markersize=18)
    ax.plot([], [], "k|", markersize=12, label="reported (predicted 1σ, median)")
    ax.set_yticks(range(len(labels)), labels)
    ax.set_xscale("log")
    ax.set_xlabel("true tool-point error over the working volume after calibration, largest (µm)")
    ax.grid(True, axis="x", which="both", alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(f"Each source alone and the profiles ({TWIN_RUNS} twin / {PHYSICS_RUNS} physics runs each)")
    figure.tight_layout()
    figure.savefig(DOCS / "error-sources-true-accuracy.png", dpi=110)
    plt.close(figure)

    figure, ax = plt.subplots(figsize=(5.5, 5))
    for (label, testbed), rows in results.items():
        true, predicted = _values(rows, "tool_error_um"), _values(rows, "displacement_predicted_um")
        if true.size and true.size == predicted.size:
            ax.loglog(predicted, true, "o" if testbed == "twin" else "^", alpha=0.6, label=f"{label} ({testbed})")
    limits = np.array(ax.get_xlim())
    ax.plot(limits, limits, "k--", linewidth=1, label="true = reported")
    ax.plot(limits, 3 * limits, "k:", linewidth=1, label="true = 3 × reported")
    ax.set_xlabel("reported accuracy: predicted 1σ displacement error (µm)")
    ax.set_ylabel("true error over the volume, largest (µm)")
    ax.legend(fontsize=5, ncol=2)
    ax.grid(True, which="both", alpha=0.3)
    figure.tight_layout()
    figure.savefig(DOCS / "error-sources-reported-vs-true.png", dpi=110)
    plt.close(figure)


TESTBEDS = ("twin", "physics")


def _median(rows, key) -> float:
    values = _values(rows, key)
    return float(np.median(values)) if values.size else float("nan")


def _noticed(rows) -> int:
    """Runs the identification's own checks caught: refused, or a residual beyond its budget."""
    return sum(1 for r in rows if not r.get("converged") or (r.get("residual_over_budget") or 0.0) > 1.0)


def findings(results, stiffness) -> list[str]:
    """The study's conclusions, each computed from its rows."""
    floor = results["sensing only (ideal)", "twin"]
    floor_true = _median(floor, "tool_error_um")
    singles = {name: results[name, "physics"] for name in SOURCES}
    ranked = sorted(singles, key=lambda name: -_median(singles[name], "tool_error_um"))
    above = [name for name in ranked if _median(singles[name], "tool_error_um") > 2 * floor_true]
    lines = [
        f"- **The sensing alone** (the `ideal` machine, 1 µm indicators on a 5 µm table) leaves "
        f"{floor_true:.3g} µm of true error over the volume (median, twin) against "
        f"{_median(floor, 'displacement_predicted_um'):.3g} µm reported: the model's own floor.",
        "- **The sources one at a time** (physics, median true error): "
        + ", ".join(f"{name} {_median(singles[name], 'tool_error_um'):.3g} µm" for name in ranked)
        + f". Above twice the sensing's floor: {', '.join(above) or 'none'}.",
    ]
    soft, stiff = stiffness[min(stiffness)], stiffness[max(stiffness)]
    lines.append(
        f"- **Compliance against stiffness**: {_median(soft, 'tool_error_um'):.3g} µm at {min(stiffness):g} N/µm, "
        f"{_median(stiff, 'tool_error_um'):.3g} µm at {max(stiffness):g} N/µm (median true error), while every run "
        f"reports ≈ {_median(soft, 'displacement_predicted_um'):.3g} µm: the fit absorbs the sag into the geometry, "
        "and the poses no plate configuration measures (tilted, away from the planes) pay for it."
    )
    missed, caught = [], []
    for (label, testbed), rows in results.items():
        share = _noticed(rows) / len(rows)
        optimistic = _median(rows, "tool_error_um") > 2.0 * _median(rows, "displacement_predicted_um")
        if optimistic and share < 0.5:
            missed.append(f"{label} ({testbed}, {_noticed(rows)} of {len(rows)} noticed)")
        elif share >= 0.5:
            caught.append(f"{label} ({testbed}, {_noticed(rows)} of {len(rows)})")
    lines.append(
        "- **Do the checks notice?** The identification refuses a fit or flags a residual beyond its budget in "
        + ("most runs of: " + "; ".join(caught) if caught else "no case's majority of runs")
        + ". It does **not** notice, while the true error is more than twice the reported one, in: "
        + ("; ".join(missed) if missed else "no case")
        + ". A residual within budget is no evidence of accuracy over the volume."
    )
    pv = max(_median(rows, "validation_calibrated_pv_um") for rows in results.values())
    worst = max(_median(rows, "tool_error_um") for rows in results.values())
    lines.append(
        f"- **The paper's validation** (a 200 mm line on the plate) stays at ≤ {pv:.3g} µm P-V (median) in every "
        f"case while the true error over the volume reaches {worst:.3g} µm: a check on the plate sees what the "
        "plate measured, not the volume."
    )
    labels = dict.fromkeys(label for label, _ in results if not label.startswith("profile"))
    pairs = [
        (label, _median(results[label, "twin"], "tool_error_um"), _median(results[label, "physics"], "tool_error_um"))
        for label in labels
        if (label, "twin") in results and (label, "physics") in results
    ]
    lines.append(
        "- **Twin against physics**, where the physics has nothing the twin lacks (median true error, twin / "
        "physics): "
        + ", ".join(f"{label} {t:.3g} / {ph:.3g}" for label, t, ph in pairs)
        + f" µm — the same within the spread of {PHYSICS_RUNS} runs; in the profiles the physics adds the "
        "compliance the twin cannot have."
    )
    return lines


def c1_against_c3(c1: list[dict[str, object]], c3: list[dict[str, object]]) -> np.ndarray:
    """Per seed, the largest |q_off(C1) − q_off(C3)|, µm: the paper's Fig. 9b comparison."""
    differences = []
    for a, b in zip(c1, c3, strict=True):
        if a.get("converged") and b.get("converged"):
            ea, eb = a["parameter_errors_um"], b["parameter_errors_um"]
            differences.append(max(abs(ea[f"q_off{i}"] - eb[f"q_off{i}"]) for i in range(1, 7)))
    return np.array(differences)


def paper_paragraph(results, agreement: dict[str, np.ndarray]) -> list[str]:
    """What the catalogue can and cannot explain of the paper's prototype (numbers from the rows)."""
    paper = results["profile paper-hardware", "physics"]
    pv_all = max(_median(rows, "validation_calibrated_pv_um") for rows in results.values())
    pv = _median(paper, "validation_calibrated_pv_um")
    compared = "; ".join(f"{label} {_cell(values)} µm ({len(values)} seeds)" for label, values in agreement.items())
    text = (
        "The paper reports, on its prototype, that C1 and C3 data drive every parameter to the same value within "
        "20 µm (its Fig. 9b shows q_off,1) and a 200 mm validation line whose height error falls from 2.5 mm to "
        "0.12 mm (within 20 µm after the first stretch), the rest put down to backlash, noise and deformation. "
        "On the `paper-hardware` profile (P5 screws, an unconditioned laboratory, ±30 µm joints, 10 µm backlash, "
        f"50 N/µm legs under 110 kg) the physics gives a validation P-V of {pv:.3g} µm (median) and "
        f"{_median(paper, 'tool_error_um'):.3g} µm of true error over the volume. C1 against C3, the largest "
        f"|Δq_off| per seed (median / 95th percentile): {compared}. "
    )
    if pv_all < 60.0:
        text += (
            "So plausible sources, alone or together, explain the 20 µm after the first stretch and tens of µm "
            "over the volume, but none of them comes near a 120 µm height error on a 200 mm line (the largest "
            f"median P-V of any case here is {pv_all:.3g} µm, `worn` included). That needs what the catalogue "
            "does not hold at these sizes: a table or fixture moving under the indicator, a deformation an order "
            "of magnitude beyond a 50 N/µm strut's, or a reference with errors of its own."
        )
    else:
        text += (
            f"Plausible sources reach the size of the paper's validation error (the largest median P-V here is "
            f"{pv_all:.3g} µm)."
        )
    sigma = np.median(
        [r["standard_errors_um"][f"q_off{i}"] for r in results["sensing only (ideal)", "twin"] for i in range(1, 7)]
    )
    tight = [label for label, values in agreement.items() if values.size and np.median(values) <= 20.0]
    text += (
        " A C1–C3 agreement within 20 µm is what "
        + (", ".join(tight) if tight else "none of these cases, not even the sensing alone,")
        + f" gives: with the paper's design and sensing each operator determines q_off to σ ≈ {sigma:.3g} µm "
        "(median predicted standard error, C1), so two independent solutions part by about √2 times that before "
        "any systematic error adds its share. On this machine and design a 20 µm agreement is not evidence of "
        "20 µm parameters; the paper's Fig. 9b (q_off,1 alone) may be one parameter that happened to agree."
    )
    return [text]


def main() -> None:
    started = time.perf_counter()
    results: dict[tuple[str, str], list[dict[str, object]]] = {}
    for label, profile, overrides, testbeds in cases():
        for testbed in testbeds:
            runs = TWIN_RUNS if testbed == "twin" else PHYSICS_RUNS
            results[label, testbed] = _run(f"{_slug(label)}-{testbed}", _study(profile, overrides, testbed, runs))
    stiffness = {}
    for k in STIFFNESS:
        overrides = {**source_overrides("compliance"), "compliance.leg_stiffness_n_per_um": k}
        stiffness[k] = _run(f"stiffness-{k:g}", _study("ideal", overrides, "physics", PHYSICS_RUNS))
    agreement, c3_runs, compute = {}, 0, 0.0
    for label, profile, testbed in (
        ("sensing only (twin)", "ideal", "twin"),
        ("paper-hardware (twin)", "paper-hardware", "twin"),
        ("paper-hardware (physics)", "paper-hardware", "physics"),
    ):
        runs = TWIN_RUNS if testbed == "twin" else PHYSICS_RUNS
        c3 = _run(f"{profile}-C3-{testbed}", _study(profile, {}, testbed, runs, constraint="C3"))
        c1 = results["sensing only (ideal)" if profile == "ideal" else f"profile {profile}", testbed]
        agreement[label] = c1_against_c3(c1, c3)
        c3_runs += len(c3)
        compute += sum(r.get("wall_s", 0.0) for r in c3)
    compute += sum(r.get("wall_s", 0.0) for rows in (*results.values(), *stiffness.values()) for r in rows)
    plots(results)
    lines = [
        "# Error sources: what a plate calibration makes of a real machine",
        "",
        "Generated by `docs/error_sources.py` (seed "
        f"{SEED}; {TWIN_RUNS} twin and {PHYSICS_RUNS} physics runs per case, the same true machines in every "
        "case). Each run draws its true geometry (±5 mm on q_off, ±3 mm elsewhere), its table and its noise, "
        "commissions it with the default design and sensing (C1, 3 planes × 60 configurations, 1 µm indicators, "
        "5 µm table, the paper's approach) and identifies the model. Its **true accuracy** is then measured on "
        "the virtual machine itself, every imperfection at work: commanded with the calibrated model over the "
        "working volume — a 3 × 3 × 3 grid of ±150 mm in X and Y and ±100 mm in Z about home, level and tilted "
        "±0.1 rad about X and Y, relative to home, each target approached with the legs extending (conventions "
        "§16). The **reported** accuracy is what the run prints: the predicted 1σ displacement error of the "
        "calibrated model. Cells: median / 95th percentile over the runs; *flagged*: runs whose residual "
        "exceeded the error budget (the identification's own check); *refused*: runs the identification did "
        "not accept.",
        "",
        "## The sources, their physics and their defaults",
        "",
        "Values are the `precision` profile's (conventions §15 gives every key, its unit and its source).",
        "",
        "| source | physics | precision's values | provenance |",
        "|---|---|---|---|",
        "| lead | the nut travels m·(1 + s·10⁻⁶) + A·[sin(2πm/p + φ) − sin φ] for the motor's m | s ~ N(0, 10 ppm), "
        "A = 1 µm, p = 10 mm | ISO 3408-3 class P1: 6 µm / 300 mm at 2σ, 4 µm within a turn |",
        "| thermal | each leg grows by α·L·ΔT with the shop's drift, and by a first-order lag of its screw's heating "
        "with speed; machine time runs with moves, dwells and operator steps | 0.2 K/h, α = 11.5 ppm/K, 0.2 µm per "
        "mm/s, τ = 30 min; dwell 2 s, table 10 min, mount 2 min | a controlled shop; makers' thermal data of "
        "ball screws |",
        "| joints | universal joints whose axes miss by e (actuator length \\|B − P − e·d̂\\|), ball joints ε "
        "beside the leg's axis (√(q² − ε²)); in the physics two hinges and a ball of that geometry | e, ε ~ N(0, "
        "10 µm) | machining tolerances of ±10 µm |",
        "| backlash | a play operator between nut and leg | 5 µm | the default sensing's (the paper's) |",
        "| compliance | the payload's weight (platform 100 kg, spindle 40 kg) carried by servos with integral "
        "action, each leg a spring of k in series; physics only | k = 100 N/µm | screw EA/L, a preloaded nut, "
        "bearings and two joints in series (conventions §15) |",
        "",
        "## True accuracy after calibration, source by source",
        "",
        *HEADER,
        *[_row(label, testbed, rows) for (label, testbed), rows in results.items()],
        "",
        "![true accuracy](error-sources-true-accuracy.png)",
        "",
        "![reported against true](error-sources-reported-vs-true.png)",
        "",
        "## Leg stiffness alone (physics, the compliance source's payload)",
        "",
        "| k (N/µm) | runs | residual ÷ budget | flagged | reported (µm) | true 3-D (µm) | true Z (µm) |",
        "|---|---|---|---|---|---|---|",
        *[
            f"| {k:g} | {len(rows)} | {_cell(_values(rows, 'residual_over_budget'))} | "
            f"{int(np.sum(_values(rows, 'residual_over_budget') > 1.0))} | "
            f"{_cell(_values(rows, 'displacement_predicted_um'))} | {_cell(_values(rows, 'tool_error_um'))} | "
            f"{_cell(_values(rows, 'tool_error_z_um'))} |"
            for k, rows in stiffness.items()
        ],
        "",
        "## What this says",
        "",
        *findings(results, stiffness),
        "",
        "## The paper's hardware result",
        "",
        *paper_paragraph(results, agreement),
        "",
        f"_{sum(len(r) for r in results.values()) + sum(len(r) for r in stiffness.values()) + c3_runs} runs, "
        f"{compute / 60:.0f} CPU-minutes of runs; this page written in {time.perf_counter() - started:.0f} s._",
    ]
    (DOCS / "error-sources.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {DOCS / 'error-sources.md'}", file=sys.stderr)


if __name__ == "__main__":
    main()
