"""A measuring session on any machine behind the hardware protocol, and the run folder it fills.

This is the controller's workflow for a real machine (``hexcal commission
--driver …``): visit a design's configurations with the procedure, identify,
run the validation line, and keep everything in a run folder. The virtual lab
(``testbed.lab.commission``) runs the same :func:`measure` on the virtual machine
and writes the same files, plus what only a virtual run knows (its truth).

Files of a run folder (conventions §13, named by :mod:`calib.run.layout`):
``design/``, ``settings.json``, ``measurements.csv`` and ``outcomes.csv``
(appended to when resuming), ``calibrated.toml`` (only for an accepted
identification), ``summary.json``, ``identification.json``, ``validation.json``.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import textwrap
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from calib import defaults
from calib.acquisition.hardware import Machine, SetupMachine
from calib.acquisition.measurements import MeasurementError, Measurements, MeasurementWriter, read_measurements
from calib.acquisition.setup_measurements import SetupData, read_setup_measurements
from calib.checks.validation import ValidationResult, validation_line
from calib.design.folder import DESIGN_FILE, save_design
from calib.design.mixed import SavedSetupDesign
from calib.design.record import Design
from calib.estimation.identification import identify
from calib.estimation.observability import structural_gauge_of
from calib.estimation.reference_equations import unknown_unit
from calib.estimation.result import IdentificationResult, IdentificationStatus
from calib.estimation.setup_fit import SETUP_CAVEAT, SetupFit, identify_setup, setup_verdict
from calib.files import json_text, make_folder_atomic, write_text_atomic
from calib.machine.geometry import Geometry
from calib.machine.workspace import Workspace
from calib.run.layout import (
    CALIBRATED_FILE,
    DESIGN_FOLDER,
    MEASUREMENTS_FILE,
    OUTCOMES_FILE,
    SETTINGS_FILE,
)
from calib.run.procedure import (
    OutcomeLog,
    ProcedureResult,
    ProcedureSettings,
    read_skipped,
    run_procedure,
)
from calib.run.record import (
    Evaluation,
    IdentificationRecord,
    ProcedureRecord,
    RunRecord,
    SetupRecord,
    Timings,
    ValidationRecord,
    save_identification,
    save_validation,
)
from calib.run.report import write_setup_report
from calib.run.setup_procedure import run_setup_procedure
from calib.setup.budget import ErrorBudget


@dataclasses.dataclass(frozen=True)
class ResumeState:
    """What an earlier session of a run left: accepted rows and skipped configurations.

    Attributes
    ----------
    done : dict
        (plane, config) → the accepted row's readings, mm.
    skipped : dict
        (plane, config) → why it was skipped.
    notes : tuple of str
        What reading the measurement file noted (a cut last row).
    touch_offs : dict
        plane → the encoder readings (6,) mm of its recorded touch-off: a resumed session checks its
        indicators there (:func:`calib.run.procedure.run_procedure`).
    last_time : float, s, or None
        The last machine time recorded: the next session's times continue from it.
    """

    done: dict[tuple[int, int], np.ndarray]
    skipped: dict[tuple[int, int], str]
    notes: tuple[str, ...]
    touch_offs: dict[int, np.ndarray] = dataclasses.field(default_factory=dict)
    last_time: float | None = None

    @classmethod
    def empty(cls) -> ResumeState:
        return cls({}, {}, ())

    @classmethod
    def read(cls, folder: Path, *, retry_skipped: bool = False) -> ResumeState:
        """The state of the run in ``folder`` (nothing if it has not measured yet)."""
        path = folder / MEASUREMENTS_FILE
        if not path.exists():
            return cls.empty()
        try:
            previous = read_measurements(path)
        except ValueError as error:
            raise MeasurementError(f"--resume: {error}") from None
        done = {(int(p), int(c)): r for p, c, r in zip(previous.plane, previous.config, previous.readings, strict=True)}
        skipped = {} if retry_skipped else read_skipped(folder / OUTCOMES_FILE)
        touch_offs = {
            int(p): dq for p, c, dq in zip(previous.plane, previous.config, previous.dq, strict=True) if int(c) == 0
        }
        last = float(np.max(previous.time)) if previous.time is not None and len(previous) else None
        return cls(done, {k: v for k, v in skipped.items() if k not in done}, previous.notes, touch_offs, last)

    def describe(self) -> str:
        text = f"resuming: {len(self.done)} accepted configuration(s) kept"
        if self.skipped:
            text += f", {len(self.skipped)} skipped earlier not tried again (--retry-skipped tries them)"
        return text


def resume_hint(folder: Path, command: str = "hexcal commission") -> str:
    """How to continue a stopped run."""
    return f"every accepted row is in {folder / MEASUREMENTS_FILE}; continue with: {command} --out {folder} --resume"


def measure(
    machine: Machine,
    design: Design,
    folder: Path,
    *,
    settings: ProcedureSettings | None = None,
    resume: ResumeState | None = None,
    progress: Callable[[str], None] | None = None,
) -> ProcedureResult:
    """Run the procedure into ``folder``'s measurement file and outcome log (appending when resuming)."""
    resume = resume or ResumeState.empty()
    appending = bool(resume.done or resume.skipped)
    with (
        MeasurementWriter(
            folder / MEASUREMENTS_FILE, design.operator.n_equations, resume=appending, time=True
        ) as writer,
        OutcomeLog(folder / OUTCOMES_FILE, resume=appending) as log,
    ):
        return run_procedure(
            machine,
            design,
            writer,
            settings,
            progress=progress,
            done=resume.done,
            skipped=resume.skipped,
            log=log,
            touch_offs=resume.touch_offs,
            after=resume.last_time,
        )


