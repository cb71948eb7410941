"""The run report: ``report.md``, rebuilt from a run folder alone, with its figures.

Everything the report shows is read from the folder (``summary.json``,
``settings.json``, ``identification.json``, ``validation.json``, ``design/``;
:mod:`calib.run.contents`), so ``hexcal report RUN`` recreates it after the fact,
and a commissioning run writes it the same way, after it has written those files.
One report serves every run (:func:`write_report`), a plate's or a set-up's: its
sections are chosen by what the run holds. A virtual run's folder also holds its
evaluation against the truth (in ``summary.json``); the report shows it where it is
there. The figures are drawn by :mod:`calib.run.figures`, the next steps said by
:mod:`calib.run.advice`.
"""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import numpy as np

from calib.acquisition.measurements import Measurements
from calib.checks.ballbar import DIRECTIONS, PLANES, evaluate_trace
from calib.design.folder import PLOT_FILE as DESIGN_PLOT
from calib.design.mixed import SavedSetupDesign
from calib.design.record import Design
from calib.estimation.accuracy import uniform_lead_effect
from calib.estimation.result import ADEQUACY_P, EQUATIONS_PER_UNKNOWN, SIGNATURE_CAUSES, worst_rows
from calib.files import write_text_atomic
from calib.plots import plot_condition_numbers
from calib.run import figures
from calib.run.advice import next_steps
from calib.run.contents import RunContents, ballbar_traces
from calib.run.layout import DESIGN_FOLDER, REPORT_FILE, VALIDATION_FILE
from calib.run.record import RunRecord


def _blocks(*blocks: str | list[str] | None) -> list[str]:
    """Markdown blocks, each followed by a blank line: a heading or a paragraph, or the lines of a list or a table
    (an empty or None one is left out)."""
    return [line for block in blocks if block for line in [*([block] if isinstance(block, str) else block), ""]]


def _ballbar_lines(run: RunContents) -> list[str]:
    """The circular tests of the run's ballbar traces, with the plot."""
    if not (traces := ballbar_traces(run.folder)):
        return []
    radius = next(iter(next(iter(traces.values())).values())).radius
    instrument = " The virtual bar has its own noise, resolution, ±1 mm range and a centre ball placed by hand."
    table = [
        "| model | plane | G ccw (µm) | G cw (µm) | scale mismatch (ppm) | squareness (µrad) | local (µm) |",
        "|---|---|---|---|---|---|---|",
    ]
    evaluated = {model: {key: evaluate_trace(t) for key, t in circles.items()} for model, circles in traces.items()}
    for model, circles in evaluated.items():
        for plane in PLANES:
            results = [circles[f"{plane}-{d}"] for d in DIRECTIONS if f"{plane}-{d}" in circles]
            if not results:
                continue
            cells = [f"{r.circular_deviation_um:.2f}" if r else "over range" for r in results]
            shape = ["—"] * 3
            if first := next((r for r in results if r is not None), None):
                shape = [f"{first.scale_mismatch_ppm:+.1f}", f"{first.squareness_urad:+.1f}", f"{first.local_um:.2f}"]
            table.append(f"| {model} | {plane.upper()} | {' | '.join(cells)} | {' | '.join(shape)} |")
    true = {
        plane: v.calibrated_truth_um for plane, v in run.evaluation.ballbar.items() if v.calibrated_truth_um is not None
    }
    shown = ", ".join(f"{plane.upper()} {g:.2f} µm" for plane, g in true.items())
    if "calibrated" in traces:
        title = "Ballbar, the calibrated model (ISO 230-4)"
        figures.plot_ballbar(traces["calibrated"], run.folder / "ballbar.png", title, evaluated["calibrated"])
    return _blocks(
        "## Ballbar (ISO 230-4)",
        f"Circles of radius {radius:.0f} mm about the tool's home position, both directions, commanded with each "
        "model; G is the circular deviation about the least-squares centre, the diagnostics from the trace's shape "
        f"(conventions §18).{instrument if run.virtual else ''}",
        table,
        f"The truth's own G (the same circles from the true tool points, no instrument errors): {shown}."
        if true
        else None,
        "![ballbar](ballbar.png)" if "calibrated" in traces else None,
    )


