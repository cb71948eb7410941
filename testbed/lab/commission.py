"""A virtual commissioning run, end to end: design → procedure → identification → validation → report.

This is the main job (``hexcal commission``): the controller's session
(:mod:`calib.run.session`) on the virtual machine, plus what only a virtual run
knows — its true machine, and the calibration's errors against it. Every run
writes a folder a user can keep and re-run from (conventions §13): ``design/``,
``truth.toml``, ``settings.json`` (everything needed to repeat the run exactly),
``measurements.csv`` and ``outcomes.csv`` (written as the run goes),
``calibrated.toml`` (only for a successful identification), ``summary.json``,
``identification.json``, ``validation.json``, ``report.md`` with PNG plots, and
``run.rrd`` (the rerun recording) and ``recording-id`` (its id, shared by every session of the run).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from calib import defaults
from calib.acquisition.measurements import Measurements, MeasurementWriter, read_measurements
from calib.checks.ballbar import DEFAULT_POINTS
from calib.checks.validation import ValidationResult, workspace_moves
from calib.design import Design, cached_design
from calib.design.folder import load_design, save_design
from calib.design.mixed import SavedSetupDesign, cached_setup_design, load_setup_design, save_setup_design
from calib.errors import HexcalError
from calib.estimation.identification import identify
from calib.estimation.result import IdentificationResult
from calib.estimation.setup_fit import assess_setup
from calib.files import json_text, write_text_atomic
from calib.machine.geometry import Geometry
from calib.machine.workspace import Workspace
from calib.run.layout import (
    ACCURACY_FILE,
    DESIGN_FOLDER,
    MEASUREMENTS_FILE,
    PROFILE_FILE,
    RECORDING_FILE,
    TRUTH_FILE,
)
from calib.run.plan import Plan, PlatePlan, SetupPlan
from calib.run.procedure import ProcedureResult, ProcedureSettings, run_procedure
from calib.run.record import Evaluation, RunRecord
from calib.run.resume import ResumeState
from calib.run.session import VirtualRun, run_session
from calib.setup.budget import ErrorBudget
from calib.setup.constraints import DEFAULT_CONSTRAINT, ConstraintOperator
from calib.setup.references import PLATE_CONSTRAINTS, ReferenceSetup

from ..emulation import HardwareOptions
from ..imperfections import Imperfections
from ..machine import VirtualMachine
from ..profiles import DEFAULT_PROFILE, Profile, resolved_toml
from ..truth import draw_true_machine
from .ballbar import PHYSICS_POINTS, VirtualBallbar, ballbar_check, commanding_models
from .evaluation import evaluate, express_in_gauge, true_displacement_errors, volume_check, with_extending_lag
from .references import SetupBench, draw_true_references

logger = logging.getLogger(__name__)

#: Configurations per plane by default: the paper's simulation (180 equations either way).
DEFAULT_PER_PLANE = {"C1": 60, "C3": 20}


@dataclasses.dataclass(frozen=True)
class CommissionSettings:
    """Everything that makes a virtual commissioning run (saved as ``settings.json``).

    Defaults: the embedded ``pmc-design``, a true machine drawn around it with the
    paper's errors and the ``precision`` profile of imperfections, C1 on 3
    planes, the physics testbed, the default sensing (:mod:`calib.defaults`:
    5 µm table, 1 µm indicators, ±2 µm acceptance), the paper's approach.
    ``ideal``: the ``ideal`` profile and exact sensing. ``backlash`` (mm), when
    given, overrides the profile's lost motion on every leg, as a
    ``profile_overrides`` entry ``"table.key": value`` overrides that key.
    ``compare_approaches``: also measure the paper's and the unidirectional
    approach on the kinematic twin for the report (:func:`compare_approaches`;
    off by default: it measures the run twice more).
    """

    machine: str = "pmc-design"
    constraint: str = DEFAULT_CONSTRAINT
    planes: int = 3
    per_plane: int | None = None
    seed: int = 0
    physics: bool = True
    profile: str = DEFAULT_PROFILE
    profile_overrides: dict[str, float | bool] = dataclasses.field(default_factory=dict)
    backlash: float | None = None
    ideal: bool = False
    approach: str = "paper"
    recording: bool = True
    design: str | None = None
    design_seed: int = 0
    offset_error: float = 5.0
    other_error: float = 3.0
    indicator_noise: float = defaults.default("indicator_noise")
    indicator_resolution: float = defaults.default("indicator_resolution")
    flatness: float = defaults.default("flatness")
    tolerance: float = defaults.default("tolerance")
    lead_ppm: float = defaults.default("lead_ppm")
    lead_periodic: float = defaults.default("lead_periodic")
    thermal_drift: float = defaults.default("thermal_drift")
    workspace: tuple[float, ...] | None = None
    accept: bool = False
    setup: str | None = None
    compare_approaches: bool = False

    def __post_init__(self) -> None:
        ConstraintOperator.from_name(self.constraint)
        if self.setup in PLATE_CONSTRAINTS:  # the plate is its constraint's run: settings.json says it one way
            constraint = PLATE_CONSTRAINTS[self.setup]
            if self.constraint.upper() not in (constraint, DEFAULT_CONSTRAINT):
                raise HexcalError(f"setup {self.setup!r} is constraint {constraint}, not {self.constraint}")
            object.__setattr__(self, "constraint", constraint)
            object.__setattr__(self, "setup", None)
        ProcedureSettings(approach=self.approach)
        if self.planes < 1:
            raise HexcalError(f"planes: expected at least 1, got {self.planes}")
        if self.per_plane is not None and self.per_plane < 2:
            raise HexcalError(f"per_plane: expected at least 2, got {self.per_plane}")
        if self.backlash is not None and not self.backlash >= 0.0:
            raise HexcalError(f"backlash: expected ≥ 0 mm, got {self.backlash}")
        if not self.tolerance > 0.0:
            raise HexcalError(f"tolerance: expected > 0 mm, got {self.tolerance}")
        if not (self.lead_ppm >= 0.0 and self.lead_periodic >= 0.0 and self.thermal_drift >= 0.0):
            raise HexcalError(
                f"lead_ppm, lead_periodic, thermal_drift: expected ≥ 0, got {self.lead_ppm}, {self.lead_periodic}, "
                f"{self.thermal_drift}"
            )
        self.accuracy_workspace()  # a workspace that cannot be used is an error now
        if self.ideal and self.profile not in (DEFAULT_PROFILE, "ideal"):
            raise HexcalError(f"ideal: the ideal profile and sensing; it excludes the profile {self.profile!r}")
        if self.setup and self.compare_approaches:
            raise HexcalError("compare_approaches: it compares the plate's two approaches; a set-up approaches one way")
        if self.ideal and self.compare_approaches:
            raise HexcalError("compare_approaches: an ideal run has no backlash, so both approaches measure alike")

    def imperfection_profile(self) -> Profile:
        """The profile of the run's machine, with the run's overrides (``ideal``: the ideal one)."""
        profile = Profile.load("ideal" if self.ideal else self.profile)
        overrides = dict(self.profile_overrides)
        if self.backlash is not None and not self.ideal:
            overrides["backlash.lost_motion_um"] = self.backlash * 1e3
        return profile.with_overrides(overrides)

    def imperfections(self) -> Imperfections:
        """The run's machine's imperfections: its profile resolved with the run's seed."""
        return self.imperfection_profile().resolve(self.seed)

    def accuracy_workspace(self) -> Workspace:
        """Where the accuracy is claimed: ``workspace`` (HX, HY, HZ[, TILT], mm and rad) or the default."""
        if self.workspace is None:
            return Workspace()
        values = tuple(float(v) for v in self.workspace)
        if len(values) not in (3, 4):
            raise HexcalError(f"workspace: expected HX, HY, HZ[, TILT], got {list(values)}")
        return Workspace(values[:3], values[3]) if len(values) == 4 else Workspace(values)

    @property
    def declared_lost_motion(self) -> float:
        """The lost motion the controller is told, mm: the option's, or the default sensing's (none when ideal)."""
        if self.ideal:
            return 0.0
        return defaults.sensing().lost_motion if self.backlash is None else self.backlash

    @property
    def configurations_per_plane(self) -> int:
        return self.per_plane or DEFAULT_PER_PLANE[self.constraint.upper()]

    def to_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self)

    def digest(self) -> str:
        """A short digest of the settings: runs that differ in anything have different digests."""
        text = json.dumps(self.to_dict(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def describe(self) -> str:
        """A one-line name of the run: seed, testbed, set-up and design."""
        testbed = "physics" if self.physics else "twin"
        design = f"{self.constraint} {self.planes} × {self.configurations_per_plane}"
        if self.setup:
            design = f"set-up {self.setup}"
        return f"seed {self.seed} · {testbed} · {design} · {self.profile}"


@dataclasses.dataclass(frozen=True)
class CommissionResult:
    """What a run produced (the files are in ``folder``)."""

    folder: Path
    settings: CommissionSettings
    design: Design | SavedSetupDesign
    truth: Geometry
    procedure: ProcedureResult | None
    identification: IdentificationResult
    validation: dict[str, ValidationResult]
    record: RunRecord

    @property
    def summary(self) -> dict[str, object]:
        """``summary.json`` as a dictionary."""
        return self.record.to_summary()


class RunTimeout(RuntimeError):
    """A run went past its deadline (checked between configurations)."""


def hardware_options(settings: CommissionSettings) -> HardwareOptions:
    """The virtual sensing hardware of ``settings``."""
    if settings.ideal:
        return HardwareOptions.ideal()
    return HardwareOptions(
        indicator_noise=settings.indicator_noise,
        indicator_resolution=settings.indicator_resolution,
        flatness=settings.flatness,
    )


def error_budget(settings: CommissionSettings, options: HardwareOptions) -> ErrorBudget:
    """What the controller believes: the sensing as specified, the lost motion as declared (not the truth's)."""
    # a set-up's statement counts the declared lost motion, as `identify --setup` does from the run's file
    lost = settings.declared_lost_motion if settings.approach == "paper" or settings.setup else 0.0
    return ErrorBudget(
        indicator_noise=options.indicator_noise,
        indicator_resolution=options.indicator_resolution,
        flatness=options.flatness,
        encoder_resolution=options.encoder_resolution,
        lost_motion=lost,
        lead_ppm=0.0 if settings.ideal else settings.lead_ppm,
        lead_periodic=0.0 if settings.ideal else settings.lead_periodic,  # ideal: exact screws
        thermal_drift=0.0 if settings.ideal else settings.thermal_drift,  # ideal: no heat
    )


def true_machine(settings: CommissionSettings, model: Geometry, workspace: np.ndarray | None = None) -> Geometry:
    """The run's true machine: drawn around ``model`` with the run's seed, assembling over ``workspace`` too."""
    return draw_true_machine(model, settings.seed, settings.offset_error, settings.other_error, workspace=workspace)


def recording_id(settings: CommissionSettings, recording: Path) -> str:
    """The id of the run's recording ``recording``: its run folder's (:func:`testbed.recording.run_recording_id`).

    rerun merges recordings that share an id: no two runs share one, and every session of a resumed
    run joins it. The settings do not enter it: a resumed session may change some (``--tolerance-um``)
    and is still the same run.
    """
    from ..recording import run_recording_id

    return run_recording_id(Path(recording).parent)


def virtual_machine(
    settings: CommissionSettings,
    model: Geometry,
    recording: Path | None = None,
    truth: Geometry | None = None,
    imperfections: Imperfections | None = None,
):
    """The virtual PMC of ``settings``: ``truth``, or its true machine drawn around ``model`` with the run's seed,
    with ``imperfections``, or its profile's resolved with the run's seed."""
    truth = truth if truth is not None else true_machine(settings, model)
    imperfections = imperfections if imperfections is not None else settings.imperfections()
    recorder = None
    if recording is not None:
        from ..recording import Recorder

        recorder = Recorder(
            recording,
            recording_id=recording_id(settings, recording),
            name=f"hexcal commission {settings.describe()} ({recording.name})",
        )
    if settings.physics:
        from ..physics import PhysicsMachine as kind
    else:
        from ..twin import KinematicTwin as kind
    return kind(truth, hardware_options(settings), rng=settings.seed, recorder=recorder, imperfections=imperfections)


def resolve_design(settings: CommissionSettings, progress: Callable[[str], None] | None = None) -> Design:
    """The run's design: the folder ``settings.design`` names, or the cached one for its settings."""
    if settings.design:
        return load_design(settings.design)
    model = Geometry.load(settings.machine)
    operator = ConstraintOperator.from_name(settings.constraint)
    return cached_design(
        model, operator.name, settings.planes, settings.configurations_per_plane, settings.design_seed, progress
    )


def design_settings(design: Design) -> dict[str, object]:
    """The settings a design fixes: its constraint, planes and configurations per plane."""
    counts = np.bincount(design.plane_of, minlength=len(design.planes))
    return {"constraint": design.operator.name, "planes": len(design.planes), "per_plane": int(counts.max())}


def compare_approaches(
    settings: CommissionSettings, design: Design, truth: Geometry, imperfections: Imperfections
) -> list[dict[str, object]]:
    """The paper's and the unidirectional approach on the kinematic twin, same truth and sensing.

    A side study for the report (the twin takes about a second per approach):
    how much each approach's handling of backlash costs.
    """
    from ..twin import KinematicTwin

    options = hardware_options(settings)
    rows = []
    for approach in ("paper", "unidirectional"):
        variant = dataclasses.replace(settings, approach=approach)
        machine = KinematicTwin(truth, options, rng=settings.seed, imperfections=imperfections)
        with tempfile.TemporaryDirectory() as scratch:
            path = Path(scratch) / MEASUREMENTS_FILE
            with MeasurementWriter(path, design.operator.n_equations) as writer:
                procedure = run_procedure(machine, design, writer, ProcedureSettings(approach=approach))
            identification = identify(
                design.machine,
                read_measurements(path),
                travel=options.indicator_travel,
                budget=error_budget(variant, options),
            )
        row: dict[str, object] = {
            "approach": approach,
            "accepted": procedure.accepted,
            "mean_rounds": float(np.mean(procedure.rounds())) if procedure.accepted else None,
            "status": identification.status.label,
            "residual_rms_um": identification.residual_rms * 1e3,
        }
        truth_g = express_in_gauge(
            with_extending_lag(truth, imperfections.backlash.lost_motion), design.machine, identification.gauge
        )
        if identification.success and truth_g is not None:
            errors = identification.values - truth_g.parameters(identification.parameters)
            moves = workspace_moves(design.machine, design.setup)
            row["max_param_error_sigma"] = float(np.abs(errors / identification.standard_errors).max())
            row["displacement_error_um"] = float(
                true_displacement_errors(truth_g, identification.geometry, moves).max() * 1e3
            )
            row["backlash_estimated_um"] = {k: v * 1e3 for k, (v, _) in identification.backlash.items()}
        rows.append(row)
    return rows


def session_recording_path(folder: Path) -> Path:
    """``run.rrd``, or for a resumed session the next free ``run-N.rrd`` (earlier sessions' recordings stay)."""
    path, count = folder / RECORDING_FILE, 1
    while path.exists():
        count += 1
        path = folder / f"run-{count}.rrd"
    return path


def resumed_state(
    folder: Path, truth: Geometry, seed: int, retry_skipped: bool, say: Callable[[str], None]
) -> ResumeState:
    """What a stopped virtual run in ``folder`` left, once its ``truth.toml`` is shown to be ``truth`` (seed ``seed``).

    Says the reading's notes and what is kept; a run made with another true machine cannot be continued.
    """
    if Geometry.load(folder / TRUTH_FILE) != truth:
        raise HexcalError(
            f"--resume {folder}: its truth.toml is not the true machine of seed {seed}; "
            "the run cannot be continued with these settings"
        )
    state = ResumeState.read(folder, retry_skipped=retry_skipped)
    for note in state.notes:
        say(f"warning: {note}")
    say(state.describe())
    return state


def run_plan(
    settings: CommissionSettings,
    folder: Path,
    design: Design | None,
    resume: bool,
    plot: bool,
    say: Callable[[str], None],
) -> tuple[Plan, CommissionSettings]:
    """The run's plan, its design kept in ``folder/design`` (a resumed run's own), and the settings as they ran.

    A plate's design: ``design``, or the one the settings name, or the cached one; its constraint,
    planes and configurations per plane must be the settings' (``settings.json`` records what ran).
    A set-up's: searched once per machine, set-up and seed (cached), with its assessment.
    """
    options = hardware_options(settings)
    if settings.setup:
        if design is not None:
            raise HexcalError("design: a set-up's run designs over its set-up; a plate's design cannot be given")
        if not resume:
            setup, model = ReferenceSetup.load(str(settings.setup)), Geometry.load(settings.machine)
            say(f"designing over set-up {setup.name} on {model.name}")
            found = cached_setup_design(model, setup, str(settings.setup), settings.design_seed, progress=say)
            assessment = assess_setup(
                model,
                setup,
                found.rows,
                budget=error_budget(settings, options),
                workspace=settings.accuracy_workspace(),
            )
            source, seed = str(settings.setup), settings.design_seed
            save_setup_design(found, model, folder / DESIGN_FOLDER, source=source, seed=seed, assessment=assessment)
        return SetupPlan(load_setup_design(folder / DESIGN_FOLDER), travel=options.indicator_travel), settings
    if resume:
        design = load_design(folder / DESIGN_FOLDER)
    elif design is None:
        say(
            f"design: {settings.constraint}, {settings.planes} planes × {settings.configurations_per_plane} "
            f"configurations on {settings.machine}"
        )
        design = resolve_design(settings, say)
    recorded = design_settings(design)
    asked = {
        "constraint": settings.constraint.upper(),
        "planes": settings.planes,
        "per_plane": settings.configurations_per_plane,
    }
    differing = {k: (asked[k], v) for k, v in recorded.items() if asked[k] != v}
    if differing:
        raise HexcalError(
            "settings and design disagree: "
            + ", ".join(f"{k} {given!r} against the design's {ran!r}" for k, (given, ran) in differing.items())
        )
    if not resume:
        save_design(design, folder / DESIGN_FOLDER, plot=plot)
    settings = dataclasses.replace(settings, **recorded)  # settings.json says what ran
    return PlatePlan(design, ProcedureSettings(approach=settings.approach)), settings


def run_commissioning(
    settings: CommissionSettings,
    out: str | Path,
    progress: Callable[[str], None] | None = None,
    *,
    design: Design | None = None,
    report: bool = True,
    deadline: float | None = None,
    resume: bool = False,
    retry_skipped: bool = False,
) -> CommissionResult:
    """Commission a virtual machine with ``settings`` into the folder ``out``: over the plate, or a set-up.

    The controller's session (:func:`calib.run.session.run_session`) on the run's virtual
    machine (a set-up's behind its true references, :class:`testbed.lab.references.SetupBench`),
    then what only a virtual run knows: the calibrated machine over the working volume on the
    same machine restarted cold (``accuracy.true``), the ballbar circles, and for the plate the
    parameters against the truth.

    Parameters
    ----------
    settings : CommissionSettings
        With a design, its constraint, planes and configurations per plane must be
        the design's (:func:`design_settings`): ``settings.json`` records what ran.
    out : path-like
        The run folder.
    progress : callable, optional
        Receives one line per step.
    design : Design, optional
        A plate's design already at hand (a study shares one per cell); default: the one
        ``settings.design`` names, or the cached design for the settings.
    report : bool
        Write ``report.md`` and its plots (the approach comparison is ``settings.compare_approaches``).
    deadline : float, optional
        ``time.monotonic()`` after which the run stops with :class:`RunTimeout`.
    resume : bool
        Continue the run in ``out``: its design, the same true machine (same seed),
        its accepted rows kept, configurations it skipped not tried again unless
        ``retry_skipped``.

    Raises
    ------
    HexcalError
        For settings, a set-up or a machine file that cannot be used (before anything runs).
    RunTimeout
        Past the deadline.
    """
    talk = progress or (lambda line: logger.info(line))

    def say(line: str) -> None:
        if deadline is not None and time.monotonic() > deadline:
            raise RunTimeout("the run went past its time limit")
        talk(line)

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    wall: dict[str, float] = {}
    started = time.perf_counter()
    tick = time.perf_counter()
    plan, settings = run_plan(settings, folder, design, resume, report, say)
    model = plan.model
    wall["design"] = time.perf_counter() - tick

    truth = true_machine(settings, model, plan.design.poses if isinstance(plan, PlatePlan) else None)
    # a resumed run keeps the very machine it measured: its resolved profile.toml
    profile = Profile.load(folder / PROFILE_FILE) if resume else settings.imperfection_profile()
    imperfections = profile.resolve(settings.seed)
    state = resumed_state(folder, truth, settings.seed, retry_skipped, say) if resume else ResumeState.empty()
    if not resume:
        truth.save(folder / TRUTH_FILE)
        write_text_atomic(folder / PROFILE_FILE, resolved_toml(imperfections, profile))
    options = hardware_options(settings)
    recording = session_recording_path(folder) if settings.recording else None
    machine = virtual_machine(settings, model, recording, truth, imperfections)
    lost = imperfections.backlash.lost_motion

    def cold() -> VirtualMachine:
        """The run's one machine, restarted for a check: what a new machine of the run would be, not rebuilt."""
        machine.restart()
        return machine

    def evaluate_run(identification: IdentificationResult, measurements: Measurements) -> Evaluation:
        """What the truth says of the fit: the working volume, the ballbar, the plate's parameters."""
        if machine.recorder is not None and measurements.time is not None:  # this session's rows
            machine.recorder.mark_configurations(measurements.time[len(state.done) :], first=len(state.done))
        tick = time.perf_counter()
        comparison = None
        if settings.compare_approaches:
            say("approach comparison on the kinematic twin (the paper's and the unidirectional)")
            comparison = compare_approaches(settings, plan.design, truth, imperfections)
        if identification.geometry is not None:
            say("accuracy over the working volume: the calibrated machine against the virtual truth")
        volume = volume_check(truth, model, identification, lost, cold)
        if volume is not None:
            write_text_atomic(folder / ACCURACY_FILE, json_text(volume.to_dict(), indent=None))
        wall["evaluation"] = time.perf_counter() - tick
        tick = time.perf_counter()
        say("ballbar circles (ISO 230-4) in XY, YZ and ZX, both directions")
        leads = identification.lead_ppm()
        ballbar = ballbar_check(
            truth,
            commanding_models(truth, model, identification),
            cold,
            folder,
            VirtualBallbar.exact() if settings.ideal else VirtualBallbar(),
            rng=settings.seed,
            points=PHYSICS_POINTS if settings.physics else DEFAULT_POINTS,
            leads=None if leads is None else leads[0] * 1e-6,
        )
        wall["ballbar"] = time.perf_counter() - tick
        if isinstance(plan, SetupPlan):  # its parameters are the set-up's unknowns: the truth holds the machine's
            summary, accuracy = (volume.summary(), volume.accuracy()) if volume is not None else (None, None)
            return Evaluation(tool_point_error_um=summary, accuracy_true=accuracy, ballbar=ballbar)
        tick = time.perf_counter()
        evaluation = evaluate(truth, plan.design, identification, lost, comparison, volume, ballbar)
        wall["evaluation"] += time.perf_counter() - tick
        return evaluation

    bench = machine
    if isinstance(plan, SetupPlan):  # the set-up's true references, placed by the operator, read by the indicators
        references = draw_true_references(plan.references, model, truth, settings.seed)
        noise, resolution = options.indicator_noise, options.indicator_resolution
        bench = SetupBench(machine, references, noise, resolution, options.indicator_travel, rng=settings.seed)
    say(
        f"procedure on the {'physics testbed' if settings.physics else 'kinematic twin'} "
        f"({'ideal' if settings.ideal else 'paper sensing'}, profile {imperfections.name}, "
        + (f"set-up {plan.references.name})" if isinstance(plan, SetupPlan) else f"{settings.approach} approach)")
    )
    try:
        session = run_session(
            bench,
            plan,
            folder,
            resume=state,
            budget=error_budget(settings, options),
            workspace=settings.accuracy_workspace(),
            tolerance=settings.tolerance,
            accept=settings.accept,
            progress=say,
            record=settings.to_dict(),
            kind="setup-commission" if isinstance(plan, SetupPlan) else "virtual",
            evaluate=evaluate_run,
            virtual=VirtualRun(
                testbed="physics" if settings.physics else "twin",
                profile=imperfections.name,
                recording=recording.name if recording is not None else None,
            ),
            started=started,
            wall=wall,
            report=report,
        )
    finally:
        machine.close()
    return CommissionResult(
        folder,
        settings,
        plan.design,
        truth,
        session.procedure,
        session.identification,
        session.validation,
        session.record,
    )