def procedure_record(
    design: Design, folder: Path, procedure: ProcedureResult, measurements: Measurements | None = None
) -> ProcedureRecord:
    """Counts over the whole measurement file (every session), rounds of this session.

    ``measurements``: the run's measurement file as already read (default: read here).
    """
    rounds = procedure.rounds()
    measurements = read_measurements(folder / MEASUREMENTS_FILE) if measurements is None else measurements
    return ProcedureRecord(
        planned=int(design.plane_of.size),
        accepted=len(measurements),
        skipped=len(read_skipped(folder / OUTCOMES_FILE)),
        approach=procedure.approach,
        correction_rounds={str(k): int(v) for k, v in zip(*np.unique(rounds, return_counts=True), strict=True)},
    )


def accepted(identification: IdentificationResult, accept: bool = False) -> bool:
    """Whether the run writes ``calibrated.toml``: the fit is ``ok``, or refused but solved and ``accept`` asked."""
    return identification.success or (accept and identification.geometry is not None)


def machine_file_with_verdict(geometry: Geometry, status: IdentificationStatus, message: str) -> str:
    """``calibrated.toml``: the machine file, headed by the verdict when the fit was refused (``--accept``)."""
    text = geometry.to_toml()
    if status is IdentificationStatus.OK:
        return text
    header = f"# REFUSED: {status.label} — written because --accept was given.\n" + "".join(
        f"# {line}\n" for line in textwrap.wrap(message, 100)
    )
    return header + text


def calibrated_text(identification: IdentificationResult) -> str:
    """``calibrated.toml`` of a plate's identification (:func:`machine_file_with_verdict`)."""
    return machine_file_with_verdict(identification.geometry, identification.status, identification.message)


def write_results(
    folder: Path,
    record: RunRecord,
    identification: IdentificationResult,
    validation: dict[str, ValidationResult],
    accept: bool = False,
    *,
    summary: bool = True,
) -> None:
    """The run's results, as files: ``calibrated.toml`` (if accepted) and the record's three JSON files.

    ``summary``: write ``summary.json`` too (a run that writes it later, once its last phase is timed, says no).
    """
    if accepted(identification, accept):
        write_text_atomic(folder / CALIBRATED_FILE, calibrated_text(identification))
    save_identification(folder, identification)
    save_validation(folder, validation)
    if summary:
        record.save(folder)


