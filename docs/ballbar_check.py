"""Regenerate docs/ballbar_check.md: does the ballbar check a user can run see a wrong calibration?

Run from the repository root with the project installed::

    .venv/bin/python docs/ballbar_check.py --workers 1     # 25 minutes on one core, about half with 2; resumable
    .venv/bin/python docs/ballbar_check.py --faults lead4x --seeds 200   # one run, printed; the page not written

Seeds 200–209 (fixed here; the suite uses none of them) × three faults, each run accepted whatever its
verdict so that a calibrated machine exists. "A lead declared 4× too small" is read both ways:

- **screws declared 4× better (twin)**: the screws declared 5 ppm and 1 µm per revolution, built to the
  ``precision`` profile's class (20 ppm, 4 µm);
- **screws built 4× worse (twin)**: the screws built 4× worse than the ``precision`` profile's class (the lead
  scale's σ 40 ppm for 10, a periodic amplitude of 4 µm for 1: 80 ppm and 16 µm per revolution at 2σ), declared
  as its class (20 ppm, 4 µm) as every virtual run declares its profile — so the declaration is 4× too small;
- **deflection left out (physics)**: the legs declared rigid under the payload they carry.

Each run commissions the virtual machine (``hexcal commission``'s run, no report), plans the default
circles from its ``calibrated.toml`` and ``identification.json`` alone, by the library call ``hexcal validate
--plan-ballbar`` makes (:func:`calib.checks.ballbar_plan.plan_ballbar` of
:meth:`~calib.checks.ballbar_plan.Statement.of`; the file holds the fit's ``MeasurementBias``, so the
statement drawn again from it is the recorded one — checked for every run), runs them on the run's own virtual
machine — rebuilt from its ``truth.toml``, ``profile.toml`` and seed
(:func:`testbed.lab.commission.virtual_machine`), commanded by the calibrated model through the controller's
play compensation — with the virtual bar, saves the traces and reads them back into the verdict
(:func:`calib.checks.ballbar_plan.check_traces`): the calibrated model, its covariance and the traces, never
the truth. The truth enters only this page's columns (``accuracy.true``).

Runs go to ``runs/ballbar-check/<fault>-<seed>/`` (``lead4x-…``, ``sag-…``; a run whose ``ballbar-check.json``
exists is read, not run again; a folder whose ``identification.json`` lacks the ``bias`` key is made again); the
table and plot come here — only when every run of the study was asked for (``--faults`` or ``--seeds`` print
their runs alone).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import shutil
import sys
import time
from pathlib import Path

DOCS = Path(__file__).resolve().parent
RUNS = Path("runs") / "ballbar-check"
RESULT = "ballbar-check.json"
SEEDS = tuple(range(200, 210))
#: Fault → (short key, the commission settings beyond the seed). The second screws' fault builds the twin's screws
#: 4× worse than the ``precision`` profile's class — its keys that set the class (``lead.scale_sd_ppm`` 10,
#: ``lead.periodic_um`` 1; ``scale_ppm`` and ``periodic_sd_um`` it leaves 0) each × 4 — and declares the class
#: (:func:`settings_of`).
FAULTS = {
    "screws declared 4× better (twin)": ("lead", {"physics": False, "lead_ppm": 5.0, "lead_periodic": 1e-3}),
    "screws built 4× worse (twin)": (
        "lead4x",
        {"physics": False, "profile_overrides": {"lead.scale_sd_ppm": 40.0, "lead.periodic_um": 4.0}},
    ),
    "deflection left out (physics)": ("sag", {"physics": True, "declare_payload": False}),
}
#: The plan's folder in a run folder (as ``hexcal validate --plan-ballbar --out`` writes it) and its traces.
PLAN = "ballbar-check"
#: The recorded statement and the one drawn again from the files agree to this (relative; same draws).
AGREE = 1e-6
#: The acceptance: fail ≥ 80 % of the runs above this many times their statement, pass ≥ 90 % of those within it.
ABOVE = 1.5


def settings_of(fault: str, seed: int):
    """The run's commission settings. A fault that overrides the profile builds the machine so; the run declares
    the profile's class (:meth:`~testbed.lab.commission.CommissionSettings.declaration`)."""
    from testbed.lab.commission import CommissionSettings

    return CommissionSettings(seed=seed, recording=False, accept=True, **FAULTS[fault][1])


def commissioned(fault: str, seed: int, folder: Path):
    """The run's settings: the run is made unless its folder holds it already (its ``summary.json``, and an
    ``identification.json`` that records the fit's ``bias``; a folder without them is made again from the start)."""
    from calib.run.record import IDENTIFICATION_FILE
    from testbed.lab.commission import run_commissioning

    settings = settings_of(fault, seed)
    identification = folder / IDENTIFICATION_FILE
    made = (folder / "summary.json").is_file() and identification.is_file()
    if not (made and "heat" in (json.loads(identification.read_text(encoding="utf-8")).get("bias") or {})):
        if folder.exists():
            shutil.rmtree(folder)
        run_commissioning(settings, folder, report=False)
    return settings


