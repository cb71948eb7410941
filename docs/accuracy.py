"""Regenerate docs/accuracy.md: is the accuracy statement honest at use, and does a bad fit get refused?

Run from the repository root with the project installed::

    .venv/bin/python docs/accuracy.py            # 35–45 minutes on 2 cores (2026-12-22); resumable

Each case commissions seeds 200–219 (``plain_seeds`` from 200: the same true machines in
every case, none the suite uses) with the ``precision`` profile unless it says otherwise,
the run declaring its profile's class (testbed/lab/declaration.py), and compares, run by
run, the statement the identification makes over the working volume (predicted
``max_um``: the 95th percentile of the largest 3-D error at the probe ball and a 100 mm
tool, legs from either direction, over a 1 h working period; conventions §17) with the
truth on the virtual machine itself, taken under at least the same conditions on a
5 × 5 × 5 grid (conventions §16). Seeds 100–104 of the default run and of the best
set-up are held to each run ≤ 1.5× its statement or refused. Runs go to ``runs/accuracy/`` (re-running resumes);
tables and plots come here.
"""

from __future__ import annotations

import collections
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
#: The seeds of every case: 200–219 (the suite uses none of them); and 100–104 besides for the two headline cases.
FIRST_SEED, SEEDS = 200, 20
EXTRA_SEED, EXTRA_SEEDS = 100, 5
#: The set-up that the statement's honesty is held to beside the plate.
BEST = "plate+square+gauge-blocks"
#: A profile of its own for the uneven heat: three legs growing 50 µm over the run's hour, on the ideal machine.
UNEVEN_THERMAL = DOCS / "profiles" / "uneven-thermal.toml"

#: Honest-statement cases: label → (factors, runs, first seed). The acceptance: at most one refused; of the
#: others, true ≤ predicted in ≥ 17 of 20 and ≤ 1.5× in every one (and over every solved run, the same bound).
HONEST = {
    "C1, the default (physics)": ({"testbed": ["physics"]}, SEEDS, FIRST_SEED),
    f"{BEST} (physics)": ({"testbed": ["physics"], "setup": [BEST]}, SEEDS, FIRST_SEED),
    "C1, the default (twin)": ({"testbed": ["twin"]}, SEEDS, FIRST_SEED),
    f"{BEST} (twin)": ({"testbed": ["twin"], "setup": [BEST]}, SEEDS, FIRST_SEED),
    "C1, the default (physics, seeds 100–104)": ({"testbed": ["physics"]}, EXTRA_SEEDS, EXTRA_SEED),
    f"{BEST} (physics, seeds 100–104)": ({"testbed": ["physics"], "setup": [BEST]}, EXTRA_SEEDS, EXTRA_SEED),
}
#: The head of an honest-statement table (:func:`honest_row`'s columns).
HONEST_HEADER = (
    "| case | runs | refused (status) | predicted, median (µm) | true, median (µm) | true, 90th percentile (µm) | "
    "accepted: true ≤ predicted | accepted: largest true ÷ predicted | solved: true ≤ predicted | solved: largest "
    "true ÷ predicted | predicted ÷ true, median | the statement's own spread | holds |",
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
)
#: The best set-up with each screw's periodic error modelled (conventions §19, the periodic model): its set-up
#: file, written from the embedded one with ``periodic_model = true`` (:func:`write_periodic_setup`).
PERIODIC_SETUP = RUNS / f"{BEST}+periodic.toml"
PERIODIC = f"{BEST} with the periodic model"
#: The plate alone with the periodic model: the embedded plate set-up's file with the flag (a set-up file's run, the
#: set-up's fit; ``--setup plate`` itself is C1's run, whose fit has no periodic model).
PLATE_PERIODIC_SETUP = RUNS / "plate+periodic.toml"
PLATE_PERIODIC = "the plate alone with the periodic model"
#: The same with the drift model besides (conventions §19): each leg's drift over the session estimated.
DRIFT_SETUP = RUNS / f"{BEST}+periodic+drift.toml"
DRIFT = f"{BEST} with the periodic and drift models"
#: A long session: the precision machine read by hand for about 4 h in a shop drifting 0.5 K/h (its class declared
#: so); its statement is over the default tolerance, so the case holds it to 100 µm, its honesty the question.
FOUR_HOURS = DOCS / "profiles" / "four-hour-session.toml"
LONG = {
    f"{name}, a 4-hour session at 0.5 K/h (twin)": (
        {"testbed": ["twin"], "setup": [str(path)], "profile": [str(FOUR_HOURS)], "tolerance_um": [100.0]},
        SEEDS,
        FIRST_SEED,
    )
    for name, path in ((PERIODIC, PERIODIC_SETUP), (DRIFT, DRIFT_SETUP))
}
#: C3 and the other embedded set-ups on the physics: how much larger than the truth the statement is (≤ 1.6 asked);
#: and the best set-up with the periodic model, and with the drift model besides; the plate with the periodic model.
TIGHT = {
    "C3, the plate's three indicators (physics)": ({"testbed": ["physics"], "constraint": ["C3"]}, SEEDS, FIRST_SEED),
    **{
        f"{name} (physics)": ({"testbed": ["physics"], "setup": [name]}, SEEDS, FIRST_SEED)
        for name in ("plate+square", "plate+gauge-blocks")
    },
    **{
        f"{PERIODIC} ({testbed})": ({"testbed": [testbed], "setup": [str(PERIODIC_SETUP)]}, SEEDS, FIRST_SEED)
        for testbed in ("physics", "twin")
    },
    f"{DRIFT} (physics)": ({"testbed": ["physics"], "setup": [str(DRIFT_SETUP)]}, SEEDS, FIRST_SEED),
    **{
        f"{PLATE_PERIODIC} ({testbed})": (
            {"testbed": [testbed], "setup": [str(PLATE_PERIODIC_SETUP)]},
            SEEDS,
            FIRST_SEED,
        )
        for testbed in ("physics", "twin")
    },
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
    "paper-hardware (physics)": ({"testbed": ["physics"], "profile": ["paper-hardware"]}, 5),
}


