"""A measuring session on any machine behind the hardware protocol, and the run folder it fills.

:func:`run_session` is the one workflow of every calibration, the plate's (C1, C3) and a
set-up's of references alike, on a real machine (``hexcal commission --driver …``) and on
the virtual lab's (``testbed.lab.commission``, which adds what only it knows: the truth,
through ``evaluate``): keep the design, visit its configurations with the plan's procedure
(:mod:`calib.run.plan`), read ``measurements.csv`` once, identify
(:func:`calib.estimation.identification.identify`), run the validation line where the plan
has one, record, write the results, the report, and ``summary.json`` once, last.

Files of a run folder (conventions §13, named by :mod:`calib.run.layout`):
``design/``, ``settings.json``, ``measurements.csv`` and ``outcomes.csv``
(appended to when resuming), ``calibrated.toml`` (only for an accepted
identification), ``identification.json``, ``validation.json``, ``report.md`` and its
plots, ``summary.json``.
"""

from __future__ import annotations

import dataclasses
import textwrap
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from calib.acquisition.hardware import Machine
from calib.acquisition.measurements import Measurements, read_measurements
from calib.checks.validation import ValidationResult, validation_line
from calib.design.folder import DESIGN_FILE
from calib.estimation.identification import identify
from calib.estimation.result import IdentificationResult, IdentificationStatus
from calib.estimation.use import UseConditions
from calib.files import json_text, write_text_atomic
from calib.machine.workspace import Workspace
from calib.run.layout import CALIBRATED_FILE, DESIGN_FOLDER, MEASUREMENTS_FILE, OUTCOMES_FILE, SETTINGS_FILE
from calib.run.plan import Plan
from calib.run.procedure import ProcedureResult, read_skipped
from calib.run.record import (
    Evaluation,
    IdentificationRecord,
    ProcedureRecord,
    RunRecord,
    RunSettings,
    Timings,
    ValidationRecord,
    save_identification,
    save_validation,
)
from calib.run.resume import ResumeState
from calib.setup.budget import ErrorBudget


def accepted(identification: IdentificationResult, accept: bool = False) -> bool:
    """Whether the run writes ``calibrated.toml``: the fit is ``ok``, or refused but solved and ``accept`` asked."""
    return identification.success or (accept and identification.geometry is not None)


def calibrated_text(identification: IdentificationResult) -> str:
    """``calibrated.toml``: the machine file, headed by the verdict when the fit was refused (``--accept``)."""
    text, status = identification.geometry.to_toml(), identification.status
    if status is IdentificationStatus.OK:
        return text
    header = f"# REFUSED: {status.label} — written because --accept was given.\n" + "".join(
        f"# {line}\n" for line in textwrap.wrap(identification.message, 100)
    )
    return header + text


def procedure_record(plan: Plan, folder: Path, procedure: ProcedureResult | None, rows: int) -> ProcedureRecord:
    """Counts over the whole measurement file (``rows``, every session), rounds of this session."""
    rounds = procedure.rounds() if procedure is not None else np.zeros(0, dtype=int)
    return ProcedureRecord(
        planned=plan.planned,
        accepted=rows,
        skipped=len(read_skipped(folder / OUTCOMES_FILE)),
        approach=plan.approach,
        correction_rounds={str(k): int(v) for k, v in zip(*np.unique(rounds, return_counts=True), strict=True)},
    )


@dataclasses.dataclass(frozen=True)
class VirtualRun:
    """What only a virtual run knows: its testbed (``twin``, ``physics``), profile and recording file."""

    testbed: str | None = None
    profile: str | None = None
    recording: str | None = None


@dataclasses.dataclass(frozen=True)
class SessionResult:
    """What a measuring session produced (its files are in ``folder``).

    Attributes
    ----------
    folder : Path
    identification : IdentificationResult
        Its status the first rule the fit broke, or ``ok``.
    procedure : ProcedureResult or None
        This session's procedure (None: a plan that returns none).
    validation : dict
        The validation lines run (``design``, ``calibrated``).
    record : RunRecord
        The run's record, as ``summary.json`` holds it.
    """

    folder: Path
    identification: IdentificationResult
    procedure: ProcedureResult | None
    validation: dict[str, ValidationResult]
    record: RunRecord


