"""Regenerate docs/setups.md: what each set-up of references can support, predicted and measured (conventions §19).

Run from the repository root with the project installed::

    .venv/bin/python docs/setups.py            # about 25 minutes on 2 cores; finished cases are read back

The realistic machine comes first: docs/accuracy.py's physics cases (read back from ``runs/accuracy/``, or run)
and the best set-up's runs with each source removed (:data:`LIMITS`).

For each set-up (:data:`calib.setup.references.SETUPS`, and variants with 1 µm references and with exact
screws), the configurations of ``calib.design.mixed.design_rows`` (one design over all the set-up's
references, greedy QR then condition-number augmentation, candidates drawn with seeds 0–4 beside the
plate's C1 design) and the error model of conventions §17 give the predicted
accuracy statement over the working volume (±150 × ±150 × ±100 mm, level and tilted ±0.1 rad),
per axis. Then a Monte Carlo (``MC_SEEDS`` true machines, the kinematic twin with the ``ideal`` profile
and the paper's sensing, the screws declared exact): each set-up measured by its procedure
(``calib.run.procedure.run_procedure`` with ``calib.run.setup_procedure.SetupVisits``, through the hardware
protocol) on the virtual lab's true references (``testbed/lab/references.py``: maps, a square placed by hand,
mountings off their drawings, gauge blocks), identified by ``calib.estimation.identification.identify``, and
the calibrated model commanded on the twin over the working volume — the true ``max_um`` against the predicted,
run by run.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import json
import multiprocessing
import sys
from pathlib import Path

import numpy as np

from calib import Geometry
from calib.design.mixed import design_rows
from calib.estimation.identification import identify
from calib.estimation.observability import STRUCTURAL_GAUGE
from calib.estimation.setup_fit import assess_setup
from calib.estimation.use import UseConditions
from calib.machine.workspace import Workspace
from calib.setup.budget import ErrorBudget
from calib.setup.references import SETUPS
from testbed import HardwareOptions, KinematicTwin, draw_true_machine
from testbed.imperfections import Imperfections, LeadError
from testbed.lab.evaluation import express_in_gauge, tool_point_errors
from testbed.lab.references import ScrewCompensated, certify, draw_true_references, measure_on_twin, with_certificates

DOCS = Path(__file__).resolve().parent
RUNS = Path("runs") / "setups"
SEEDS = range(5)
MC_SEEDS = 50
#: Changes whenever a Monte Carlo run would come out differently (v2: measured by the set-up's procedure; v3: the
#: statement declared for the machine measured, :data:`IDEAL_USE`; v4: the fit's heat, joints' test, χ²'s expectation).
MC_VERSION = "v4"
#: The predicted table's machine at use (conventions §17): the declared screws, the declared heat over a 1 h working
#: period and a 100 mm tool, no play declared (its budgets have none).
USE = UseConditions(lost_motion=0.0)
#: The Monte Carlo's machine as it is and as its truth is taken: the ideal twin (no play, no heat) at the probe ball,
#: the legs extending; its screws declared exact (:data:`EXACT`). The statement is declared so.
IDEAL_USE = UseConditions(lost_motion=0.0, working_period_h=0.0, tool_length=0.0, directions="extending")
EXACT = ErrorBudget(lost_motion=0.0, lead_ppm=0.0, lead_periodic=0.0, thermal_drift=0.0)
#: The Monte Carlo's per-leg lead errors on the gauge-block set-ups: uniform within ± this, ppm.
LEAD_PPM = 50.0
#: The target for each leg's identified lead (1σ), ppm.
LEAD_TARGET_PPM = 5.0
#: Each certificate's survey uncertainty (1σ, mm) and grid spacing (mm).
CERTIFICATE_UNCERTAINTY, CERTIFICATE_SPACING = 0.3e-3, 25.0
#: What each set-up costs at the machine: equipment beyond the machine, operator steps.
COST = {
    "plate": ("granite plate 500 × 500 mm, one indicator", "3 table heights, 1 mounting"),
    "plate+square": (
        "the plate, a granite cube square 300 mm, a side stylus",
        "3 table heights, place the square, 2 stylus mountings",
    ),
    "plate+gauge-blocks": (
        "the plate, two 100 mm gauge-block stacks (grade 0) under it",
        "3 table heights on blocks, 1 mounting",
    ),
    "plate+square+gauge-blocks": (
        "the plate and the square, a stop (angle plate) and 100 mm gauge-block stacks",
        "3 table heights on blocks, place the square, 2 stylus mountings, move the square 100 mm twice",
    ),
}


def variants():
    for name, setup in SETUPS.items():
        yield name, setup, ErrorBudget(lost_motion=0.0), "default: 5 µm plate, 2 µm square, P3 screws (40 ppm)"
        fine = dataclasses.replace(
            setup, references=tuple(dataclasses.replace(r, flatness=1e-3) for r in setup.references)
        )
        yield name, fine, ErrorBudget(lost_motion=0.0, flatness=1e-3), "1 µm references, P3 screws"
        exact = ErrorBudget(lost_motion=0.0, lead_ppm=0.0, lead_periodic=0.0)
        yield name, setup, exact, "default references, exact screws (lead known)"


def monte_carlo_run(machine: Geometry, case: str, seed: int, lab=None) -> dict[str, float]:
    """One true machine through one Monte Carlo case: predicted and true max_um (and the leads).

    ``lab``: the set-up the virtual lab draws its true references from (default the case's own).
    """
    options = HardwareOptions()
    setup = SETUPS[base_setup(case)]
    truth = draw_true_machine(machine, seed)
    truth_in_gauge = express_in_gauge(truth, machine, STRUCTURAL_GAUGE)
    rows = design_rows(machine, setup, seed)
    references = draw_true_references(lab or setup, machine, truth, seed)
    lead = np.zeros(6)
    if case in LEAD_CASES:
        lead = np.random.default_rng(10_000 + seed).uniform(-LEAD_PPM, LEAD_PPM, 6)
    imperfections = Imperfections(lead=LeadError(scale_ppm=lead))
    data = measure_on_twin(truth, machine, references, rows, options, imperfections, seed)
    if case == "plate+square+certificates":
        setup = with_certificates(
            setup,
            {
                r.name: certify(references, r.name, CERTIFICATE_UNCERTAINTY, CERTIFICATE_SPACING, seed)
                for r in setup.references
            },
        )
    fit = identify(machine, data, setup=setup, budget=EXACT, use=IDEAL_USE)
    if fit.geometry is None:
        return {"seed": seed, "predicted": float("nan"), "true": float("nan")}
    leads = fit.lead_ppm()
    screws = fit.geometry.screw_table  # what the calibrated machine hands the controller, as its tables apply it
    with KinematicTwin(truth, options, rng=seed, imperfections=imperfections) as twin:
        controlled = twin if screws is None else ScrewCompensated(twin, screws)
        errors = tool_point_errors(controlled, truth, truth_in_gauge, fit.geometry, Workspace().poses(fit.geometry))
    row = {
        "seed": seed,
        "predicted": fit.accuracy.max_um,
        "true": errors.accuracy().max_um,
        "chi2_dof": fit.chi2 / fit.dof,
    }
    if leads is not None:
        row["lead_error_ppm"] = float(np.abs(leads[0] - lead).max())
        row["lead_sigma_ppm"] = float(leads[1].max())
    return row


MC_CASES = (
    "plate",
    "plate+square",
    "plate+square+certificates",
    "plate+gauge-blocks",
    "plate+gauge-blocks, no lead error",
    "plate+square+gauge-blocks",
    "plate+square+gauge-blocks, no lead error",
)
#: The cases whose true machine has per-leg lead errors (±LEAD_PPM).
LEAD_CASES = ("plate+gauge-blocks", "plate+square+gauge-blocks")


def base_setup(case: str) -> str:
    """The embedded set-up a Monte Carlo case measures."""
    return case.removesuffix(", no lead error").removesuffix("+certificates")


def cache_file(case: str) -> Path:
    """Where a case's finished runs are kept: named by the version and the set-up's definition, so that a changed
    set-up or measurement never reads old runs back."""
    definition = hashlib.sha256(repr(SETUPS[base_setup(case)]).encode()).hexdigest()[:8]
    return RUNS / f"{case.replace(' ', '').replace(',', '-')}-{MC_VERSION}-{definition}.json"


def monte_carlo(machine: Geometry) -> tuple[list[str], dict[str, list[dict[str, float]]]]:
    results = {}
    RUNS.mkdir(parents=True, exist_ok=True)
    for case in MC_CASES:
        print(f"Monte Carlo: {case}, {MC_SEEDS} seeds", file=sys.stderr)
        done = cache_file(case)  # rerunning reads finished cases back
        if done.exists() and len(json.loads(done.read_text())) == MC_SEEDS:
            results[case] = json.loads(done.read_text())
            continue
        # one true machine per task, all cores; spawned: this process has run studies (OpenMP threads, no fork)
        with concurrent.futures.ProcessPoolExecutor(mp_context=multiprocessing.get_context("spawn")) as pool:
            results[case] = list(pool.map(monte_carlo_run, [machine] * MC_SEEDS, [case] * MC_SEEDS, range(MC_SEEDS)))
        done.write_text(json.dumps(results[case]))
    lines = []
    for case, rows in results.items():
        true = np.array([r["true"] for r in rows])
        predicted = np.array([r["predicted"] for r in rows])
        ok = np.isfinite(true)
        cells = [
            f"{ok.sum()} of {len(rows)}",
            f"{np.median(predicted[ok]):.1f}",
            f"{np.median(true[ok]):.1f}",
            f"{np.percentile(true[ok], 90):.1f}",
            f"{np.sum(true[ok] <= predicted[ok])} of {ok.sum()}",
            f"{np.max(true[ok] / predicted[ok]):.2f}",
        ]
        if any("lead_error_ppm" in r for r in rows):
            error = np.median([r["lead_error_ppm"] for r in rows if "lead_error_ppm" in r])
            sigma = np.median([r["lead_sigma_ppm"] for r in rows if "lead_sigma_ppm" in r])
            cells.append(f"{error:.1f} / {sigma:.1f}")
        else:
            cells.append("—")
        lines.append(f"| {case} | " + " | ".join(cells) + " |")
    return lines, results


def lead_lines(mc: dict[str, list[dict[str, float]]]) -> list[str]:
    """What the lead model determines per leg with each length standard, and what the lead costs in accuracy."""
    lines = []
    for case in LEAD_CASES:
        rows = [r for r in mc[case] if "lead_sigma_ppm" in r]
        sigma = np.array([r["lead_sigma_ppm"] for r in rows])
        error = np.array([r["lead_error_ppm"] for r in rows])
        true = np.percentile([r["true"] for r in mc[case] if np.isfinite(r["true"])], 90)
        without = np.percentile([r["true"] for r in mc[f"{case}, no lead error"] if np.isfinite(r["true"])], 90)
        verdict = "within" if sigma.max() <= LEAD_TARGET_PPM else "**not** within"
        lines.append(
            f"- `{case}`: each leg's lead determined to 1σ ≤ {sigma.max():.1f} ppm in every run (median of the "
            f"largest {np.median(sigma):.1f} ppm; {verdict} the {LEAD_TARGET_PPM:g} ppm target), the largest "
            f"error median {np.median(error):.1f} ppm and {np.percentile(error, 90):.1f} at the 90th percentile; "
            f"the true max_um's 90th percentile {true:.1f} µm with ±{LEAD_PPM:g} ppm leads against {without:.1f} µm "
            f"without ({true / without:.2f}×)."
        )
    return [
        *lines,
        "- Why heights alone do not determine a leg's lead: a lead error scales how much a leg's length changes "
        "per unit of motion along it, which no change of joint positions can do (those turn the legs, they do "
        "not stretch their rate) — but a reference that reads one direction sees only that direction's part of "
        "the error, and the plate's heights see the legs' lead in Z alone, where the geometry's 30-odd other "
        "parameters can imitate it over the working volume. Faces ⊥X and ⊥Y with a known step (the square moved "
        "100 mm on a stack) read the same rate in X and Y, where the geometry cannot follow.",
    ]


def honest(rows: list[dict[str, float]]) -> bool:
    """The honesty rule of docs/accuracy.md, scaled to the runs: ≥ 85 % true ≤ predicted, every one ≤ 1.5×."""
    solved = [r for r in rows if np.isfinite(r["true"])]
    ratio = np.array([r["true"] / r["predicted"] for r in solved])
    return bool(np.mean(ratio <= 1.0) >= 0.85 and np.all(ratio <= 1.5))


def diagnose(machine: Geometry, rows: list[dict[str, float]]) -> str:
    """The worst plate+square run again, with an exact square and with flat faces: is either the cause?"""
    worst = max((r for r in rows if np.isfinite(r["true"])), key=lambda r: r["true"] / r["predicted"])
    seed, setup = int(worst["seed"]), SETUPS["plate+square"]
    exact_square = dataclasses.replace(setup, squares=(dataclasses.replace(setup.squares[0], squareness=1e-12),))
    flat_faces = dataclasses.replace(
        setup, references=tuple(dataclasses.replace(r, flatness=1e-12) if r.square else r for r in setup.references)
    )
    found = {
        label: monte_carlo_run(machine, "plate+square", seed, lab)["true"]
        for label, lab in (("an exact square", exact_square), ("flat faces", flat_faces))
    }
    within = [label for label, value in found.items() if value <= worst["predicted"]]
    verdict = (
        f": with {' or with '.join(within)} it is within its statement, so that part of the virtual lab is what "
        "the set-up's error model holds least well."
        if within
        else ": neither brings it within its statement, so neither the squareness prior nor the faces' field is the "
        "cause."
    )
    return (
        f"The worst plate+square run by true ÷ predicted (seed {seed}: true {worst['true']:.1f} µm against "
        f"{worst['predicted']:.1f} predicted) on the virtual lab with "
        + " and with ".join(f"{label} gives {value:.1f} µm" for label, value in found.items())
        + verdict
    )


#: What limits the best set-up on the physics (docs/accuracy.py's plate+square+gauge-blocks with the periodic model):
#: its runs with one source removed from the machine (the run still declares the profile's class), seeds 200–204
#: (:data:`LIMIT_SEEDS`), label → the profile's keys overridden.
LIMITS = {
    "no heat (shop and screws)": {"thermal.ambient_k_per_hour": 0.0, "thermal.heating_um_per_mm_s": 0.0},
    "exact joints": {"joints.axis_offset_sd_um": 0.0, "joints.eccentricity_sd_um": 0.0},
    "no play": {"backlash.lost_motion_um": 0.0},
    "exact screws": {"lead.scale_sd_ppm": 0.0, "lead.periodic_um": 0.0},
}
LIMIT_SEEDS = 5


def _limit_line(label: str, rows) -> tuple[str, float]:
    """A machine's line of the limits' table, and its median true figure (µm)."""
    true = [r["true_max_um"] for r in rows if r.get("true_max_um")]
    predicted = np.median([r["predicted_max_um"] for r in rows if r.get("predicted_max_um")])
    line = f"| {label} | {len(rows)} | {np.median(true):.3g} | {np.max(true):.3g} | {predicted:.3g} |"
    return line, float(np.median(true))


def realistic_lines() -> list[str]:
    """Every embedded set-up on the physics with the ``precision`` profile (docs/accuracy.py's runs, read back or
    run), and what limits the best: its runs with each source removed."""
    import accuracy  # docs/accuracy.py: its cases and its runs' folder, so that a run is made once for both pages

    accuracy.write_periodic_setup()
    everything = {**accuracy.HONEST, **accuracy.TIGHT}
    cases = {label: case for label, case in everything.items() if label.endswith("(physics)")}
    rows = {label: accuracy._run(label, *case) for label, case in cases.items()}
    lines = [
        "| set-up (physics, `precision`) | runs | refused | predicted, median (µm) | true, median (µm) | "
        "true, 90th percentile (µm) |",
        "|---|---|---|---|---|---|",
    ]
    for label, found in rows.items():
        refused = sum(not r.get("accepted") for r in found)
        lines.append(
            f"| {label.removesuffix(' (physics)')} | {len(found)} | {refused} | "
            f"{accuracy._median(found, 'predicted_max_um'):.3g} | {accuracy._median(found, 'true_max_um'):.3g} | "
            f"{accuracy._p90(found):.3g} |"
        )
    best = accuracy.PERIODIC  # its runs as built, and with each source removed
    as_built = [r for r in rows[f"{best} (physics)"] if r["run"] < LIMIT_SEEDS]
    lines += [
        "",
        f"What limits {best}: its runs (seeds {accuracy.FIRST_SEED}–{accuracy.FIRST_SEED + LIMIT_SEEDS - 1}) with "
        "one source removed from the machine, its class still declared (so the statement stays; the truth shows "
        "what the source costs). The payload cannot be removed while it is declared (the fit would take off a sag "
        "that is not there): the kinematic twin of the same machines, which carries and declares none, stands for it "
        "(it has no servo dynamics either: what it saves is the payload's and the physics' together).",
        "",
        "| machine | runs | true, median (µm) | true, largest (µm) | predicted, median (µm) |",
        "|---|---|---|---|---|",
    ]
    line, built = _limit_line("as built (precision)", as_built)
    lines.append(line)
    medians = {}
    setup = cases[f"{best} (physics)"][0]["setup"]
    for label, overrides in LIMITS.items():
        factors = {"testbed": ["physics"], "setup": setup, **{key: [value] for key, value in overrides.items()}}
        line, medians[label] = _limit_line(label, accuracy._run(f"{best} (physics), {label}", factors, LIMIT_SEEDS))
        lines.append(line)
    twin = [r for r in accuracy._run(f"{best} (twin)", *everything[f"{best} (twin)"]) if r["run"] < LIMIT_SEEDS]
    line, medians["the twin"] = _limit_line("the kinematic twin of the same machines (no payload, no dynamics)", twin)
    lines.append(line)
    order = sorted(medians, key=medians.get)
    lines += [
        "",
        f"On the physics {best} reaches {accuracy._p90(rows[f'{best} (physics)']):.3g} µm at the 90th percentile "
        f"(median {accuracy._median(rows[f'{best} (physics)'], 'true_max_um'):.3g} µm over "
        f"{len(rows[f'{best} (physics)'])} seeds). Removed one at a time, the sources cost (the median as built less "
        f"the median without, {LIMIT_SEEDS} seeds): "
        + ", ".join(f"{label} {built - medians[label]:+.2g} µm" for label in order)
        + f"; no one source removed takes the median below {min(medians[label] for label in LIMITS):.2g} µm "
        f"(the twin, without the payload and the physics' dynamics both, {medians['the twin']:.2g} µm).",
    ]
    return lines


def main() -> None:
    machine = Geometry.load("pmc-design")
    realistic = realistic_lines()
    mc_lines, mc = monte_carlo(machine)
    diagnosis = diagnose(machine, mc["plate+square"])
    lines, medians = [], {}
    for name, setup, budget, label in variants():
        results = [
            assess_setup(machine, setup, design_rows(machine, setup, seed), budget=budget, use=USE) for seed in SEEDS
        ]
        if any(r.accuracy is None for r in results):
            lines.append(f"| {name} | {label} | rank {results[0].rank} of {results[0].unknowns} | — | — | — | — |")
            continue
        table = np.array(
            [
                [r.accuracy.max_um, r.accuracy.sigma_max_um, r.accuracy.x_um, r.accuracy.y_um, r.accuracy.z_um]
                for r in results
            ]
        )
        median = np.median(table, axis=0)
        medians[(name, label.split(":")[0])] = median
        lines.append(
            f"| {name} | {label} | {results[0].equations} / {results[0].unknowns} | "
            + " | ".join(f"{v:.1f}" for v in median)
            + " |"
        )
        print(f"{name}, {label}: {median[0]:.1f} µm", file=sys.stderr)
    exact_label = "default references, exact screws (lead known)"
    better = [medians[(name, "default")][0] / medians[(name, exact_label)][0] for name in SETUPS]
    exact_z = [medians[(name, exact_label)][4] for name in SETUPS]
    text = [
        "# Set-ups: what each can support, predicted and measured",
        "",
        "Generated by `docs/setups.py` (faces' configurations drawn with seeds 0–4; medians). The statement "
        "of conventions §17 — the 95th percentile of the largest tool-point error over the working volume "
        "(±150 × ±150 × ±100 mm, level and tilted ±0.1 rad), and the largest single-pose 1σ — predicted by the "
        "covariance of each set-up's data under the error model, each reference's map its own correlated field "
        "(conventions §19), at use: the declared screws, the declared heat (5 µm/h) over a 1 h working period, a "
        "100 mm tool, no play; then the Monte Carlo against the virtual machine, its statement declared for the "
        "machine it measures.",
        "",
        "## On the realistic machine",
        "",
        "The physics testbed with the `precision` profile (screws of class P1, joints to ±10 µm, a shop's 0.2 K/h, "
        "5 µm of play, the 141 kg payload), seeds 200–219, each run declaring its profile's class: the figures of "
        "`docs/accuracy.md` (its runs), the 90th percentile of the true figure beside the medians.",
        "",
        *realistic,
        "",
        "## Predicted, by the error model",
        "",
        "| set-up | variant | equations / unknowns | max_um (95 %) | largest 1σ | X | Y | Z |",
        "|---|---|---|---|---|---|---|---|",
        *lines,
        "",
        "| set-up | equipment | operator steps |",
        "|---|---|---|",
        *[f"| {name} | {equipment} | {steps} |" for name, (equipment, steps) in COST.items()],
        "",
        "## Monte Carlo against the virtual machine",
        "",
        f"{MC_SEEDS} true machines each (seeds 0–{MC_SEEDS - 1}), the twin with the `ideal` profile (no lead, heat, "
        "joint or backlash errors unless said) and the paper's sensing; each set-up measured on its true "
        "references by the set-up's procedure through the hardware protocol "
        "(`calib.run.procedure.run_procedure` with `calib.run.setup_procedure.SetupVisits`: "
        "the operator's steps, a touch-off, the constraint motion along each reference's normal) and identified "
        "with the screws declared exact, no heat and no play, its statement at the probe ball with the legs "
        "extending as the truth is taken; the calibrated model (with its lead compensation where the lead model "
        "ran) commanded on the twin over the working volume. "
        f"The gauge-block set-ups: true per-leg lead errors uniform within ±{LEAD_PPM:g} ppm; certificates: "
        f"each reference's map surveyed every {CERTIFICATE_SPACING:g} mm to {CERTIFICATE_UNCERTAINTY * 1e3:g} µm (1σ).",
        "",
        "| case | solved | predicted max_um, median | true max_um, median | true, 90th percentile | true ≤ predicted | "
        "largest true ÷ predicted | lead: largest error / σ, median (ppm) |",
        "|---|---|---|---|---|---|---|---|",
        *mc_lines,
        "",
        "## What it says",
        "",
        "- Measured (90th percentile of the true max_um): "
        + ", ".join(
            f"{case} {np.percentile([r['true'] for r in rows if np.isfinite(r['true'])], 90):.1f} µm"
            for case, rows in mc.items()
        )
        + ".",
        "- Honesty (the rule of `docs/accuracy.md`: true ≤ predicted in ≥ 85 % of runs, ≤ 1.5× in all): "
        + ", ".join(f"{case} {'holds' if honest(rows) else '**does not hold**'}" for case, rows in mc.items())
        + ". "
        + (
            "Where it does not, the set-up's error model misses something of the virtual lab, and until it is "
            "found these statements are not claims: `hexcal setup`, `design --setup`, `observe --setup`, "
            "`identify --setup` and `commission --setup` print them as predictions of the error model, saying so. "
            if not all(honest(rows) for rows in mc.values())
            else "Every case holds. "
        )
        + diagnosis,
        *lead_lines(mc),
        "- The plate alone is limited in X and Y (its heights see the in-plane scale and squareness weakly); the "
        f"square's two faces take the largest X error from {medians[('plate', 'default')][2]:.1f} to "
        f"{medians[('plate+square', 'default')][2]:.1f} µm and Y from {medians[('plate', 'default')][3]:.1f} to "
        f"{medians[('plate+square', 'default')][3]:.1f} µm.",
        "- With the default P3 screws, the lead (each leg's declared 40 ppm) dominates what is left wherever no "
        "reference identifies it — at use, and as the same screws shifted the fit while it was measured (the "
        "statement draws both from one lead per draw, conventions §17; the square's faces, which the fit bends "
        "its geometry to meet, take more of it in than the plate does): with the lead known, the same references "
        f"predict {min(better):.1f}–{max(better):.1f}× better. The steps on the square identify it: "
        f"`plate+square+gauge-blocks` with P3 screws predicts "
        f"{medians[('plate+square+gauge-blocks', 'default')][0]:.1f} µm against "
        f"{medians[('plate', 'default')][0]:.1f} µm for the plate and "
        f"{medians[('plate+square', 'default')][0]:.1f} µm for the square without steps. What is left with the "
        f"screws exact is mostly the declared heat over the working hour and the tool's lever on it (Z "
        f"{min(exact_z):.1f}–{max(exact_z):.1f} µm), which no set-up here identifies.",
        "",
    ]
    (DOCS / "setups.md").write_text("\n".join(text))
    print(f"wrote {DOCS / 'setups.md'}", file=sys.stderr)


if __name__ == "__main__":
    main()
