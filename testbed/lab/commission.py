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
import itertools
import logging
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from calib import defaults
from calib.acquisition.measurements import Measurements, MeasurementWriter, read_measurements
from calib.checks.ballbar import DEFAULT_POINTS
from calib.checks.validation import ValidationResult
from calib.design import Design, cached_design
from calib.design.folder import load_design, save_design
from calib.design.mixed import SavedSetupDesign, cached_setup_design, load_setup_design, save_setup_design
from calib.errors import HexcalError
from calib.estimation.identification import identify
from calib.estimation.result import IdentificationResult
from calib.estimation.setup_fit import assess_setup
from calib.estimation.use import TOOL_LENGTH, WORKING_PERIOD_H, UseConditions
from calib.files import json_text, write_text_atomic
from calib.machine.geometry import Geometry
from calib.machine.workspace import Workspace
from calib.run.layout import ACCURACY_FILE, DESIGN_FOLDER, MEASUREMENTS_FILE, PROFILE_FILE, RECORDING_FILE, TRUTH_FILE
from calib.run.plan import Plan, PlatePlan, SetupPlan
from calib.run.procedure import ProcedureResult, ProcedureSettings, run_procedure
from calib.run.record import Evaluation, RunRecord
from calib.run.resume import ResumeState
from calib.run.session import VirtualRun, run_session
from calib.setup.budget import ErrorBudget
from calib.setup.constraints import DEFAULT_CONSTRAINT, ConstraintOperator
from calib.setup.planes import design_size
from calib.setup.references import PLATE_CONSTRAINTS, ReferenceSetup

from ..emulation import HardwareOptions
from ..imperfections import Imperfections
from ..machine import VirtualMachine
from ..model import carried_payload
from ..profiles import DEFAULT_PROFILE, Profile, resolved_toml
from ..truth import draw_true_machine
from .at_use import MachineState
from .ballbar import PHYSICS_POINTS, VirtualBallbar, ballbar_check, commanding_models
from .declaration import Declaration, declare, declared_play
from .evaluation import evaluate, volume_check
from .references import SetupBench, draw_true_references