def _slug(text: str) -> str:
    """A case's folder name: its label's letters and digits, the rest dashes (whole: two labels, two folders)."""
    return "".join(c if c.isalnum() else "-" for c in text).strip("-")


def _check_slugs(*cases: dict) -> None:
    """Every case its own folder (a label that another's slug repeats would resume the other's study)."""
    labels = [label for case in cases for label in case]
    slugs = [_slug(label) for label in labels]
    if len(set(slugs)) != len(slugs):
        raise ValueError(f"docs/accuracy.py: cases share a folder: {sorted(labels)}")


def _run(label: str, factors: dict[str, list[object]], runs: int, seed: int = FIRST_SEED) -> list[dict[str, object]]:
    folder = RUNS / _slug(label)
    print(f"{label} → {folder}", file=sys.stderr)
    study = Study(factors, runs=runs, seed=seed, plain_seeds=True)
    run_study(study, folder, progress=lambda line: print(f"  {line}", file=sys.stderr))
    return sorted(read_rows(folder), key=lambda row: row["run"])


def _ratios(rows, accepted: bool = True) -> np.ndarray:
    """true ÷ predicted of the accepted runs (``accepted``), or of every solved run."""
    return np.array(
        [
            r["true_max_um"] / r["predicted_max_um"]
            for r in rows
            if (r.get("accepted") or not accepted) and r.get("true_max_um") and r.get("predicted_max_um")
        ]
    )


#: The median predicted ÷ true asked of C1 and every embedded set-up on the physics.
TIGHTEST = 1.6


def _spread(rows) -> float:
    """The median over the runs of the statement's 95th percentile ÷ its draws' median: what an honest statement's
    predicted ÷ true is on median when the truth is drawn as the statement says."""
    spreads = [r["predicted_max_um"] / r["predicted_median_um"] for r in rows if r.get("predicted_median_um")]
    return float(np.median(spreads)) if spreads else float("nan")


