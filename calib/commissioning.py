"""A virtual commissioning run, end to end: design → procedure → identification → validation → report.

This is the main job (``hexcal commission``). The testbed is imported here,
inside the run, never by ``import calib``. Every run writes a folder a user can
keep and re-run from:

``design/`` (the configuration design), ``truth.toml`` (the true machine),
``measurements.csv`` (written as the run goes), ``calibrated.toml`` (only for a
successful identification), ``summary.json``, ``report.md`` with PNG plots,
``settings.json`` (everything needed to repeat the run exactly) and
``run.rrd`` (the rerun recording).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .constraints import ConstraintOperator
from .design import Design, design_configurations
from .geometry import Geometry, write_text_atomic
from .identification import ErrorBudget, IdentificationResult, express_in_gauge, identify, with_extending_lag
from .measurements import MeasurementWriter, read_measurements
from .planes import default_planes
from .procedure import ProcedureResult, ProcedureSettings, run_procedure
from .validation import (
    ValidationResult,
    predicted_displacement_errors,
    true_displacement_errors,
    validation_line,
    workspace_moves,
)

logger = logging.getLogger(__name__)

#: Configurations per plane by default: the paper's simulation (180 equations either way).
DEFAULT_PER_PLANE = {"C1": 60, "C3": 20}


@dataclasses.dataclass(frozen=True)
class CommissionSettings:
    """Everything that makes a virtual commissioning run (saved as ``settings.json``).

    Defaults: the embedded ``pmc-design``, a true machine drawn around it with the
    paper's errors, C1 on 3 planes, the physics testbed, the paper's sensing
    (5 µm table, 1 µm indicators, ±2 µm acceptance), 5 µm backlash, the paper's approach.
    """

    machine: str = "pmc-design"
    constraint: str = "C1"
    planes: int = 3
    per_plane: int | None = None
    seed: int = 0
    physics: bool = True
    backlash: float = 5e-3
    ideal: bool = False
    approach: str = "paper"
    recording: bool = True
    design: str | None = None
    design_seed: int = 0
    offset_error: float = 5.0
    other_error: float = 3.0
    indicator_noise: float = 0.3e-3
    indicator_resolution: float = 1e-3
    flatness: float = 5e-3

    def __post_init__(self) -> None:
        ConstraintOperator.from_name(self.constraint)
        ProcedureSettings(approach=self.approach)
        if self.planes < 1:
            raise ValueError(f"planes: expected at least 1, got {self.planes}")
        if self.per_plane is not None and self.per_plane < 2:
            raise ValueError(f"per_plane: expected at least 2, got {self.per_plane}")
        if not self.backlash >= 0.0:
            raise ValueError(f"backlash: expected ≥ 0 mm, got {self.backlash}")

    @property
    def lost_motion(self) -> float:
        """The virtual legs' backlash, mm (none when ideal)."""
        return 0.0 if self.ideal else self.backlash

    @property
    def configurations_per_plane(self) -> int:
        return self.per_plane or DEFAULT_PER_PLANE[self.constraint.upper()]

    def to_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self)


def _cache_dir() -> Path:
    root = os.environ.get("HEXCAL_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "hexcal"
    )
    return Path(root) / "designs"