def run_with_driver(
    machine: Machine,
    design: Design,
    out: str | Path,
    *,
    resume: ResumeState | None = None,
    settings: ProcedureSettings | None = None,
    budget: ErrorBudget | None = None,
    workspace: Workspace | None = None,
    tolerance: float | None = None,
    accept: bool = False,
    validate: bool = True,
    progress: Callable[[str], None] | None = None,
    record: dict[str, object] | None = None,
) -> RunRecord:
    """Commission a machine behind a driver (real, served, or an operator): no truth, honest numbers only.

    Writes ``design/`` and ``settings.json`` (``record``: what ran), ``measurements.csv``
    and ``outcomes.csv`` (appended to when resuming), ``calibrated.toml`` for a
    successful identification, ``summary.json``, ``identification.json`` and
    ``validation.json``; returns the run's record.
    """
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / DESIGN_FOLDER / DESIGN_FILE).is_file():
        save_design(design, folder / DESIGN_FOLDER)
    record = dict(record or {})
    write_text_atomic(folder / SETTINGS_FILE, json.dumps(record, indent=2) + "\n")
    procedure = measure(machine, design, folder, settings=settings, resume=resume, progress=progress)
    path = folder / MEASUREMENTS_FILE
    measurements = read_measurements(path)  # once: the identification and the record's counts
    identification = identify(
        design.machine,
        measurements,
        travel=design.setup.indicator_travel,
        budget=budget,
        source=str(path),
        workspace=workspace,
        tolerance=tolerance,
    )
    lines: dict[str, ValidationResult] = {}
    if accepted(identification, accept) and validate:
        for label, model in (("design", design.machine), ("calibrated", identification.geometry)):
            lines[label] = validation_line(machine, model, design.setup)
    run = RunRecord(
        kind="driver",
        settings=record,
        condition_number=design.indices().condition_number,
        procedure=procedure_record(design, folder, procedure, measurements),
        identification=IdentificationRecord.of(identification, accepted(identification, accept)),
        validation=ValidationRecord.of(lines),
        timings=Timings(wall_s=identification.wall),
    )
    write_results(folder, run, identification, lines, accept)
    return run


# ---------------------------------------------------------------------- a set-up's session
@dataclasses.dataclass(frozen=True)
class SetupSessionResult:
    """What a set-up's measuring session produced (its files are in ``folder``).

    Attributes
    ----------
    folder : Path
    fit : SetupFit
    status : IdentificationStatus
        The first rule the fit broke, or ``ok`` (:func:`calib.estimation.setup_fit.setup_verdict`).
    message : str
    accepted : bool
        Whether ``calibrated.toml`` was written.
    data : SetupData
        What was measured, by every session of the run (the measurement file, read once).
    kept : int
        Rows of earlier sessions (a resumed run): ``data``'s first ``kept`` rows.
    record : RunRecord
        The run's record, as ``summary.json`` holds it.
    """

    folder: Path
    fit: SetupFit
    status: IdentificationStatus
    message: str
    accepted: bool
    data: SetupData
    record: RunRecord
    kept: int = 0

    @property
    def summary(self) -> dict[str, object]:
        """``summary.json`` as written (strict JSON: null, not NaN)."""
        return json.loads(self.record.to_json())


@dataclasses.dataclass(frozen=True)
class VirtualSetupRun:
    """What only a virtual set-up run knows: its testbed (``twin``, ``physics``), profile and recording file."""

    testbed: str | None = None
    profile: str | None = None
    recording: str | None = None


def setup_calibrated_text(fit: SetupFit, status: IdentificationStatus, message: str) -> str:
    """``calibrated.toml`` of a set-up's fit (:func:`machine_file_with_verdict`)."""
    return machine_file_with_verdict(fit.geometry, status, message)