def _verdict_lines(run: RunContents) -> list[str]:
    """The rules the fit was held to, and what each found."""
    ident, record = run.identification, run.record.identification
    plate = "parameters, held values, lost motions"
    counted = plate if run.setup is None else "the machine's parameters and the set-up's own"
    lines = [
        f"- **{ident.status.label}**; calibrated machine written: {'yes' if record.accepted else 'no'}"
        + (" (refused, written because --accept was given)" if record.accepted and not ident.success else ""),
        f"- equations {ident.equations} for {ident.unknowns} unknowns ({counted}): "
        f"the rule is at least {EQUATIONS_PER_UNKNOWN:g} per unknown",
    ]
    if ident.converged:
        lines += [
            f"- model adequacy: χ² = {ident.chi2:.4g} for ν = {ident.dof} degrees of freedom"
            f"{ident.chi2_null.expected() if ident.chi2_null else ''}, "
            f"p = {ident.chi2_p:.2g} (refused below {ADEQUACY_P:g}): the residuals against the error model's "
            "covariance",
            f"- worst rows: {worst_rows(run.row_labels, ident.normalised)}",
        ]
        for test in ident.signatures:
            cause = SIGNATURE_CAUSES[test.name][0].split(":")[0]
            if test.dof == 0:  # the model's own unknowns hold every direction of it
                lines.append(f"- signature of {cause}: not tested, the model's unknowns hold all of it")
                continue
            per_leg = ", ".join(f"{v:+.3g}" for v in test.estimates)
            lines.append(
                f"- signature of {cause}: χ² = {test.statistic:.4g} for "
                f"{test.dof}, p = {test.p:.2g} (refused below {ADEQUACY_P:g}); per leg {per_leg} {test.unit}"
            )
    if ident.at_bound:
        lines.append(f"- lost motion held at its bound, 0, for {', '.join(ident.at_bound)}")
    if ident.accuracy is not None:
        lines.append(
            f"- accuracy over the working volume: predicted {ident.accuracy.max_um:.3g} µm against the tolerance "
            f"{ident.tolerance * 1e3:.3g} µm"
        )
    return _blocks("## Verdict", lines, "![residuals](residuals.png)" if ident.converged else None)


def _accuracy_statement(run: RunContents) -> list[str]:
    """The accuracy statement over the working volume, its assumptions, and the truth of a virtual run."""
    ident = run.identification
    statement, workspace = ident.accuracy, ident.workspace
    lead = uniform_lead_effect(ident.geometry, run.volume_poses, ident.budget.lead_ppm * 1e-6) * 1e3
    use = ident.use
    paragraph = (
        f"Working volume: the tool point (the probe ball) over ±{workspace.half_extent[0]:g} × "
        f"±{workspace.half_extent[1]:g} × ±{workspace.half_extent[2]:g} mm about home (cut to the reach), level and "
        f"tilted ±{workspace.tilt:g} rad about X_W and Y_W: {statement.poses} poses, {workspace.per_axis} per axis. "
        "Errors are displacements relative to home, in the identification's frame (the turn about the table normal "
        "no plate can see is its gauge). "
        + (
            f"The statement holds at use (conventions §17): at the probe ball and at a tool {use.tool_length:g} mm "
            f"beyond it, every leg arriving from {'either direction' if use.directions == 'either' else 'below'}, "
            f"over {use.working_period_h:g} h after the calibration."
            if statement.directions == "either" or statement.working_period_h > 0.0
            else "The statement holds at the probe ball as the calibration approached it (a run made before issue 27)."
        )
    )
    table = [
        "| | largest 3-D (µm) | X (µm) | Y (µm) | Z (µm) | platform turn (µrad) |",
        "|---|---|---|---|---|---|",
        f"| predicted, 95 % of {statement.draws} draws | {statement.max_um:.3g} (median {statement.median_um:.3g}) | "
        f"{statement.x_um:.3g} | {statement.y_um:.3g} | {statement.z_um:.3g} | {statement.orientation_urad:.3g} |",
    ]
    if (true := run.evaluation.accuracy_true) is not None:
        table += [
            f"| true (the virtual machine itself) | {true.max_um:.3g} | {true.x_um:.3g} | {true.y_um:.3g} | "
            f"{true.z_um:.3g} | {true.orientation_urad:.3g} |",
            "",
            *_truth_beside_statement(run.record.to_summary()),
        ]
    assumptions = [
        f"- a lead error common to every leg (the screws' class, declared {ident.budget.lead_ppm:g} ppm at 2σ) "
        f"scales every extension alike and no plate sees it: at that size it moves the tool by up to {lead:.3g} µm "
        "over the volume (each leg's lead, at use and as it shifted the fit, is in the draws);",
        *_declared_lines(ident),
    ]
    if not any(name.startswith("PE") for name in ident.parameters):  # a preset tool
        assumptions.append(
            "- C3 does not identify the tool point: it is a preset tool (measured elsewhere; a virtual run uses "
            "its true position), and its own error adds to these figures."
        )
    image = "![accuracy over the working volume](accuracy-volume.png)"
    return _blocks(paragraph, table, "Assumptions no residual can test:", assumptions, image)