def run_session(
    machine: Machine,
    plan: Plan,
    out: str | Path,
    *,
    resume: ResumeState | None = None,
    budget: ErrorBudget | None = None,
    workspace: Workspace | None = None,
    tolerance: float | None = None,
    use: UseConditions | None = None,
    accept: bool = False,
    validate: bool = True,
    progress: Callable[[str], None] | None = None,
    record: dict[str, object] | None = None,
    kind: str = "driver",
    evaluate: Callable[[IdentificationResult, Measurements], Evaluation | None] | None = None,
    virtual: VirtualRun | None = None,
    started: float | None = None,
    wall: dict[str, float] | None = None,
    report: bool = True,
) -> SessionResult:
    """Measure ``plan`` on a machine behind the hardware protocol, identify, and fill the run folder.

    Writes ``design/`` (unless there), ``settings.json`` (``record``: what ran), ``measurements.csv``
    and ``outcomes.csv`` (each row as it is measured: nothing measured is lost if the link goes;
    appended to when resuming), ``calibrated.toml`` when accepted (or refused but solved and
    ``accept``), ``identification.json``, ``validation.json``, ``report.md`` (``report``) and
    ``summary.json``, last. ``resume``: what the run's earlier sessions left
    (:meth:`ResumeState.read`): their rows are kept and their configurations, and those they
    skipped, not visited again; the fit takes the rows of every session. ``validate``: run the
    validation line where the plan has one. ``evaluate``, given by a virtual run: what the truth
    says of the solved fit (the record's evaluation), run after the validation line. ``kind``
    and ``virtual``: what the record says ran. ``started`` (``time.perf_counter()``) and
    ``wall`` (phase → s, filled in place): the run's clock, where it began before the session.
    """
    started = time.perf_counter() if started is None else started
    wall = {} if wall is None else wall
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / DESIGN_FOLDER / DESIGN_FILE).is_file():
        plan.keep(folder / DESIGN_FOLDER)
    settings = dict(record or {})
    if plan.line_setup is None:
        settings.pop("validation", None)  # no line to run
    write_text_atomic(folder / SETTINGS_FILE, json_text(settings))
    say = progress or (lambda line: None)
    resume = resume or ResumeState.empty()

    tick = time.perf_counter()
    procedure = plan.measure(machine, folder, resume, say)
    clock = machine.clock()  # None: a controller that keeps no machine time
    wall["simulation"] = time.perf_counter() - tick

    tick = time.perf_counter()
    path = folder / MEASUREMENTS_FILE
    measurements = read_measurements(path)  # once: the identification, the record and the report use it
    data = plan.read(folder, measurements)
    say(f"identifying over {len(measurements)} accepted configurations")
    identification = identify(
        plan.model,
        data,
        setup=plan.references,
        travel=plan.travel,
        budget=budget,
        source=plan.source(path),
        workspace=workspace,
        tolerance=tolerance,
        use=use,
    )
    wall["identification"] = time.perf_counter() - tick
    say(f"identification: {identification.status.label}: {identification.message}")
    taken = accepted(identification, accept)

    tick = time.perf_counter()
    lines: dict[str, ValidationResult] = {}
    if validate and plan.line_setup is not None:
        calibrated = " and the calibrated one" if taken else ""
        say(f"validation line (paper Fig. 10): commanded with the design model{calibrated}")
        on = {"reference": plan.line_reference}
        lines["design"] = validation_line(machine, plan.model, plan.line_setup, **on)
        if taken:
            lines["calibrated"] = validation_line(machine, identification.geometry, plan.line_setup, **on)
    wall["validation"] = time.perf_counter() - tick
    evaluation = evaluate(identification, measurements) if evaluate is not None else None

    virtual = virtual or VirtualRun()
    run = RunRecord(
        kind=kind,
        settings=RunSettings.from_json(settings),
        profile=virtual.profile,
        condition_number=plan.condition_number,
        procedure=procedure_record(plan, folder, procedure, len(measurements)),
        identification=IdentificationRecord.of(identification, taken),
        validation=ValidationRecord.of(lines),
        evaluation=evaluation,
        setup=plan.setup_record(identification, clock, virtual.testbed, virtual.recording),
    )
    # the results beside the record (summary.json is written last, once every phase is timed)
    if taken:
        write_text_atomic(folder / CALIBRATED_FILE, calibrated_text(identification))
    save_identification(folder, identification)
    save_validation(folder, lines)
    try:
        if report:
            from calib.run.report import write_report

            tick = time.perf_counter()
            say("report and plots")
            write_report(folder, record=run, measurements=measurements, design=plan.design)
            wall["report"] = time.perf_counter() - tick
    finally:  # a report that fails leaves the run's results whole: summary.json is written once, last, timed
        run = dataclasses.replace(run, timings=Timings(wall_s=time.perf_counter() - started, wall_split_s=dict(wall)))
        run.save(folder)
    return SessionResult(folder, identification, procedure, lines, run)
