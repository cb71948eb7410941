"""Set-ups approached one way: the figures before and after (issue 26), on the realistic machine.

Until 43fee2d a set-up's procedure moved straight to each configuration, so the legs' lost motion
stayed in its data on whichever side each leg last moved; since, every configuration is approached
one way (each leg from below by the overshoot, every correction keeping its direction) and each row
records the directions. This script runs the same seeded set-up commissionings — the default
``precision`` profile, which has per-leg lost motion — with the code it is run with, and appends
one row per run to ``docs/setup_approach.csv`` under ``--label``; ``--table`` writes
``docs/setup_approach.md`` from the rows of every label.

    PYTHONPATH=base python docs/setup_approach.py --label 43fee2d   # base: git archive 43fee2d
    python docs/setup_approach.py --label one-way
    python docs/setup_approach.py --table

Seeds 0–9 on the twin, 0–2 on the physics, the set-ups plate+square and plate+square+gauge-blocks.
"""

from __future__ import annotations

import argparse
import csv
import json
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROWS = HERE / "setup_approach.csv"
TABLE = HERE / "setup_approach.md"
SETUPS = ("plate+square", "plate+square+gauge-blocks")
SEEDS = {"twin": range(10), "physics": range(3)}
COLUMNS = ("label", "machine", "setup", "seed", "status", "predicted_um", "true_um")


def run(label: str) -> None:
    from testbed.lab.commission import CommissionSettings

    try:  # the code before the one virtual run (43fee2d …) had a set-up's run apart
        from testbed.lab.setup_commission import run_setup_commissioning
    except ImportError:
        from testbed.lab.commission import run_commissioning as run_setup_commissioning

    new = not ROWS.exists()
    with open(ROWS, "a", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream, lineterminator="\n")
        if new:
            writer.writerow(COLUMNS)
        for machine, seeds in SEEDS.items():
            for setup in SETUPS:
                for seed in seeds:
                    settings = CommissionSettings(setup=setup, physics=machine == "physics", seed=seed, recording=False)
                    with tempfile.TemporaryDirectory() as folder:
                        result = run_setup_commissioning(settings, Path(folder) / "run")
                        summary = json.loads((result.folder / "summary.json").read_text(encoding="utf-8"))
                    accuracy = summary["accuracy"]
                    predicted = (accuracy["predicted"] or {}).get("max_um")
                    true = (accuracy["true"] or {}).get("max_um")
                    writer.writerow([label, machine, setup, seed, summary["status"], predicted, true])
                    stream.flush()
                    print(label, machine, setup, seed, summary["status"], predicted, true, flush=True)


def table() -> None:
    import numpy as np

    with open(ROWS, encoding="utf-8") as stream:
        rows = list(csv.DictReader(stream))
    labels = list(dict.fromkeys(row["label"] for row in rows))
    lines = [
        "# Set-ups approached one way: before and after",
        "",
        "Written by `docs/setup_approach.py` (its docstring says how to rerun it). The default `precision`",
        "profile (per-leg lost motion, P1 screws, heat, joints), the default sensing, each set-up's",
        "default design; the true figure is the largest tool-point error over the working volume, the",
        "calibrated model commanded on a fresh virtual machine (the run's `accuracy.true.max_um`).",
        "`43fee2d`: the set-up's procedure moving straight to each configuration; `one-way`: approached one way",
        "(issue 26). The statement (predicted) is the same rule in both: the approach changes what the data hold.",
        "",
        "| machine | set-up | code | runs | true, median µm | true, max µm | predicted, median µm | true ≤ predicted |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for machine in SEEDS:
        for setup in SETUPS:
            for label in labels:
                chosen = [r for r in rows if (r["label"], r["machine"], r["setup"]) == (label, machine, setup)]
                pairs = [
                    (float(r["true_um"]), float(r["predicted_um"]))
                    for r in chosen
                    if r["true_um"] and r["predicted_um"]
                ]
                if not pairs:
                    continue
                true, predicted = np.array(pairs).T
                lines.append(
                    f"| {machine} | {setup} | {label} | {len(chosen)} | {np.median(true):.1f} | {true.max():.1f} | "
                    f"{np.median(predicted):.1f} | {int(np.sum(true <= predicted))} of {len(pairs)} |"
                )
    TABLE.write_text("\n".join(lines) + "\n", encoding="utf-8")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--label", help="the code's name in the table: a commit, or what changed")
    parser.add_argument("--table", action="store_true", help="write docs/setup_approach.md from the rows")
    args = parser.parse_args()
    if args.table:
        table()
    elif args.label:
        run(args.label)
    else:
        parser.error("give --label or --table")