logger = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class CommissionSettings:
    """Everything that makes a virtual commissioning run (saved as ``settings.json``).

    Defaults: the embedded ``pmc-design``, a true machine drawn around it with the
    paper's errors and the ``precision`` profile of imperfections, C1 on 3
    planes, the physics testbed, the default sensing (:mod:`calib.defaults`:
    5 µm table, 1 µm indicators, ±2 µm acceptance), the paper's approach.
    ``ideal``: the ``ideal`` profile and exact sensing. ``backlash`` (mm), when
    given, overrides the profile's lost motion on every leg (built and declared so); a
    ``profile_overrides`` entry ``"table.key": value`` builds this machine with that key
    overridden, while the run still declares the profile's class (a machine that departs
    from its class, which its checks are there to see).
    ``compare_approaches``: also measure the paper's and the unidirectional
    approach on the kinematic twin for the report (:func:`compare_approaches`;
    off by default: it measures the run twice more).
    """

    machine: str = "pmc-design"
    constraint: str = DEFAULT_CONSTRAINT
    planes: int | None = None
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
    lead_ppm: float | None = None
    lead_periodic: float | None = None
    thermal_drift: float | None = None
    working_period_h: float = WORKING_PERIOD_H
    tool_length: float = TOOL_LENGTH
    compensate_play: bool = True
    declare_payload: bool = True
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
        if self.planes is not None and self.planes < 1:
            raise HexcalError(f"planes: expected at least 1, got {self.planes}")
        if self.per_plane is not None and self.per_plane < 2:
            raise HexcalError(f"per_plane: expected at least 2, got {self.per_plane}")
        if self.backlash is not None and not self.backlash >= 0.0:
            raise HexcalError(f"backlash: expected ≥ 0 mm, got {self.backlash}")
        if not self.tolerance > 0.0:
            raise HexcalError(f"tolerance: expected > 0 mm, got {self.tolerance}")
        leads = (self.lead_ppm, self.lead_periodic, self.thermal_drift)
        if not all(value is None or value >= 0.0 for value in leads):
            raise HexcalError(f"lead_ppm, lead_periodic, thermal_drift: expected ≥ 0, got {', '.join(map(str, leads))}")
        UseConditions(working_period_h=self.working_period_h, tool_length=self.tool_length)  # checked now
        self.accuracy_workspace()  # a workspace that cannot be used is an error now
        if self.ideal and self.profile not in (DEFAULT_PROFILE, "ideal"):
            raise HexcalError(f"ideal: the ideal profile and sensing; it excludes the profile {self.profile!r}")
        if self.setup and self.compare_approaches:
            raise HexcalError(
                "compare_approaches: it compares the plate's two approaches; a set-up run measures the one it is "
                "given (approach)"
            )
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
        return Workspace(values[:3], *values[3:])

    @property
    def declared_lost_motion(self) -> float:
        """The lost motion the controller is told, mm: the option's, or the profile's class (none when ideal)."""
        if self.ideal:
            return 0.0
        return declared_play(Profile.load(self.profile)) if self.backlash is None else self.backlash

    def declaration(self, model: Geometry) -> Declaration:
        """What the run declares of its machine (designed as ``model``): its profile's class (not the overrides it
        is built with), what the settings say beyond it (the lead, its periodic error, the thermal drift, the lost
        motion), nothing when ideal; without ``declare_payload`` the legs declared rigid (a study's fault: the
        deflection left out of the model)."""
        declared = declare(Profile.load("ideal" if self.ideal else self.profile), model, self.physics)
        given = {"lead_ppm": self.lead_ppm, "lead_periodic": self.lead_periodic, "thermal_drift": self.thermal_drift}
        given = {name: value for name, value in given.items() if value is not None}
        if not self.declare_payload:
            given["payload"] = None
        return dataclasses.replace(declared, lost_motion=self.declared_lost_motion, **given)

    def use(self, declaration: Declaration) -> UseConditions:
        """The machine at use the run's statement holds for."""
        return declaration.use(self.working_period_h, self.tool_length, self.compensate_play)

    @property
    def plane_count(self) -> int:
        """The planes of the run's design: as given, or the constraint's default (:func:`design_size`)."""
        return design_size(self.constraint, self.planes)[0]

    @property
    def configurations_per_plane(self) -> int:
        return design_size(self.constraint, per_plane=self.per_plane)[1]

    def describe(self) -> str:
        """A one-line name of the run: seed, testbed, set-up and design."""
        per_plane = self.configurations_per_plane
        design = f"set-up {self.setup}" if self.setup else f"{self.constraint} {self.plane_count} × {per_plane}"
        return f"seed {self.seed} · {'physics' if self.physics else 'twin'} · {design} · {self.profile}"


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
    noise, resolution = settings.indicator_noise, settings.indicator_resolution
    return HardwareOptions(indicator_noise=noise, indicator_resolution=resolution, flatness=settings.flatness)