def check_run(fault: str, seed: int) -> dict[str, object]:
    """One run, its plan, its circles on its machine and their verdict (cached in its folder)."""
    from calib import Geometry
    from calib.checks.ballbar import evaluate_trace, read_trace
    from calib.checks.ballbar_plan import Statement, check_traces, plan_ballbar, write_plan
    from calib.files import json_text, write_text_atomic
    from calib.run.layout import PROFILE_FILE, TRUTH_FILE
    from calib.run.record import load_identification
    from testbed.lab.ballbar import PHYSICS_POINTS, VirtualBallbar, run_plan
    from testbed.lab.commission import virtual_machine
    from testbed.lab.evaluation import commanding_model
    from testbed.profiles import Profile

    folder = RUNS / f"{FAULTS[fault][0]}-{seed}"
    if (folder / RESULT).is_file():  # the fault as this script names it (its folder is its key)
        return json.loads((folder / RESULT).read_text(encoding="utf-8")) | {"fault": fault}
    started = time.perf_counter()
    settings = commissioned(fault, seed, folder)
    accuracy = json.loads((folder / "summary.json").read_text(encoding="utf-8"))["accuracy"]
    model = Geometry.load(folder / "calibrated.toml")
    from_file = load_identification(folder)
    truth = Geometry.load(folder / TRUTH_FILE)
    imperfections = Profile.load(folder / PROFILE_FILE).resolve(settings.seed)
    commanding = commanding_model(truth, from_file)
    points = PHYSICS_POINTS if settings.physics else 360
    record: dict[str, object] = {
        "fault": fault,
        "seed": seed,
        "status": from_file.status.label,
        "predicted_um": accuracy["predicted"]["max_um"],
        "true_um": accuracy["true"]["max_um"],
    }
    plan = plan_ballbar(Statement.of(from_file, model))  # as hexcal validate --plan-ballbar, its defaults
    where = folder / PLAN
    if where.exists():
        shutil.rmtree(where)
    write_plan(plan, model, where)
    with virtual_machine(settings, Geometry.load(settings.machine), None, truth, imperfections) as machine:
        screws = model.screw_table  # the calibrated machine's, as the controller's tables apply it
        runs = run_plan(plan, machine, truth, commanding, VirtualBallbar(), rng=seed, points=points, screws=screws)
    paths = [circle.trace.save(where / f"trace-{name}.csv") for name, circle in runs.items()]
    verdict = check_traces(plan, {str(path): read_trace(path) for path in paths})  # as a real bar's files
    truths = {name: evaluate_trace(circle.truth) for name, circle in runs.items()}
    record.update(
        statement_um=plan.statement_max_um,
        recomputed_um=plan.recomputed_max_um,
        notes=list(plan.notes),
        joint_factor=plan.joint_factor,
        verdict=verdict.to_dict(),
        true_g_um={name: None if t is None else t.circular_deviation_um for name, t in truths.items()},
        true_radius_um={name: None if t is None else t.radius_error_um for name, t in truths.items()},
    )
    record["wall_s"] = time.perf_counter() - started
    write_text_atomic(folder / RESULT, json_text(record))
    return record


def _ratio(row: dict[str, object]) -> float:
    return row["true_um"] / row["predicted_um"]


def _agrees(row: dict[str, object]) -> bool:
    """Whether the statement drawn again from the run's files is the recorded one."""
    recorded, again = row["statement_um"], row["recomputed_um"]
    return recorded is not None and again is not None and math.isclose(again, recorded, rel_tol=AGREE)


def _shares(rows: list[dict[str, object]]) -> tuple[str, str, int]:
    """The fail share of the runs above 1.5× and the pass share of those within their statement, and how many
    runs are above."""
    above = [r for r in rows if _ratio(r) > ABOVE]
    within = [r for r in rows if _ratio(r) <= 1.0]
    failed = sum(r["verdict"]["status"] == "failed" for r in above)
    passed = sum(r["verdict"]["status"] == "passed" for r in within)

    def share(count: int, total: int) -> str:
        return f"{count} of {total}" + (f" ({100 * count / total:.0f} %)" if total else "")

    return share(failed, len(above)), share(passed, len(within)), len(above)


def _worst(row: dict[str, object]) -> float | None:
    """The worst circle's measured ÷ band (inf: a bar over its range, which JSON keeps as null)."""
    verdict = row["verdict"]
    if verdict["worst_ratio"] is None:
        return float("inf") if verdict["circles"] else None
    return float(verdict["worst_ratio"])