def _declared_lines(ident) -> list[str]:
    """What the statement holds at use, as declared (the report says it: conventions §17)."""
    use, budget = ident.use, ident.budget
    payload = use.payload
    carried = (
        f"a payload of {payload.mass_kg:.4g} kg at {tuple(round(c, 1) for c in payload.com_mm)} mm in {{P}} on legs "
        f"of {payload.leg_stiffness_n_per_um} N/µm: its sag taken off the readings, the machine written the "
        "point-joint machine that best commands it loaded; what that leaves is in the draws"
        if payload is not None
        else "no payload: the legs are rigid (the sag under a spindle's weight is not in the statement; declare it "
        "with --payload-kg, --payload-com-mm and --leg-stiffness-n-per-um)"
    )
    play = (
        "each leg's play compensated by the controller as calibrated (the machine's [controller] backlash1…6, "
        f"LinuxCNC's BACKLASH), its estimate's error (σ up to {max(use.play_error) * 1e3:.2g} µm) met from either "
        "direction"
        if use.play_compensated
        else f"{use.lost_motion * 1e3:g} µm of lost motion met from either direction, not compensated"
    )
    periodic = (
        f"their periodic error identified per screw on a {use.lead_pitch:g} mm lead (the set-up's periodic model) and "
        "compensated by the controller's tables, what they leave in the statement"
        if ident.periodic_um() is not None
        else f"v2πp {budget.lead_periodic * 1e3:g} µm on a {use.lead_pitch:g} mm lead"
    )
    return [
        f"- declared of the machine: screws of {budget.lead_ppm:g} ppm at 2σ with {periodic}, joints to "
        f"±{use.joint_offset * 1e3:g} µm (1σ), a thermal drift of {budget.thermal_drift * 1e3:.3g} µm/h (1σ) over "
        f"{use.working_period_h + use.elapsed_h:.3g} h (the period "
        f"and {use.elapsed_h:.2g} h since the middle of the measuring), {play};",
        f"- {carried}.",
    ]