def honest_row(label: str, rows, tight: bool = False) -> tuple[str, bool]:
    """A case's line; ``tight``: held to :data:`TIGHTEST` alone (a statement not too large), not the honesty rule."""
    refused = [r for r in rows if not r.get("accepted")]
    ratios, solved = _ratios(rows), _ratios(rows, accepted=False)
    within, bounded = int(np.sum(ratios <= 1.0)), bool(ratios.size == 0 or ratios.max() <= 1.5)
    # 20 seeds: at most one refused, ≥ 17 within, every one ≤ 1.5×; the few extra seeds: each ≤ 1.5× or refused
    holds = bounded and (len(rows) < SEEDS or (len(refused) <= 1 and within >= len(ratios) - 3 * len(rows) // 20))
    statuses = ", ".join(sorted({str(r["status"]) for r in refused})) or "—"
    predicted = np.array([r["predicted_max_um"] for r in rows if r.get("predicted_max_um")])
    true = np.array([r["true_max_um"] for r in rows if r.get("true_max_um")])
    if tight:
        holds = bool(solved.size) and float(np.median(1.0 / solved)) <= TIGHTEST
    text = (
        f"| {label} | {len(rows)} | {len(refused)} ({statuses}) | "
        + (
            f"{np.median(predicted):.3g} | {np.median(true):.3g} | {np.percentile(true, 90):.3g} | "
            if predicted.size
            else "— | — | — | "
        )
        + f"{within} of {ratios.size} | {ratios.max() if ratios.size else float('nan'):.2f} | "
        f"{int(np.sum(solved <= 1.0))} of {solved.size} | {solved.max() if solved.size else float('nan'):.2f} | "
        f"{np.median(1.0 / solved) if solved.size else float('nan'):.2f} | {_spread(rows):.2f} | "
        f"{'yes' if holds else '**no**'} |"
    )
    return text, holds


def harmful_row(label: str, rows) -> tuple[str, bool]:
    inadequate = [r for r in rows if r.get("status") == "model-inadequate"]
    other_refusals = [r for r in rows if not r.get("accepted") and r.get("status") != "model-inadequate"]
    accepted = [r for r in rows if r.get("accepted")]
    ratios = _ratios([r for r in rows if r not in inadequate], accepted=False)
    holds = all(  # the rule as stated: refused as model-inadequate, or its statement within 1.5× (refused or not)
        r in inadequate or (r.get("predicted_max_um") is not None and r["true_max_um"] <= 1.5 * r["predicted_max_um"])
        for r in rows
    )
    text = (
        f"| {label} | {len(rows)} | {len(inadequate)} | {len(other_refusals)} | {len(accepted)} | "
        f"{ratios.max() if ratios.size else float('nan'):.2f} | "
        f"{np.median([r['chi2_over_dof'] for r in rows if r.get('chi2_over_dof') is not None]):.2f} | "
        f"{'yes' if holds else '**no**'} |"
    )
    return text, holds


def default_rows(honest: dict[str, list[dict[str, object]]]) -> list[dict[str, object]]:
    """The default commission's rows (physics, seeds 200–219)."""
    return honest["C1, the default (physics)"]


def _median(rows, key: str) -> float:
    return float(np.median([r[key] for r in rows if r.get(key) is not None]))


#: Issue 28's targets on the physics: the 90th percentile of the true figure (µm) per case, and the screws' estimates
#: (each leg's lead within 10 ppm in ≥ 95 % of the legs with 2σ ≤ 10 ppm; each periodic error within 0.3 µm in
#: ≥ 95 % of them).
P90_TARGETS = {
    "C1, the default (physics)": 20.0,
    f"{PLATE_PERIODIC} (physics)": 20.0,
    f"{BEST} (physics)": 8.0,
    f"{PERIODIC} (physics)": 8.0,
}
LEAD_WITHIN_PPM, PERIODIC_WITHIN_UM, SHARE = 10.0, 0.3, 0.95


def _legs(rows, key: str) -> np.ndarray:
    """Every converged run's per-leg values of ``key`` (runs × 6), empty where no run has them."""
    return np.array([r[key] for r in rows if r.get("converged") and r.get(key) is not None]).reshape(-1, 6)


def _p90(rows) -> float:
    """The 90th percentile of the true figure over a case's runs, µm."""
    return float(np.percentile([r["true_max_um"] for r in rows if r.get("true_max_um")], 90))


def target_lines(results: dict[str, list[dict[str, object]]]) -> list[str]:
    """Issue 28's figures: each target case's 90th percentile, and each case's screws against the truth."""
    lines = ["| case | true, 90th percentile (µm) | asked (µm) | holds |", "|---|---|---|---|"]
    for label, asked in P90_TARGETS.items():
        p90 = _p90(results[label])
        lines.append(f"| {label} | {p90:.3g} | ≤ {asked:g} | {'yes' if p90 <= asked else '**no**'} |")
    lines += [
        "",
        "| case | legs | lead: within 10 ppm | lead: largest error (ppm) | lead: 2σ, median / largest (ppm) | "
        "periodic: within 0.3 µm | periodic: largest error (µm) | periodic: 2σ, median (µm) | holds |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, rows in results.items():
        lead, lead_sigma = _legs(rows, "lead_error_ppm"), _legs(rows, "lead_sigma_ppm")
        periodic, periodic_sigma = _legs(rows, "periodic_error_um"), _legs(rows, "periodic_sigma_um")
        if not lead.size and not periodic.size:
            continue
        holds = True
        text = f"| {label} | {max(lead.size, periodic.size)} | "
        if lead.size:
            within = int(np.sum(np.abs(lead) <= LEAD_WITHIN_PPM))
            holds &= within >= SHARE * lead.size and 2.0 * lead_sigma.max() <= LEAD_WITHIN_PPM
            text += (
                f"{within} of {lead.size} | {np.abs(lead).max():.3g} | "
                f"{2.0 * np.median(lead_sigma):.3g} / {2.0 * lead_sigma.max():.3g} | "
            )
        else:
            text += "— | — | — | "
        if periodic.size:
            within = int(np.sum(periodic <= PERIODIC_WITHIN_UM))
            holds &= within >= SHARE * periodic.size
            text += f"{within} of {periodic.size} | {periodic.max():.2f} | {2.0 * np.median(periodic_sigma):.2f} | "
        else:
            text += "— | — | — | "
        lines.append(text + f"{'yes' if holds else '**no**'} |")
    return lines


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


def write_periodic_setup() -> None:
    """The best set-up's files with ``periodic_model = true``, and with ``drift_model = true`` besides, and the plate's
    with the periodic model: the embedded ones' text, the flags added."""
    import calib.setups

    text = (Path(calib.setups.__file__).parent / f"{BEST}.toml").read_text(encoding="utf-8")
    rest = text.split("\n", 1)[1]  # its first line is its name
    PERIODIC_SETUP.parent.mkdir(parents=True, exist_ok=True)
    PERIODIC_SETUP.write_text(f'name = "{BEST}+periodic"\nperiodic_model = true\n{rest}', encoding="utf-8")
    flags = "periodic_model = true\ndrift_model = true"
    DRIFT_SETUP.write_text(f'name = "{BEST}+periodic+drift"\n{flags}\n{rest}', encoding="utf-8")
    plate = (Path(calib.setups.__file__).parent / "plate.toml").read_text(encoding="utf-8").split("\n", 1)[1]
    PLATE_PERIODIC_SETUP.write_text(f'name = "plate+periodic"\nperiodic_model = true\n{plate}', encoding="utf-8")


def periodic_line(honest: dict, tight: dict) -> str:
    """What the periodic model changes on the best set-up, from the runs."""
    parts = []
    for testbed in ("physics", "twin"):
        without, with_ = honest[f"{BEST} ({testbed})"], tight[f"{PERIODIC} ({testbed})"]
        refused = sum(r.get("status") == "model-inadequate" for r in with_)
        parts.append(
            f"on the {testbed}, true {_median(without, 'true_max_um'):.3g} → {_median(with_, 'true_max_um'):.3g} µm "
            f"and predicted {_median(without, 'predicted_max_um'):.3g} → {_median(with_, 'predicted_max_um'):.3g} µm "
            f"(medians), {refused} of {len(with_)} refused as model-inadequate (χ²/ν median "
            f"{_median(with_, 'chi2_over_dof'):.2f}, against {_median(without, 'chi2_over_dof'):.2f} without)"
        )
    physics = tight[f"{PERIODIC} (physics)"]
    refused = sum(r.get("status") == "model-inadequate" for r in physics)
    verdict = (
        f"on the physics χ² refuses {refused} of {len(physics)}, more than the one the honest cases allow: no embedded "
        "set-up turns the model on until what its residual holds beyond the declared sources is found"
        if refused > 1
        else "the refusals are within the honest cases' one"
    )
    return (
        f"- Each screw's periodic error modelled on {BEST} (`periodic_model = true`, conventions §19; the controller's "
        f"tables compensate it): {'; '.join(parts)}. With the periodic error out of the equations' noise the residual "
        f"holds more than the declared sources do on both testbeds; {verdict}."
    )


def plate_line(honest: dict, tight: dict) -> str:
    """What the periodic model changes on the plate alone, against the default C1 run, from the runs."""
    parts = []
    for testbed in ("physics", "twin"):
        without, with_ = honest[f"C1, the default ({testbed})"], tight[f"{PLATE_PERIODIC} ({testbed})"]
        refused = ", ".join(f"seed {r['seed']} {r['status']}" for r in with_ if not r.get("accepted")) or "none"
        parts.append(
            f"on the {testbed}, true {_median(without, 'true_max_um'):.3g} → {_median(with_, 'true_max_um'):.3g} µm "
            f"(90th percentile {_p90(without):.3g} → {_p90(with_):.3g}) and predicted "
            f"{_median(without, 'predicted_max_um'):.3g} → {_median(with_, 'predicted_max_um'):.3g} µm (medians), "
            f"refused: {refused}"
        )
    return (
        "- The plate alone with each screw's periodic error modelled (the plate set-up's file with "
        "`periodic_model = true`, the set-up's fit; the default C1 run's fit has no periodic model): "
        f"{'; '.join(parts)}."
    )


def _lead_bias(rows) -> str:
    """The leads' errors over a case's runs: their median over legs and runs, and the spread within a run."""
    errors = _legs(rows, "lead_error_ppm")
    if not errors.size:
        return "— (no run recorded its leads)"
    return f"{np.median(errors):+.2g} ppm (within a run {np.median(np.std(errors, axis=1)):.2g} ppm)"


def drift_line(tight: dict, long: dict) -> str:
    """What the drift model changes, from the runs: the leads' bias, the true figure."""
    pairs = [
        ("on the physics", tight[f"{PERIODIC} (physics)"], tight[f"{DRIFT} (physics)"]),
        ("over 4 h on the twin", *long.values()),
    ]
    parts = [
        f"{where}, the leads' error {_lead_bias(without)} → {_lead_bias(with_)}, true "
        f"{_median(without, 'true_max_um'):.3g} → {_median(with_, 'true_max_um'):.3g} µm and predicted "
        f"{_median(without, 'predicted_max_um'):.3g} → "
        f"{_median(with_, 'predicted_max_um'):.3g} µm (medians)"
        for where, without, with_ in pairs
    ]
    thermal = Profile.load(FOUR_HOURS).resolve(FIRST_SEED).thermal
    rate = thermal.cte_ppm_per_k * thermal.ambient_k_per_hour  # ppm of a leg's length per hour of the session
    return (
        f"- The drift model on {BEST} with the periodic model: {'; '.join(parts)}. The leads are held to the "
        "screws' at the shop's reference temperature, machine time 0: in the long session the legs expand by "
        f"{thermal.cte_ppm_per_k:g} ppm/K × {thermal.ambient_k_per_hour:g} K/h = {rate:.3g} ppm of their length an "
        "hour, so the lead the machine had at the session's mean time is that much more for each hour to it."
    )


def code_versions(results: dict[str, list[dict[str, object]]]) -> str:
    """Which code made the runs (each row's digest of hexcal's sources, testbed.lab.study.code_digest)."""
    codes = collections.Counter(str(r.get("code") or "unrecorded") for rows in results.values() for r in rows)
    return "made by code " + ", ".join(f"{code} ({count} runs)" for code, count in codes.most_common())


def main() -> None:
    started = time.perf_counter()
    Profile.load(UNEVEN_THERMAL)  # a profile that cannot be read is an error now
    _check_slugs(HONEST, TIGHT, LONG, HARMFUL)
    write_periodic_setup()
    honest = {label: _run(label, *case) for label, case in HONEST.items()}
    tight = {label: _run(label, *case) for label, case in TIGHT.items()}
    long = {label: _run(label, *case) for label, case in LONG.items()}
    harmful = {label: _run(label, *case) for label, case in HARMFUL.items()}
    plot({**honest, **tight})
    honest_lines, honest_holds = zip(*(honest_row(label, rows) for label, rows in honest.items()), strict=True)
    tight_lines, _ = zip(*(honest_row(label, rows, tight=True) for label, rows in tight.items()), strict=True)
    long_lines, _ = zip(*(honest_row(label, rows) for label, rows in long.items()), strict=True)
    harmful_lines, harmful_holds = zip(*(harmful_row(label, rows) for label, rows in harmful.items()), strict=True)
    everything = {**honest, **tight, **long, **harmful}
    default = default_rows(honest)
    lines = [
        "# Accuracy you can trust: the statement against the truth, at use",
        "",
        f"Generated by `docs/accuracy.py` (seeds {FIRST_SEED}–{FIRST_SEED + SEEDS - 1} in every case, the same "
        f"true machines; {EXTRA_SEED}–{EXTRA_SEED + EXTRA_SEEDS - 1} besides where said). Every run is a default "
        "commissioning (C1 on 3 planes × 60, C3 on 5 × 12, or the set-up said; the paper's sensing and approach; the "
        "`precision` profile unless said), its machine declared as its profile's class — screws of ISO 3408-3 class P1 "
        "(20 ppm, v2πp 4 µm, a 10 mm lead), joints to ±10 µm, a shop's 0.2 K/h with the screws' warming "
        "(≈ 4 µm/h), the nuts' 5 µm of play and, on the physics, the 141 kg payload on 100 N/µm legs "
        "(testbed/lab/declaration.py) — identified by generalised least squares under the error model of "
        "conventions §17 and held to its rules (enough equations per unknown, χ² and signature tests, the "
        "statement within the tolerance, 50 µm unless said).",
        "",
        "The statement (*predicted*) is the 95th percentile over 400 draws of the largest 3-D error over the working "
        "volume (±150 × ±150 × ±100 mm about home, level and tilted ±0.1 rad, 5 × 5 × 5), at the probe ball and "
        "at a tool 100 mm beyond it, relative to home, with every leg arriving from either direction (the worst of "
        "the 64 combinations at every pose), over the hour after the calibration (its thermal drift), with the "
        "screws' periodic error, the joints' pose-dependent part and what the exported machine cannot take up of "
        "the payload's sag (conventions §17). The *true* figure is the same statistic on the virtual machine "
        "itself under the same conditions (conventions §16): its kinematic truth — lead, play, heat, joints — and, "
        "on the physics, the payload's static deflection, with every direction combination at the start, middle "
        "and end of the hour.",
        "",
        "## Is the statement honest?",
        "",
        "Acceptance: at most one run refused; of the others, true ≤ predicted in at least 17 of 20 and ≤ 1.5× in "
        "every one (seeds 100–104: each ≤ 1.5× or refused). Beside it, the same over every solved run, refused or "
        "not (a refused run's statement is what the data support: it must be honest too).",
        "",
        *HONEST_HEADER,
        *honest_lines,
        "",
        "## How much larger than the truth is it?",
        "",
        "The median of predicted ÷ true over the solved runs is asked to be at most 1.6 for C1 and every embedded "
        f"set-up on the physics; the {len(tight)} cases here are those not above and the periodic and drift "
        "models' (*holds*: that median alone; the refusals stand beside it). *The statement's own spread* is "
        "the median over the runs of the statement's 95th percentile ÷ the median of its own draws: where the truth "
        "is drawn as the statement says, that is predicted ÷ true on median. A statement at a 95th percentile can "
        "come nearer the truth than its spread only by being dishonest; it comes nearer by a fit that leaves less "
        "spread (the design, the set-up).",
        "",
        *HONEST_HEADER,
        *tight_lines,
        "",
        "![predicted against true](accuracy-predicted-vs-true.png)",
        "",
        "## Machining accuracy: the 90th percentile, and the screws",
        "",
        "Issue 28 asks, on the physics: the 90th percentile of the true figure at most 20 µm for C1 and 8 µm for "
        f"{BEST} (here held so too: the plate alone with the periodic model to C1's, {BEST} with it to its own); "
        f"and with its length standard each leg's lead within {LEAD_WITHIN_PPM:g} ppm of the truth in "
        f"≥ {SHARE:.0%} of the leg estimates ({SEEDS} seeds × 6 legs) with a stated 2σ ≤ {LEAD_WITHIN_PPM:g} ppm, and "
        f"where the periodic error is modelled each within {PERIODIC_WITHIN_UM:g} µm on the same terms (the distance "
        "between the estimated and the true error as vectors, amplitude at phase: at least the amplitude's error; the "
        "σ beside it the amplitude's). The screws' rows are every case whose fit estimated them (its converged "
        "runs).",
        "",
        *target_lines({**honest, **tight, **long}),
        "",
        "## A long session: the heat while measuring",
        "",
        f"The precision machine read by hand over about 4 h in a shop drifting 0.5 K/h (`{FOUR_HOURS.name}`, its "
        "class declared so; 25 s a configuration), the statement held to 100 µm: the honesty rule as above. With "
        "the drift model each leg's drift over the session is estimated (conventions §19).",
        "",
        *HONEST_HEADER,
        *long_lines,
        "",
        drift_line(tight, long),
        "",
        "## Harmful sources: refused, or still honest?",
        "",
        "Acceptance: every run is refused as model-inadequate or has true ≤ 1.5× predicted. A run is "
        "model-inadequate when χ² is improbable or when a signature test fires: its residual follows the legs' "
        "extensions (lead), machine time (drift) or the joints' pose-dependent error (joints) beyond what is "
        "declared (conventions §17).",
        "",
        "| source | runs | model-inadequate | other refusals | accepted | largest true ÷ predicted (not "
        "model-inadequate) | χ²/ν, median | holds |",
        "|---|---|---|---|---|---|---|---|",
        *harmful_lines,
        "",
        "## Data that cannot support a calibration",
        "",
        *refusals(),
        "",
        "## What it says",
        "",
        f"- Honest-statement cases that hold: {sum(honest_holds)} of {len(honest_holds)}; harmful-source cases "
        f"that hold: {sum(harmful_holds)} of {len(harmful_holds)}. Where a case does not hold, the table says by "
        "how much.",
        "- The statement holds at use: a contour's legs arrive from either direction, the hour after the "
        "calibration adds the shop's and the screws' heat, the tool adds its lever on every turn of the platform. "
        "The controller compensates each leg's play as the fit estimated it (LinuxCNC's `[JOINT_n] BACKLASH`, "
        "the calibrated machine's `[controller] backlash1…6`), so a retracting leg meets that estimate's error, "
        "not the play. On this machine that puts the honest statement of a default run at a median "
        f"{_median(default, 'predicted_max_um'):.3g} µm on the physics (true {_median(default, 'true_max_um'):.3g} "
        f"µm): at the default 50 µm tolerance {sum(not r.get('accepted') for r in default)} of {len(default)} runs "
        "are refused. The set-ups approach both ways and estimate the play too. The χ² test expects what the "
        "declared systematic sources the fit leaves unmodelled (each leg's lead within its class, its drift, its "
        "joints' offsets) leave in the residual (conventions §17): without them the white-noise χ² refused 2–3 of "
        "20 set-up runs of machines built as declared (χ²/ν 1.3–1.6). The harmful cases declare their profile's "
        "class, not the source they are built with (the lead's ±200 ppm and the joints' 50 µm on an `ideal` "
        "class: exact screws and joints; the uneven heat's class declares the legs' drift, mostly shared, not that "
        "half of them stand still), as a user who does not know of it would; which test refused each run (χ², "
        "lead, drift or joints, their priors 0 on the ideal profile) is not counted here. Each signature test "
        "allows for every declared source along its own directions, the heat mostly shared between the legs as "
        "the statement draws it, so one source within its declaration is not read as another.",
        "- C3 on its default 5 planes × 12 (held at tilts of both signs; the same 60 configurations as the paper's "
        "3 × 20): the platform joints' heights, which on 3 planes were told apart by one sign of tilt each and "
        "made the statement, are determined (conventions §11).",
        "- The physics' payload is declared (its masses and the legs' stiffness): the fit takes the declared sag "
        "off the readings and estimates the rigid geometry, and the machine exported is the point-joint machine "
        "that best commands the loaded one at the tool (conventions §17). What it cannot take up stays in the "
        "statement.",
        periodic_line(honest, tight),
        plate_line(honest, tight),
        "",
        f"_Runs: {sum(len(rows) for rows in everything.values())}, "
        f"{sum(float(r.get('wall_s') or 0.0) for rows in everything.values() for r in rows) / 60:.0f} "
        f"worker-minutes in all; this regeneration took {time.perf_counter() - started:.0f} s (finished runs are "
        f"read back, not rerun); {code_versions(everything)}._",
    ]
    (DOCS / "accuracy.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {DOCS / 'accuracy.md'}", file=sys.stderr)


if __name__ == "__main__":
    if "--clean" in sys.argv:
        shutil.rmtree(RUNS, ignore_errors=True)
    main()