def run_setup_session(
    machine: SetupMachine,
    design: SavedSetupDesign,
    out: str | Path,
    *,
    budget: ErrorBudget,
    workspace: Workspace,
    tolerance: float,
    accept: bool = False,
    travel: float | None = None,
    record: dict[str, object] | None = None,
    progress: Callable[[str], None] | None = None,
    truth: Callable[[SetupFit], dict[str, float] | None] | None = None,
    kind: str = "setup-driver",
    virtual: VirtualSetupRun | None = None,
    started: float | None = None,
    resume: ResumeState | None = None,
) -> SetupSessionResult:
    """Measure a set-up design on a machine behind the hardware protocol, identify, and fill the run folder.

    Writes ``design/`` (a copy of the design folder, unless there), ``settings.json``
    (``record``: what ran), ``measurements.csv`` (each row as it is measured: nothing
    measured is lost if the link goes), ``calibrated.toml`` when accepted,
    ``summary.json`` and ``report.md``. ``truth``, given by a virtual run, returns the
    true accuracy statistics of a solved fit (the summary's ``accuracy.true``); ``virtual`` says what
    only a virtual run knows (its testbed, profile and recording). ``resume``: what the run's earlier
    sessions left (:meth:`ResumeState.read`): their rows are kept and their configurations, and
    those they skipped, not visited again; the fit takes the rows of every session.
    """
    started = time.monotonic() if started is None else started
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / DESIGN_FOLDER / DESIGN_FILE).is_file():
        make_folder_atomic(
            folder / DESIGN_FOLDER, lambda staging: shutil.copytree(design.folder, staging, dirs_exist_ok=True)
        )
    record = {key: value for key, value in (record or {}).items() if key != "validation"}  # a set-up has no line
    write_text_atomic(folder / SETTINGS_FILE, json_text(record))
    setup, model = design.setup, design.machine
    say = progress or (lambda line: None)
    say(f"measuring {len(design.rows.poses)} configurations over {len(setup.touches)} touches of set-up {setup.name}")
    resume = resume or ResumeState.empty()
    appending = bool(resume.done or resume.skipped)
    with (
        MeasurementWriter(folder / MEASUREMENTS_FILE, 1, time=True, setup=True, resume=appending) as writer,
        OutcomeLog(folder / OUTCOMES_FILE, resume=appending) as log,
    ):
        run_setup_procedure(
            machine,
            model,
            setup,
            design.rows,
            writer,
            travel=travel,
            progress=say,
            done=resume.done,
            skipped=resume.skipped,
            log=log,
            after=resume.last_time,
        )
    travel = defaults.SENSING.indicator_travel if travel is None else float(travel)
    data = read_setup_measurements(folder / MEASUREMENTS_FILE, setup, travel)  # every session's rows, read once
    clock = machine.clock()  # None: a controller that keeps no machine time
    machine_time = None if clock is None else float(clock)
    say(f"identifying over {len(data.dq)} readings")
    fit = identify_setup(model, setup, data, budget=budget, workspace=workspace)
    status, message = setup_verdict(fit, tolerance)
    taken = fit.geometry is not None and (status is IdentificationStatus.OK or accept)
    if taken:
        write_text_atomic(folder / CALIBRATED_FILE, setup_calibrated_text(fit, status, message))
    true = truth(fit) if truth is not None and fit.geometry is not None else None
    sigma = (
        np.sqrt(np.clip(np.diag(fit.covariance), 0.0, None)) if fit.covariance.size else np.full(len(fit.names), np.nan)
    )
    virtual = virtual or VirtualSetupRun()
    run_record = RunRecord(
        kind=kind,
        settings=record,
        condition_number=design.condition_number,
        procedure=ProcedureRecord(
            planned=len(design.rows.poses),
            accepted=len(data.dq),
            skipped=len(read_skipped(folder / OUTCOMES_FILE)),
            approach="unidirectional",  # a set-up's configurations are approached one way
            correction_rounds={},
        ),
        identification=IdentificationRecord.of_setup(
            fit,
            status,
            message,
            setup=setup.name,
            gauge=structural_gauge_of(model),
            workspace=workspace,
            tolerance=tolerance,
            accepted=taken,
        ),
        validation=ValidationRecord(),  # a set-up has no validation line yet
        evaluation=Evaluation(accuracy_true=dict(true)) if true is not None else None,
        timings=Timings(time.monotonic() - started),
        profile=virtual.profile,
        setup=SetupRecord(
            setup=setup.name,
            setup_source=design.source,
            machine=model.name,
            caveat=SETUP_CAVEAT,
            standard_errors=dict(zip(fit.names, sigma.tolist(), strict=True)),
            units={name: unknown_unit(name) for name in fit.names},
            machine_time_s=machine_time,
            testbed=virtual.testbed,
            recording=virtual.recording,
        ),
    )
    run_record.save(folder)
    write_setup_report(folder)
    return SetupSessionResult(folder, fit, status, message, taken, data, run_record, len(resume.done))