def _parameter_table(run: RunContents) -> list[str]:
    ident, model = run.identification, run.design.machine
    truth = run.evaluation.true_values_mm
    columns = ["parameter", "design (mm)", "identified (mm)"]
    columns += ["true (mm)", "error (µm)", "σ (µm)", "error / σ"] if truth else ["σ (µm)"]
    lines = ["| " + " | ".join(columns) + " |", "|---" * len(columns) + "|"]
    values = dict(zip(ident.parameters, ident.values, strict=True))
    sigma = dict(zip(ident.parameters, ident.standard_errors, strict=True))
    for name in run.design.operator.parameters_for(run.design.machine):
        cells = [name, f"{model.parameters([name])[0]:.3f}"]
        if name not in values:
            cells += ["fixed (gauge)"] + ["—"] * (len(columns) - 3)
        elif truth:
            error = (values[name] - truth[name]) * 1e3
            cells += [f"{values[name]:.4f}", f"{truth[name]:.4f}", f"{error:+.2f}", f"{sigma[name] * 1e3:.2f}"]
            cells.append(f"{error / (sigma[name] * 1e3):+.2f}")
        else:
            cells += [f"{values[name]:.4f}", f"{sigma[name] * 1e3:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _imperfections_line(profile: dict[str, object]) -> str:
    """The resolved profile in a phrase: each source's size, µm and ppm (largest over the legs)."""

    def largest(table: str, key: str) -> float:
        return float(np.max(np.abs(profile.get(table, {}).get(key, 0.0))))

    return (
        f"lead {largest('lead', 'scale_ppm'):.3g} ppm and {largest('lead', 'periodic_um'):.3g} µm periodic; "
        f"thermal drift {largest('thermal', 'drift_um_per_hour'):.3g} µm/h, ambient "
        f"{largest('thermal', 'ambient_k_per_hour'):.3g} K/h, screw heating "
        f"{largest('thermal', 'heating_um_per_mm_s'):.3g} µm per mm/s; joint axis offsets "
        f"{largest('joints', 'axis_offset_um'):.3g} µm; backlash {largest('backlash', 'lost_motion_um'):.3g} µm "
        "(largest over the legs)"
    )


def _setup_lines(run: RunContents) -> list[str]:
    """What ran: the machine (the virtual one's truth, testbed and imperfections), then the plate's constraint and
    planes or the set-up's references, and the configurations measured."""
    s, design, proc = run.settings, run.design, run.record.procedure
    if run.virtual:
        if s.ideal:
            sensing = f"ideal sensing ({'' if run.setup is not None else 'flat table, '}exact indicators and encoders)"
        elif run.setup is not None:  # each reference read by the indicator, where the seed placed it
            sensing = (
                f"{s.indicator_resolution_mm * 1e3:g} µm indicators (σ {s.indicator_noise_mm * 1e3:g} µm) on the "
                "set-up's references, mountings and levels as the seed placed them"
            )
        else:
            sensing = (
                f"the paper's sensing: {s.indicator_resolution_mm * 1e3:g} µm indicators "
                f"(σ {s.indicator_noise_mm * 1e3:g} µm), {s.flatness_mm * 1e3:g} µm table"
            )
        lines = [
            f"- machine model: `{design.machine.name}`; true machine drawn with ±{s.offset_error_mm:g} mm on "
            f"q_off and ±{s.other_error_mm:g} mm elsewhere (`truth.toml`)",
            f"- testbed: {'MuJoCo physics' if s.physics else 'kinematic twin'}; {sensing}",
        ]
        if run.profile or run.setup is None:
            lines.append(
                f"- imperfections: profile `{run.record.profile}` (`profile.toml`): {_imperfections_line(run.profile)}"
            )
    else:
        lines = [f"- machine model: `{design.machine.name}`; machine driven through `{s.driver or '?'}`"]
    if run.setup is None:
        return [
            *lines,
            f"- constraint {design.operator.name}, free vector {list(design.free)}, "
            f"{len(design.planes)} planes at heights {[p.table_height for p in design.planes]} mm, "
            f"{proc.planned} planned configurations, {proc.accepted} accepted, {proc.skipped} skipped",
            f"- approach: {proc.approach}; constraint-motion generator rounds (accepted configurations): "
            f"{proc.correction_rounds} (the paper needed one round under C1, two or three under C3)",
        ]
    ident = run.record.identification
    dof = ident.dof
    ratio = f" = {_number(ident.chi2 / dof)}" if dof > 0 and ident.chi2 is not None else ""
    lines += [
        f"- set-up: `{run.record.setup.setup_source}`; {proc.accepted} of {proc.planned} planned configurations "
        f"measured, {proc.skipped} skipped (`measurements.csv`), each approached one way",
        f"- χ²/ν = {_number(ident.chi2)} / {dof}{ratio}",
    ]
    if run.recording:
        lines.append(f"- recording: `{run.recording}` (`hexcal replay {run.folder}`)")
    return lines


def _number(value: object, spec: str = ".2f") -> str:
    """A number of a run's files for a table: "—" where it is not known (null, NaN)."""
    return "—" if value is None or not math.isfinite(float(value)) else format(float(value), spec)


def _predicted_and_true(summary: dict) -> tuple[float, float] | None:
    """A run's predicted and true largest tool-point error over the working volume, µm (None without a truth)."""
    accuracy = summary.get("accuracy") or {}
    predicted, true = (accuracy.get("predicted") or {}).get("max_um"), (accuracy.get("true") or {}).get("max_um")
    if predicted is None or true is None or not (math.isfinite(predicted) and math.isfinite(true)):
        return None
    return float(predicted), float(true)


def truth_against_statement(summary: dict) -> list[str]:
    """What a virtual run's truth says of its accuracy statement, in plain words (empty without a truth).

    ``summary``: a run's ``summary.json`` (plate or set-up). Where the true largest error exceeds the
    predicted one, the statement did not hold on this run: the true figure is the one to believe, and
    the verdict can still be ``ok`` because it is made only of what a real machine would know.
    """
    if (numbers := _predicted_and_true(summary)) is None:
        return []
    (predicted, true), status = numbers, summary.get("status", "?")
    if true <= predicted:
        return [
            f"The statement held on this run: on the virtual machine itself the largest tool-point error over the "
            f"working volume is {true:.3g} µm, within the predicted {predicted:.3g} µm."
        ]
    why = (
        f"The verdict is `{status}` all the same because it is made only of what a real machine would know — the "
        "residuals against the error model, the equations per unknown, the predicted statement against the "
        "tolerance; only a virtual run can measure the truth, and on a real machine nothing would have shown this"
        if status == "ok"
        else f"The fit was refused anyway (`{status}`)"
    )
    return [
        f"**The statement did not hold on this run.** On the virtual machine itself the largest tool-point error "
        f"over the working volume is {true:.3g} µm, {true / predicted:.2f}× the predicted {predicted:.3g} µm: believe "
        f"the true figure, measured with every imperfection at work. {why}. How often the statement holds over many "
        "runs: `docs/accuracy.md`."
    ]


def _held(summary: dict) -> bool | None:
    """Whether a virtual run's statement held (true ≤ predicted); None without a truth."""
    numbers = _predicted_and_true(summary)
    return None if numbers is None else numbers[1] <= numbers[0]


def _truth_callout(summary: dict) -> list[str]:
    """Beside the status: the truth's word on the statement, where it did not hold (virtual runs only)."""
    return [f"> {line}" for line in truth_against_statement(summary)] if _held(summary) is False else []


def _truth_beside_statement(summary: dict) -> list[str]:
    """Under the statement's table: that it held, or where to read that it did not (none without a truth)."""
    held, elsewhere = _held(summary), "The statement did not hold on this run: see the note under the status."
    return [] if held is None else truth_against_statement(summary) if held else [elsewhere]


def _title(run: RunContents) -> str:
    """A set-up run's title names its set-up and machine; a plate run's its machine and constraint."""
    title, setup, design = "Virtual commissioning" if run.virtual else "Commissioning", run.record.setup, run.design
    if setup is not None:
        return f"# {title} over set-up {setup.setup} — {setup.machine}"
    seed = f", seed {run.settings.seed}" if run.virtual else ""
    return f"# {title} — {design.machine.name}, {design.operator.name}{seed}"


def _rank_lines(run: RunContents) -> list[str]:
    """The fit's rank, its gauge, and what it could not determine beyond the gauge."""
    ident = run.identification
    if run.setup is None:
        said = (
            f"Rank {ident.rank} of {len(run.design.operator.parameters_for(run.design.machine))}; fixed (gauge): "
            f"{list(ident.gauge)} "
            "at the design's values — the set-up's structural gauge (conventions §9): the base's position on the "
            "table and the machine's turn about the table normal cannot be seen by any plate-based constraint."
        )
    else:
        said = (
            f"Rank {ident.rank} of {ident.unknowns} unknowns (the machine's parameters and the set-up's own); fixed "
            f"(gauge): {list(ident.gauge)} at the design's values — the machine's structural gauge (conventions §9)."
        )
    unobservable = [f"- {d}" for d in ident.unobservable]
    return _blocks("## Rank and gauge", said, "Unobservable beyond the gauge:" if unobservable else None, unobservable)


def _setup_accuracy_lines(run: RunContents) -> list[str]:
    """A set-up run's statement over the working volume beside the truth, its leads and every unknown."""
    ident, record, true = run.identification, run.record, run.evaluation.accuracy_true
    statement = record.identification.accuracy
    predicted, workspace = statement.predicted, statement.workspace
    table = ["| statistic | predicted (95 %) |" + (" true |" if true else ""), "|---|---|" + ("---|" if true else "")]
    for key, label, unit in figures.SETUP_STATISTICS:
        cells = [_number(getattr(predicted, key, None), ".1f")] + ([_number(getattr(true, key), ".1f")] if true else [])
        table.append(f"| {label}, {unit} | " + " | ".join(cells) + " |")
    summary = record.to_summary()
    if predicted is not None:
        figures.plot_setup_accuracy(summary["accuracy"], run.folder / "accuracy.png")
    lines = _blocks(
        "## Accuracy over the working volume",
        f"Working volume: ±{' × ±'.join(f'{h:g}' for h in workspace.half_extent)} mm about home, level "
        f"and tilted ±{workspace.tilt:g} rad; tolerance {statement.tolerance_um:g} µm. The statement is "
        f"{record.setup.caveat}.",
        table,
        _truth_beside_statement(summary),
        "![accuracy](accuracy.png)" if predicted is not None else None,
        _true_volume(run),
    )
    if (leads := ident.lead_ppm()) is not None:
        rows = [
            f"| {leg} | {_number(value, '.1f')} | {_number(sigma, '.1f')} |"
            for leg, (value, sigma) in enumerate(zip(*leads, strict=True), start=1)
        ]
        lines += _blocks(
            "## Each leg's lead (identified with the set-up's length standards)",
            ["| leg | lead, ppm | 1σ, ppm |", "|---|---|---|", *rows],
        )
    if (periodic := ident.periodic_um()) is not None:
        rows = [
            f"| {leg} | {_number(amplitude, '.2f')} | {_number(sigma, '.2f')} | {_number(phase, '.2f')} |"
            for leg, (amplitude, sigma, phase) in enumerate(zip(*periodic, strict=True), start=1)
        ]
        lines += _blocks(
            "## Each screw's periodic error (identified: A·[sin(2πm/p + φ) − sin φ], in the controller's tables)",
            ["| leg | amplitude A, µm | 1σ, µm | phase φ, rad |", "|---|---|---|---|", *rows],
        )
    if ident.values.size:
        rows = [
            f"| {name} | {value:.6g} | {_number(sigma, '.3g')} | {ident.unit(name)} |"
            for name, value, sigma in zip(ident.parameters, ident.values, ident.standard_errors, strict=True)
        ]
        lines += _blocks("## Unknowns", ["| unknown | value | 1σ | unit |", "|---|---|---|---|", *rows])
    return lines


def _plate_result_lines(run: RunContents) -> list[str]:
    """A solved plate fit: its convergence, the parameters beside the truth, the accuracy statement (and figures)."""
    folder, ident, record, evaluation = run.folder, run.identification, run.record, run.evaluation
    figures.plot_convergence(ident, folder / "convergence.png")
    if truth := evaluation.true_values_mm:
        errors = np.array([ident.values[k] - truth[n] for k, n in enumerate(ident.parameters)])
        figures.plot_parameter_errors(ident.parameters, errors, ident.standard_errors, folder / "parameter-errors.png")
    figures.plot_accuracy_map(ident, folder / "accuracy-map.png", run.volume_poses)
    figures.plot_accuracy_volume(run, folder / "accuracy-volume.png")
    lines = _blocks(
        "## Convergence",
        f"{len(ident.cost_history)} iterations, {ident.nfev} evaluations, {ident.wall:.2f} s. "
        f"Residual RMS {record.identification.residual_rms_um:.3g} µm against the error budget's "
        f"{record.identification.budget_rms_um:.3g} µm.",
        "![convergence](convergence.png)",
        "## Parameters (paper Table 2" + (", with the truth)" if truth else ")"),
        "True values are the true machine expressed in the identification's gauge (same fixed "
        "parameters, same frame definitions), its leg offsets as an extending approach sees them (half "
        "the lost motion short); σ is the predicted standard error from the error budget."
        if truth
        else "σ is the predicted standard error from the error budget.",
        _parameter_table(run),
        "![parameter errors](parameter-errors.png)" if truth else None,
        "## Accuracy",
    )
    if ident.accuracy is not None:
        lines += _accuracy_statement(run)
    shown, displacement = evaluation.displacement_error_um, None
    if shown is not None and shown.calibrated_um is not None:
        displacement = [
            f"- largest parameter error {evaluation.max_param_error_um:.3g} µm = "
            f"{evaluation.max_param_error_sigma:.2f} predicted σ: individually the parameters of a plate "
            "calibration are correlated and uncertain; what matters for machining is positioning:",
            f"- tool-point displacement errors over the workspace (±100 mm along X, Y, Z from home and a grid "
            f"over the table), true, largest: design model {shown.design_um:.1f} µm, "
            f"calibrated {shown.calibrated_um:.2f} µm "
            f"({evaluation.displacement_improvement:.0f}× better); predicted (1σ) ≤ "
            f"{evaluation.displacement_predicted_um:.2f} µm; largest true ÷ predicted 1σ "
            f"{evaluation.displacement_true_over_predicted:.2f}"
            + (
                " — beyond 3σ: here the prediction understates this run's errors, and the true figures are the "
                "ones to believe (the verdict uses only what a real machine would know)."
                if evaluation.displacement_true_over_predicted > 3.0
                else " (within 3σ, as a prediction should be)."
            ),
        ]
    image = "![predicted accuracy per axis over the working volume](accuracy-map.png)"
    return lines + _blocks(displacement, _true_volume(run), image)


def _true_volume(run: RunContents) -> str | None:
    """A virtual run's calibrated machine measured on the virtual machine itself over the working volume."""
    if (volume := run.evaluation.tool_point_error_um) is None:
        return None
    return (
        f"- on the virtual machine itself (its profile's imperfections at work), commanded with the "
        f"calibrated model over the working volume ({volume.poses:.0f} poses, level and tilted, "
        f"relative to home): largest error X {volume.x_um:.1f}, Y {volume.y_um:.1f}, Z {volume.z_um:.1f} µm, "
        f"{volume.norm_um:.1f} µm in 3-D, RMS {volume.rms_um:.1f} µm."
    )


def _backlash_lines(run: RunContents) -> list[str]:
    """Each leg's lost motion, where the fit estimated it (beside the truth of a virtual run)."""
    ident = run.identification
    if not ident.backlash:
        return []
    true = run.profile.get("backlash", {}).get("lost_motion_um")
    known = f" (true: {', '.join(f'{v:.2f}' for v in true)} µm)" if true is not None else ""
    return _blocks(
        "## Backlash",
        "The procedure recorded each leg's last direction of motion; the identification estimated each leg's "
        f"lost motion with the parameters{known}:",
        [
            "| leg | lost motion (µm) | σ (µm) |",
            "|---|---|---|",
            *[f"| {leg} | {value * 1e3:.2f} | {error * 1e3:.2f} |" for leg, (value, error) in ident.backlash.items()],
        ],
    )


def _approach_lines(run: RunContents) -> list[str]:
    """The paper's approach against the unidirectional one, where the virtual plate run compared them."""
    if comparison := run.evaluation.approach_comparison_twin:
        rows = [
            f"| {row['approach']} | {row['accepted']} | {_number(row.get('mean_rounds'))} | "
            f"{_number(row.get('residual_rms_um'))} | {_number(row.get('max_param_error_sigma'))} | "
            f"{_number(row.get('displacement_error_um'))} |"
            for row in comparison
        ]
        return _blocks(
            "## The two approaches (kinematic twin, same true machine and sensing)",
            [
                "| approach | accepted | mean correction rounds | residual RMS (µm) | largest parameter error (σ) "
                "| displacement error (µm) |",
                "|---|---|---|---|---|---|",
                *rows,
            ],
            "The paper's approach leaves each leg's lost motion on the side of its last move; with the recorded "
            "directions the identification estimates it. The unidirectional approach makes every leg's last move "
            "extending, so the lag is the same everywhere and the leg offsets absorb it.",
        )
    # off by default: it measures the run twice more (a set-up's configurations are approached one way)
    if run.virtual and run.setup is None and not run.settings.ideal:
        return _blocks(
            "## The two approaches",
            "approach comparison: not run (--compare-approaches): it measures this true machine again on the "
            "kinematic twin with the paper's and the unidirectional approach, to show what each one's handling of "
            "backlash costs.",
        )
    return []


def _validation_lines(run: RunContents) -> list[str]:
    """The validation line's height error with each model, where the run measured it."""
    valid = run.record.validation
    if valid.design_pv_um is None:
        return []
    return _blocks(
        "## Validation (paper Fig. 10)",
        f"The probe at fixed X_W and Z_W moves 200 mm along Y_W. Height error peak-to-valley: design model "
        f"{valid.design_pv_um:.1f} µm"
        + (
            f", calibrated model {valid.calibrated_pv_um:.2f} µm (paper: 2.5 mm → 0.12 mm)."
            if valid.calibrated_pv_um is not None
            else "; no calibrated model."
        ),
        "![validation](validation.png)",
    )


def _limits_lines(run: RunContents) -> list[str]:
    """The error model the fit was weighed with, and what in it does not average down."""
    plate = run.setup is None
    # a set-up's references carry their own maps in place of the table's
    shown = {k: v for k, v in run.identification.budget.components().items() if plate or not k.startswith("table map")}
    beside = (
        "Beside these independent parts, the table's map and each leg's lead scale are correlated over the "
        "readings (the identification is generalised least squares with that covariance; conventions §17): they "
        "do not average down with more configurations. "
        "The table's flatness dominates the paper's sensing; backlash enters through the legs when the approach "
        "leaves each leg's last move in either direction (the paper's); the unidirectional approach "
        "(`--approach unidirectional`) turns it into a constant lag the leg offsets absorb. On the validation "
        "line the table's own height map is seen directly, which bounds what any kinematic calibration can show "
        "on this table."
        if plate
        else "Beside these independent parts, each reference's map (its flatness over its side, or what its "
        "certificate leaves) is correlated over the readings that touch it (the identification is generalised least "
        "squares with that covariance; conventions §17): it does not average down with more configurations."
    )
    return _blocks(
        "## What limits the result",
        f"The error model of one {'height equation' if plate else 'reading'} (1σ, µm):",
        [f"- {name}: {value:.3g}" for name, value in shown.items()],
        beside,
    )


def _files_lines(run: RunContents) -> list[str]:
    """The files of the run folder this report is rebuilt from."""
    return _blocks(
        "## Files",
        "`summary.json`, `identification.json`, "
        + ("`validation.json`, " if (run.folder / VALIDATION_FILE).is_file() else "")
        + "`measurements.csv`, `outcomes.csv`, "
        + ("`calibrated.toml`, " if run.record.identification.accepted else "")
        + ("`accuracy.json`, " if run.true_volume is not None else "")
        + ("`truth.toml`, " if run.virtual else "")
        + "`design/`, `settings.json`"
        + (f", `{run.recording}` (`hexcal replay` on this folder)" if run.recording else "")
        + ". This report is rebuilt from them by `hexcal report` on this folder.",
    )


def write_report(
    folder: str | os.PathLike[str],
    *,
    record: RunRecord | None = None,
    measurements: Measurements | None = None,
    design: Design | SavedSetupDesign | None = None,
) -> Path:
    """``report.md`` and its plots, from the run folder's files; returns the report's path.

    One report for every run, its sections by what the run holds: a plate's design or a set-up's
    (what ran, the rank, the results: the plate's parameters and statement, or the set-up's statement,
    leads and unknowns), a truth (a virtual run's), ballbar traces, backlash, a validation line; the
    verdict, the error model, the files and the next steps for all. A run that writes its report before
    its ``summary.json`` (written once, last) passes its ``record`` (read as that file will say it), and
    the ``measurements`` and ``design`` it saved, so nothing is read back.
    """
    run = RunContents.load(folder, record=record, measurements=measurements, design=design)
    folder, ident, plate = run.folder, run.identification, run.setup is None
    if plate and any(step.phase == "augment" for step in run.design.history):
        drawn = folder / DESIGN_FOLDER / DESIGN_PLOT
        if drawn.is_file():  # the design folder's own plot is this one: drawn once, copied
            shutil.copyfile(drawn, folder / "condition-number.png")
        else:
            plot_condition_numbers([run.design], [run.design.operator.name], folder / "condition-number.png")
    if run.validation:
        figures.plot_validation(run.validation, folder / "validation.png")
    lines = [
        *_blocks(
            _title(run),
            f"**Status: {ident.status.label}.** {ident.message}",
            _truth_callout(run.record.to_summary()),
            [f"> **Warning.** {warning}" for warning in ident.warnings],
            "## Set-up",
            _setup_lines(run),
        ),
        *_rank_lines(run),
        *_verdict_lines(run),
    ]
    if ident.converged:
        figures.plot_residuals(run, folder / "residuals.png")
    if not plate:
        lines += _setup_accuracy_lines(run)
    elif ident.geometry is not None:
        lines += _plate_result_lines(run)
    lines += [
        *_ballbar_lines(run),
        *_backlash_lines(run),
        *_approach_lines(run),
        *_validation_lines(run),
        *_limits_lines(run),
        *_files_lines(run),
        *_blocks(
            "## Next steps",
            [f"- {step}" for step in next_steps(folder, run.summary or None, run.design if plate else None)],
        ),
    ]
    return write_text_atomic(folder / REPORT_FILE, "\n".join(lines).rstrip("\n") + "\n")