def design_key(model: Geometry, constraint: str, planes: int, per_plane: int, seed: int) -> str:
    """A digest of everything a design depends on."""
    text = json.dumps([model.to_toml(), constraint.upper(), planes, per_plane, seed, "design-v1"])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def cached_design(
    model: Geometry,
    constraint: str,
    planes: int,
    per_plane: int,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> Design:
    """The design for these settings, computed once and kept in the user's cache (``HEXCAL_CACHE``)."""
    folder = _cache_dir() / design_key(model, constraint, planes, per_plane, seed)
    if (folder / "design.toml").is_file():
        try:
            return Design.load(folder)
        except ValueError as error:
            logger.warning("ignoring a broken cached design %s: %s", folder, error)
    operator = ConstraintOperator.from_name(constraint)
    design = design_configurations(
        model, operator, default_planes(operator, planes), per_plane, rng=seed, progress=progress
    )
    try:
        design.save(folder)
    except OSError as error:  # a read-only cache is not a reason to fail the run
        logger.warning("could not cache the design in %s: %s", folder, error)
    return design


@dataclasses.dataclass
class CommissionResult:
    """What a run produced (the files are in ``folder``)."""

    folder: Path
    settings: CommissionSettings
    design: Design
    truth: Geometry
    procedure: ProcedureResult
    identification: IdentificationResult
    validation: dict[str, ValidationResult]
    summary: dict[str, object]


def _hardware(settings: CommissionSettings):
    from testbed import HardwareOptions

    if settings.ideal:
        return HardwareOptions.ideal()
    return HardwareOptions(
        lost_motion=settings.backlash,
        indicator_noise=settings.indicator_noise,
        indicator_resolution=settings.indicator_resolution,
        flatness=settings.flatness,
    )


def _budget(settings: CommissionSettings, options) -> ErrorBudget:
    lost = options.lost_motion if settings.approach == "paper" else 0.0
    return ErrorBudget(
        indicator_noise=options.indicator_noise,
        indicator_resolution=options.indicator_resolution,
        flatness=options.flatness,
        encoder_resolution=options.encoder_resolution,
        lost_motion=lost,
    )


def virtual_machine(settings: CommissionSettings, model: Geometry, recording: Path | None = None):
    """The virtual PMC of ``settings``: its true machine drawn around ``model`` with the run's seed."""
    from testbed import draw_true_machine

    truth = draw_true_machine(model, settings.seed, settings.offset_error, settings.other_error)
    recorder = None
    if recording is not None:
        from testbed.recording import Recorder

        recorder = Recorder(recording, recording_id=f"hexcal-{settings.seed}")
    if settings.physics:
        from testbed.physics import PhysicsMachine as kind
    else:
        from testbed.twin import KinematicTwin as kind
    return kind(truth, _hardware(settings), rng=settings.seed, recorder=recorder)


def run_with_driver(
    machine,
    design: Design,
    out: str | os.PathLike[str],
    *,
    resume: bool = False,
    settings: ProcedureSettings | None = None,
    budget: ErrorBudget | None = None,
    validate: bool = True,
    progress: Callable[[str], None] | None = None,
) -> dict[str, object]:
    """Commission a machine behind a driver (real, served, or an operator): no truth, honest numbers only.

    Writes ``measurements.csv`` (appended to with ``resume``), ``calibrated.toml``
    for a successful identification, and ``summary.json``.
    """
    from .measurements import MeasurementError

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "measurements.csv"
    done: dict[tuple[int, int], np.ndarray] = {}
    if resume and path.exists():
        try:
            previous = read_measurements(path)
        except MeasurementError as error:
            raise ValueError(f"--resume: {error}") from None
        done = {(int(p), int(c)): r for p, c, r in zip(previous.plane, previous.config, previous.readings, strict=True)}
    with MeasurementWriter(path, design.operator.n_equations, resume=resume) as writer:
        procedure = run_procedure(machine, design, writer, settings, progress=progress, done=done)
    summary: dict[str, object] = {
        "configurations_planned": int(design.plane_of.size),
        "configurations_accepted": procedure.accepted + len(done),
    }
    measurements = read_measurements(path)
    identification = identify(
        design.machine, measurements, travel=design.setup.indicator_travel, budget=budget, source=str(path)
    )
    summary.update(identification.to_dict())
    if identification.success:
        identification.geometry.save(folder / "calibrated.toml")
        if validate:
            for label, model in (("design", design.machine), ("calibrated", identification.geometry)):
                line = validation_line(machine, model, design.setup)
                summary[f"validation_{label}_pv_um"] = line.peak_to_valley * 1e3
    write_text_atomic(folder / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


class RunTimeout(RuntimeError):
    """A run went past its deadline (checked between configurations)."""


def run_commissioning(
    settings: CommissionSettings,
    out: str | os.PathLike[str],
    progress: Callable[[str], None] | None = None,
    *,
    design: Design | None = None,
    report: bool = True,
    deadline: float | None = None,
) -> CommissionResult:
    """Commission a virtual machine with ``settings`` into the folder ``out``.

    Parameters
    ----------
    settings : CommissionSettings
    out : path-like
        The run folder.
    progress : callable, optional
        Receives one line per step.
    design : Design, optional
        A design already at hand (a study shares one per cell).
    report : bool
        Write ``report.md``, the plots and the approach comparison.
    deadline : float, optional
        ``time.monotonic()`` after which the run stops with :class:`RunTimeout`.

    Raises
    ------
    ValueError
        For settings or a machine file that cannot be used (before anything runs).
    RunTimeout
        Past the deadline.
    """
    from testbed import draw_true_machine

    talk = progress or (lambda line: logger.info(line))

    def say(line: str) -> None:
        if deadline is not None and time.monotonic() > deadline:
            raise RunTimeout("the run went past its time limit")
        talk(line)

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    wall: dict[str, float] = {}
    started = time.perf_counter()

    model = Geometry.load(settings.machine)
    operator = ConstraintOperator.from_name(settings.constraint)
    per_plane = settings.configurations_per_plane
    say(f"design: {operator.name}, {settings.planes} planes × {per_plane} configurations on {model.name}")
    tick = time.perf_counter()
    if design is None and settings.design:
        design = Design.load(settings.design)
        if design.operator.name != operator.name:
            raise ValueError(f"--design {settings.design}: a {design.operator.name} design, not {operator.name}")
    elif design is None:
        design = cached_design(model, operator.name, settings.planes, per_plane, settings.design_seed, say)
    design_folder = folder / "design"
    if design_folder.exists():
        shutil.rmtree(design_folder)
    design.save(design_folder)
    model = design.machine
    wall["design"] = time.perf_counter() - tick

    truth = draw_true_machine(model, settings.seed, settings.offset_error, settings.other_error)
    truth.save(folder / "truth.toml")
    write_text_atomic(folder / "settings.json", json.dumps(settings.to_dict(), indent=2) + "\n")
    options = _hardware(settings)
    machine = virtual_machine(settings, model, folder / "run.rrd" if settings.recording else None)
    try:
        tick = time.perf_counter()
        say(
            f"procedure on the {'physics testbed' if settings.physics else 'kinematic twin'} "
            f"({'ideal' if settings.ideal else 'paper sensing'}, backlash {options.lost_motion * 1e3:g} µm, "
            f"{settings.approach} approach)"
        )
        measurements_path = folder / "measurements.csv"
        with MeasurementWriter(measurements_path, operator.n_equations) as writer:
            procedure = run_procedure(
                machine, design, writer, ProcedureSettings(approach=settings.approach), progress=say
            )
        wall["simulation"] = time.perf_counter() - tick

        tick = time.perf_counter()
        measurements = read_measurements(measurements_path)
        identification = identify(
            model,
            measurements,
            travel=options.indicator_travel,
            budget=_budget(settings, options),
            source=str(measurements_path),
        )
        wall["identification"] = time.perf_counter() - tick
        say(f"identification: {identification.message}")
        if identification.success:
            identification.geometry.save(folder / "calibrated.toml")

        tick = time.perf_counter()
        validation = {"design": validation_line(machine, model, design.setup)}
        if identification.success:
            validation["calibrated"] = validation_line(machine, identification.geometry, design.setup)
        wall["validation"] = time.perf_counter() - tick
    finally:
        machine.close()

    tick = time.perf_counter()
    summary = summarise(settings, design, truth, procedure, identification, validation)
    if report and not settings.ideal:
        summary["approach_comparison_twin"] = compare_approaches(settings, design, truth)
        wall["approach_comparison"] = time.perf_counter() - tick
    tick = time.perf_counter()
    wall["report"] = 0.0
    summary["wall_s"] = time.perf_counter() - started
    summary["wall_split_s"] = wall
    result = CommissionResult(folder, settings, design, truth, procedure, identification, validation, summary)
    if report:
        from .report import write_report

        write_report(result)
        wall["report"] = time.perf_counter() - tick
    summary["wall_s"] = time.perf_counter() - started
    write_text_atomic(folder / "summary.json", json.dumps(summary, indent=2) + "\n")
    return result


def compare_approaches(settings: CommissionSettings, design: Design, truth: Geometry) -> list[dict[str, object]]:
    """The paper's and the unidirectional approach on the kinematic twin, same truth and sensing.

    A side study for the report (the twin takes about a second per approach):
    how much each approach's handling of backlash costs.
    """
    import tempfile

    from testbed import KinematicTwin

    options = _hardware(settings)
    rows = []
    for approach in ("paper", "unidirectional"):
        variant = dataclasses.replace(settings, approach=approach)
        machine = KinematicTwin(truth, options, rng=settings.seed)
        with tempfile.TemporaryDirectory() as scratch:
            path = Path(scratch) / "measurements.csv"
            with MeasurementWriter(path, design.operator.n_equations) as writer:
                procedure = run_procedure(machine, design, writer, ProcedureSettings(approach=approach))
            identification = identify(
                design.machine,
                read_measurements(path),
                travel=options.indicator_travel,
                budget=_budget(variant, options),
            )
        row: dict[str, object] = {
            "approach": approach,
            "accepted": procedure.accepted,
            "mean_rounds": float(np.mean(procedure.rounds())) if procedure.accepted else None,
            "status": identification.status,
            "residual_rms_um": identification.residual_rms * 1e3,
        }
        truth_g = express_in_gauge(with_extending_lag(truth, settings.lost_motion), design.machine,
                                   identification.gauge)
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


def summarise(
    settings: CommissionSettings,
    design: Design,
    truth: Geometry,
    procedure: ProcedureResult,
    identification: IdentificationResult,
    validation: dict[str, ValidationResult],
) -> dict[str, object]:
    """The run's numbers (``summary.json``)."""
    model = design.machine
    summary: dict[str, object] = {
        "converged": identification.success,
        "status": identification.status,
        "message": identification.message,
        "constraint": design.operator.name,
        "rank": identification.rank,
        "gauge": list(identification.gauge),
        "configurations_planned": int(design.plane_of.size),
        "configurations_accepted": procedure.accepted,
        "correction_rounds": {
            str(k): int(v) for k, v in zip(*np.unique(procedure.rounds(), return_counts=True), strict=True)
        },
        "approach": procedure.approach,
        "residual_rms_um": identification.residual_rms * 1e3,
        "budget_rms_um": identification.budget_rms * 1e3,
        "backlash_estimated_um": {k: v * 1e3 for k, (v, _) in identification.backlash.items()},
        "condition_number": design.indices().condition_number,
        "predicted_standard_errors_um": (
            dict(zip(identification.parameters, (identification.standard_errors * 1e3).tolist(), strict=True))
            if identification.success
            else {}
        ),
        "validation_design_pv_um": validation["design"].peak_to_valley * 1e3,
        "validation_calibrated_pv_um": (
            validation["calibrated"].peak_to_valley * 1e3 if "calibrated" in validation else None
        ),
    }
    # the truth as the calibration sees it: in its gauge, legs approached extending
    truth_in_gauge = express_in_gauge(with_extending_lag(truth, settings.lost_motion), model, identification.gauge)
    moves = workspace_moves(model, design.setup)
    if truth_in_gauge is not None:
        summary["displacement_error_um"] = {
            "design": float(true_displacement_errors(truth_in_gauge, model, moves).max() * 1e3),
        }
    if identification.success and truth_in_gauge is not None:
        names = identification.parameters
        errors = identification.values - truth_in_gauge.parameters(names)
        sigma = identification.standard_errors
        calibrated = true_displacement_errors(truth_in_gauge, identification.geometry, moves)
        predicted = predicted_displacement_errors(identification.geometry, identification.covariance, names, moves)
        summary.update(
            {
                "q_off_error_um": [float(errors[names.index(f"q_off{i}")] * 1e3) for i in range(1, 7)],
                "max_param_error_um": float(np.abs(errors).max() * 1e3),
                "max_param_error_sigma": float(np.abs(errors / sigma).max()),
                "parameter_errors_um": dict(zip(names, (errors * 1e3).tolist(), strict=True)),
                "standard_errors_um": dict(zip(names, (sigma * 1e3).tolist(), strict=True)),
            }
        )
        summary["displacement_error_um"]["calibrated"] = float(calibrated.max() * 1e3)
        summary["displacement_predicted_um"] = float(predicted.max() * 1e3)
        summary["displacement_true_over_predicted"] = float(np.max(calibrated / np.maximum(predicted, 1e-12)))
        summary["displacement_improvement"] = float(
            summary["displacement_error_um"]["design"] / max(summary["displacement_error_um"]["calibrated"], 1e-9)
        )
    return summary