def error_budget(settings: CommissionSettings, options: HardwareOptions, declared: Declaration) -> ErrorBudget:
    """What the controller believes: the sensing as specified, the machine as declared (not the truth's)."""
    # the declared lost motion where the approach leaves it in the data (the paper's, a set-up's both ways: the fit
    # drops it where it estimates every leg's); approached one way, each leg's lag is constant and the offsets hold it
    lost = declared.lost_motion if settings.approach == "paper" else 0.0
    return ErrorBudget(
        indicator_noise=options.indicator_noise,
        indicator_resolution=options.indicator_resolution,
        flatness=options.flatness,
        encoder_resolution=options.encoder_resolution,
        lost_motion=lost,
        lead_ppm=0.0 if settings.ideal else declared.lead_ppm,
        lead_periodic=0.0 if settings.ideal else declared.lead_periodic,  # ideal: exact screws
        thermal_drift=0.0 if settings.ideal else declared.thermal_drift,  # ideal: no heat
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

        name = f"hexcal commission {settings.describe()} ({recording.name})"
        recorder = Recorder(recording, recording_id=recording_id(settings, recording), name=name)
    if settings.physics:
        from ..physics import PhysicsMachine as kind
    else:
        from ..twin import KinematicTwin as kind
    return kind(truth, hardware_options(settings), rng=settings.seed, recorder=recorder, imperfections=imperfections)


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
        declared = settings.declaration(design.machine)
        budget = error_budget(dataclasses.replace(settings, approach=approach), options, declared)
        machine = KinematicTwin(truth, options, rng=settings.seed, imperfections=imperfections)
        with tempfile.TemporaryDirectory() as scratch:
            path = Path(scratch) / MEASUREMENTS_FILE
            with MeasurementWriter(path, design.operator.n_equations) as writer:
                procedure = run_procedure(machine, design, writer, ProcedureSettings(approach=approach))
            data = read_measurements(path)
            travel, use = options.indicator_travel, settings.use(declared)
            identification = identify(design.machine, data, travel=travel, budget=budget, use=use)
        row: dict[str, object] = {
            "approach": approach,
            "accepted": procedure.accepted,
            "mean_rounds": float(np.mean(procedure.rounds())) if procedure.accepted else None,
            "status": identification.status.label,
            "residual_rms_um": identification.residual_rms * 1e3,
        }
        lost = imperfections.backlash.lost_motion
        against = evaluate(truth, design, identification, lost) if identification.success else Evaluation()
        if against.max_param_error_sigma is not None:  # None: not solved, or no gauge to compare in
            row["max_param_error_sigma"] = against.max_param_error_sigma
            row["displacement_error_um"] = against.displacement_error_um.calibrated_um
            row["backlash_estimated_um"] = {k: v * 1e3 for k, (v, _) in identification.backlash.items()}
        rows.append(row)
    return rows


def session_recording_path(folder: Path) -> Path:
    """``run.rrd``, or for a resumed session the next free ``run-N.rrd`` (earlier sessions' recordings stay)."""
    names = itertools.chain([RECORDING_FILE], (f"run-{count}.rrd" for count in itertools.count(2)))
    return next(folder / name for name in names if not (folder / name).exists())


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
    options, per_plane = hardware_options(settings), settings.configurations_per_plane
    if settings.setup:
        if design is not None:
            raise HexcalError("design: a set-up's run designs over its set-up; a plate's design cannot be given")
        if not resume:
            source, seed = str(settings.setup), settings.design_seed
            setup, model = ReferenceSetup.load(source), Geometry.load(settings.machine)
            say(f"designing over set-up {setup.name} on {model.name}")
            found = cached_setup_design(model, setup, source, seed, progress=say)
            declared, workspace = settings.declaration(model), settings.accuracy_workspace()
            budget = error_budget(settings, options, declared)
            use, both_ways = settings.use(declared), settings.approach == "paper"
            assessment = assess_setup(
                model, setup, found.rows, budget=budget, workspace=workspace, use=use, both_ways=both_ways
            )
            save_setup_design(found, model, folder / DESIGN_FOLDER, source=source, seed=seed, assessment=assessment)
        procedure = ProcedureSettings(approach=settings.approach)  # a set-up's paper approach: both ways
        design = load_setup_design(folder / DESIGN_FOLDER)
        return SetupPlan(design, travel=options.indicator_travel, settings=procedure), settings
    if resume:
        design = load_design(folder / DESIGN_FOLDER)
    elif design is None:
        planes = f"{settings.constraint}, {settings.plane_count} planes × {per_plane}"
        say(f"design: {planes} configurations on {settings.machine}")
        if settings.design:
            design = load_design(settings.design)
        else:
            model, constraint = Geometry.load(settings.machine), ConstraintOperator.from_name(settings.constraint).name
            design = cached_design(model, constraint, settings.plane_count, per_plane, settings.design_seed, say)
    # the settings a design fixes: settings.json says what ran
    counts = np.bincount(design.plane_of, minlength=len(design.planes))
    recorded = {"constraint": design.operator.name, "planes": len(design.planes), "per_plane": int(counts.max())}
    asked = {"constraint": settings.constraint.upper(), "planes": settings.plane_count, "per_plane": per_plane}
    differing = [f"{k} {asked[k]!r} against the design's {v!r}" for k, v in recorded.items() if asked[k] != v]
    if differing:
        raise HexcalError("settings and design disagree: " + ", ".join(differing))
    if not resume:
        save_design(design, folder / DESIGN_FOLDER, plot=plot)
    return PlatePlan(design, ProcedureSettings(approach=settings.approach)), dataclasses.replace(settings, **recorded)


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
        the design's (:func:`run_plan` checks them): ``settings.json`` records what ran.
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
    plan, settings = run_plan(settings, folder, design, resume, report, say)
    model, setup = plan.model, isinstance(plan, SetupPlan)
    wall["design"] = time.perf_counter() - started

    truth = true_machine(settings, model, None if setup else plan.design.poses)
    # a resumed run keeps the very machine it measured: its resolved profile.toml
    profile = Profile.load(folder / PROFILE_FILE) if resume else settings.imperfection_profile()
    imperfections = profile.resolve(settings.seed)
    state = ResumeState.empty()
    if resume:  # what the stopped run left, once its truth.toml is shown to be this seed's true machine
        if Geometry.load(folder / TRUTH_FILE) != truth:
            raise HexcalError(
                f"--resume {folder}: its truth.toml is not the true machine of seed {settings.seed}; "
                "the run cannot be continued with these settings"
            )
        state = ResumeState.read(folder, retry_skipped=retry_skipped)
        for note in state.notes:
            say(f"warning: {note}")
        say(state.describe())
    else:
        truth.save(folder / TRUTH_FILE)
        write_text_atomic(folder / PROFILE_FILE, resolved_toml(imperfections, profile))
    options = hardware_options(settings)
    declared = settings.declaration(model)
    recording = session_recording_path(folder) if settings.recording else None
    machine = virtual_machine(settings, model, recording, truth, imperfections)
    lost = imperfections.backlash.lost_motion

    def cold() -> VirtualMachine:
        """The run's one machine, restarted for a check: what a new machine of the run would be, not rebuilt."""
        machine.restart()
        return machine

    def evaluate_run(identification: IdentificationResult, measurements: Measurements) -> Evaluation:
        """What the truth says of the fit: the working volume, the ballbar, the plate's parameters."""
        left = MachineState(machine.clock(), machine.heating.copy())  # what the calibration left, before a restart
        if machine.recorder is not None and measurements.time is not None:  # this session's rows
            machine.recorder.mark_configurations(measurements.time[len(state.done) :], first=len(state.done))
        tick = time.perf_counter()
        comparison = None
        if settings.compare_approaches:
            say("approach comparison on the kinematic twin (the paper's and the unidirectional)")
            comparison = compare_approaches(settings, plan.design, truth, imperfections)
        if identification.geometry is not None:
            say("accuracy over the working volume: the calibrated machine against the virtual truth")
        payload = carried_payload(truth, imperfections) if settings.physics else None
        volume = volume_check(truth, model, identification, lost, imperfections, left, payload)
        if volume is not None:
            write_text_atomic(folder / ACCURACY_FILE, json_text(volume.to_dict(), indent=None))
        wall["evaluation"] = time.perf_counter() - tick
        tick = time.perf_counter()
        say("ballbar circles (ISO 230-4) in XY, YZ and ZX, both directions")
        bar = VirtualBallbar.exact() if settings.ideal else VirtualBallbar()
        points = PHYSICS_POINTS if settings.physics else DEFAULT_POINTS
        models = commanding_models(truth, model, identification)
        # the controller compensates the screws as the calibrated machine file hands them (the user's export)
        screws = models["calibrated"].screw_table if "calibrated" in models else None
        ballbar = ballbar_check(truth, models, cold, folder, bar, rng=settings.seed, points=points, screws=screws)
        wall["ballbar"] = time.perf_counter() - tick
        tick = time.perf_counter()
        design = None if setup else plan.design
        evaluation = evaluate(truth, design, identification, lost, comparison, volume, ballbar, imperfections.lead)
        wall["evaluation"] += time.perf_counter() - tick
        return evaluation

    bench = machine
    if setup:  # the set-up's true references, placed by the operator, read by the indicators
        references = draw_true_references(plan.references, model, truth, settings.seed)
        noise, resolution = options.indicator_noise, options.indicator_resolution
        bench = SetupBench(machine, references, noise, resolution, options.indicator_travel, rng=settings.seed)
    where = "physics testbed" if settings.physics else "kinematic twin"
    sensing = "ideal" if settings.ideal else "paper sensing"
    measured = f"set-up {plan.references.name}" if setup else f"{settings.approach} approach"
    say(f"procedure on the {where} ({sensing}, profile {imperfections.name}, {measured})")
    testbed = "physics" if settings.physics else "twin"
    virtual = VirtualRun(testbed, imperfections.name, getattr(recording, "name", None))
    try:
        run = run_session(
            bench,
            plan,
            folder,
            resume=state,
            budget=error_budget(settings, options, declared),
            use=settings.use(declared),
            workspace=settings.accuracy_workspace(),
            tolerance=settings.tolerance,
            accept=settings.accept,
            progress=say,
            record=dataclasses.asdict(settings),
            kind="setup-commission" if setup else "virtual",
            evaluate=evaluate_run,
            virtual=virtual,
            started=started,
            wall=wall,
            report=report,
        )
    finally:
        machine.close()
    return CommissionResult(
        folder, settings, plan.design, truth, run.procedure, run.identification, run.validation, run.record
    )