def plot(rows: list[dict[str, object]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    figure, axes = plt.subplots(figsize=(7.0, 4.8))
    for fault, marker in zip(FAULTS, ("o", "^", "s"), strict=True):
        mine = [r for r in rows if r["fault"] == fault]
        x = [_ratio(r) for r in mine]
        y = [min(_worst(r) or 10.0, 10.0) for r in mine]  # over range: drawn at 10
        axes.scatter(x, y, marker=marker, label=fault, alpha=0.8)
    axes.axhline(1.0, color="k", lw=0.8)
    axes.axvline(1.0, color="g", lw=0.8, ls="--")
    axes.axvline(ABOVE, color="r", lw=0.8, ls="--")
    axes.set_xlabel("true ÷ predicted (accuracy over the working volume)")
    axes.set_ylabel("worst circle: measured ÷ band")
    axes.set_yscale("log")
    axes.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    axes.yaxis.set_minor_formatter(matplotlib.ticker.ScalarFormatter())
    axes.set_title("The ballbar check against the truth, seeds 200–209")
    axes.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def page(rows: list[dict[str, object]], wall: float) -> str:
    lines = [
        "# The ballbar check: does it see a wrong calibration?",
        "",
        "Regenerated by `docs/ballbar_check.py` (its docstring says how each run is made). Seeds 200–209 × three "
        "faults: a lead declared 4× too small, read both ways on the twin — the screws declared 4× better than "
        "built (5 ppm and 1 µm per revolution for the `precision` profile's class, 20 ppm and 4 µm), and the "
        "screws built 4× worse than the class they are declared as (the lead scale's σ 40 ppm and a periodic "
        "amplitude of 4 µm for the profile's 10 ppm and 1 µm) — and the payload's deflection left out of the "
        "model (physics). Each run "
        "is accepted whatever its verdict; the default plan's 6 circles (`hexcal validate --plan-ballbar`) run on "
        "its own virtual machine with the virtual bar, and `check_traces` gives the verdict from the calibrated "
        "model, its covariance and the traces alone. *Predicted* and *true* are the run's `accuracy.predicted` "
        "and `accuracy.true` (µm). *Worst* is the largest circle's measured ÷ band (G or radius error; ∞: over "
        "the bar's range). The plan is drawn from the run's `calibrated.toml` and `identification.json` alone, "
        "which hold the fit's shifts (`MeasurementBias`): the statement drawn again from them is the recorded one.",
        "",
        "| fault | seed | status | predicted | true | true ÷ predicted | verdict | worst |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def worst(row: dict[str, object]) -> str:
        value = _worst(row)
        return "—" if value is None else ("∞" if value == float("inf") else f"{value:.2f}")

    for r in rows:
        lines.append(
            f"| {r['fault']} | {r['seed']} | {r['status']} | {r['predicted_um']:.1f} | {r['true_um']:.1f} | "
            f"{_ratio(r):.2f} | {r['verdict']['status']} | {worst(r)} |"
        )
    lines += [
        "",
        f"Summary (acceptance: fail ≥ 80 % of the runs above {ABOVE}× their statement, of which at least 8; pass "
        "≥ 90 % of the runs whose true ≤ predicted):",
        "",
        "| fault | runs | above 1.5× | failed of those | true ≤ predicted: passed |",
        "|---|---|---|---|---|",
    ]
    for fault in [*FAULTS, None]:
        mine = [r for r in rows if fault is None or r["fault"] == fault]
        failed, passed, above = _shares(mine)
        lines.append(f"| {fault or 'all faults'} | {len(mine)} | {above} | {failed} | {passed} |")
    over = [r for r in rows if _ratio(r) > 1.0]
    within = [r for r in rows if _ratio(r) <= 1.0]
    kept = sum(r["verdict"]["status"] == "passed" for r in within)
    caught = sum(r["verdict"]["status"] == "failed" for r in over)
    above = sum(_ratio(r) > ABOVE for r in rows)
    twin = [r for r in rows if "(twin)" in r["fault"]]
    refused = sum(r["status"] == "model-inadequate" for r in twin)
    agree = sum(_agrees(r) for r in rows)
    drawn = [r for r in rows if r["statement_um"] and r["recomputed_um"] is not None]
    apart = max((abs(r["recomputed_um"] / r["statement_um"] - 1.0) for r in drawn), default=float("nan"))
    differ = [f"{r['fault']} seed {r['seed']}" for r in rows if not _agrees(r)]
    lines += [
        "",
        f"The statement drawn again from each run's files (the plan's `recomputed_max_um`) is the recorded one "
        f"(`statement_max_um`, within {AGREE:g} relative) in {agree} of {len(rows)} runs (largest difference "
        f"{apart:.1e} relative)" + (f"; not in {', '.join(differ)}." if differ else "."),
        "",
        f"Of the runs whose true error exceeds their statement at all, the check fails {caught} of {len(over)}; of "
        f"those within it, it passes {kept} of {len(within)}"
        + (" (fewer than the 90 % asked)" if kept < 0.9 * len(within) else "")
        + ". "
        f"The faults as fixed here put {above} runs above {ABOVE}× their statement"
        + (", fewer than the 8 the acceptance asks for" if above < 8 else "")
        + f": the screws' faults on the twin stay within {max(_ratio(r) for r in twin):.2f}×, the "
        f"identification already refusing {refused} of their {len(twin)} runs as `model-inadequate` (accepted "
        "here all the same); where the screws are built worse than declared, the fit's χ², far above what the "
        "declared sources add to it, inflates its covariance (conventions §17) and the statement grows with the "
        "fault.",
        "",
        "How the check is made (`calib/checks/ballbar_plan.py`): each circle's G is the span of the trace's "
        "harmonics 2–4 about the least-squares circle (ISO 230-4's G of every reading is reported beside it: "
        "the statement is made of errors smooth in the pose, the screws' periodic error is above the 4th "
        "harmonic), and its radius error (bars are length-calibrated); the bands are one joint 95th percentile "
        "over the plan's circles, all drawn from the statement's same draws, so that a calibration as its "
        "statement says passes the whole plan 95 % of the time. The order 4 was chosen on seeds 300–305 of the "
        "first two faults (the screws declared 4× better, the deflection left out) and of machines as declared, "
        "before the screws built 4× worse were added; seeds 200 and 201 had been looked at before with ISO's G "
        "(the screws declared 4× better, seed 201, then failed on the screws' ripple alone, true ÷ predicted "
        "0.54).",
        "",
        "![measured ÷ band against true ÷ predicted](ballbar-check.png)",
        "",
        f"{len(rows)} runs; {wall / 60:.0f} min of runs (summed over the workers).",
        "",
    ]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    keys = {key: fault for fault, (key, _) in FAULTS.items()}
    parser.add_argument("--faults", nargs="+", choices=list(keys), help="only these faults (the page is not written)")
    parser.add_argument(
        "--seeds", nargs="+", type=int, choices=SEEDS, help="only these seeds (the page is not written)"
    )
    args = parser.parse_args()
    faults = [keys[key] for key in args.faults] if args.faults else list(FAULTS)
    seeds = args.seeds or list(SEEDS)
    tasks = [(fault, seed) for fault in FAULTS if fault in faults for seed in SEEDS if seed in seeds]
    whole = len(tasks) == len(FAULTS) * len(SEEDS)
    rows: dict[tuple[str, int], dict[str, object]] = {}
    started = time.perf_counter()
    with concurrent.futures.ProcessPoolExecutor(max_workers=args.workers) as pool:
        futures = {pool.submit(check_run, fault, seed): (fault, seed) for fault, seed in tasks}
        for future in concurrent.futures.as_completed(futures):
            fault, seed = futures[future]
            row = rows[fault, seed] = future.result()
            print(
                f"[{len(rows)}/{len(tasks)} {time.perf_counter() - started:.0f} s] {fault} seed {seed}: "
                f"true ÷ predicted {_ratio(row):.2f}, {row['verdict']['status']} (worst {_worst(row)}); "
                f"statement {row['statement_um']} µm, drawn again {row['recomputed_um']} µm",
                flush=True,
            )
    ordered = [rows[task] for task in tasks]
    if not whole:  # a part of the study: its runs, never the page
        for r in ordered:
            print(
                f"{r['fault']} seed {r['seed']}: {r['status']}, predicted {r['predicted_um']:.1f} µm, true "
                f"{r['true_um']:.1f} µm, true ÷ predicted {_ratio(r):.2f}, verdict {r['verdict']['status']} (worst "
                f"{_worst(r)}), {r.get('wall_s', float('nan')):.0f} s"
            )
    else:
        plot(ordered, DOCS / "ballbar-check.png")
        (DOCS / "ballbar_check.md").write_text(page(ordered, sum(r.get("wall_s", 0.0) for r in ordered)))
    failed, passed, above = _shares(ordered)
    print(f"{above} runs above {ABOVE}×, failed {failed}; true ≤ predicted: passed {passed}")
    apart = [f"{r['fault']} seed {r['seed']}" for r in ordered if not _agrees(r)]
    if apart:  # the page says so too
        print(f"the statement drawn again from the files is not the recorded one: {', '.join(apart)}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
