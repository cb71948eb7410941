"""The record of a run: what ran and what came of it, typed, and the files a run folder keeps.

A :class:`RunRecord` is written as ``summary.json`` — flat, with the keys scripts,
studies and users read (:meth:`RunRecord.to_summary`) — and read back from it
(:meth:`RunRecord.from_summary`). Driver runs and virtual runs write the same
names; a virtual run adds its :class:`Evaluation` against the truth.

Beside it the run folder keeps what the report needs and the summary does not
hold: ``identification.json`` (the whole identification: covariance, histories,
residuals) and ``validation.json`` (the validation lines). With ``design/`` and
``settings.json`` these make the report (:mod:`calib.run.report`) rebuildable from
the folder alone.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path

import numpy as np

from calib.checks.validation import ValidationResult
from calib.errors import HexcalError
from calib.estimation.accuracy import PredictedAccuracy
from calib.estimation.adequacy import SignatureTest
from calib.estimation.result import IdentificationResult, IdentificationStatus
from calib.files import json_text, write_text_atomic
from calib.machine.geometry import Geometry
from calib.machine.workspace import Workspace
from calib.run.layout import IDENTIFICATION_FILE, SETTINGS_FILE, SUMMARY_FILE, VALIDATION_FILE
from calib.run.statement import (
    BallbarCircles,
    DisplacementErrors,
    StatementRecord,
    ToolPointSummary,
    TrueAccuracy,
    ballbar_from_dict,
    ballbar_to_dict,
)
from calib.setup.budget import ErrorBudget
from calib.setup.constraints import ConstraintOperator


def _number(value: object) -> float:
    """A float of a JSON file: ``null`` (a number not known, e.g. no residual without a solution) is NaN."""
    return math.nan if value is None else float(value)


def _json(data: object) -> str:
    return json_text(data)


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: missing (not a complete run folder)") from None
    except json.JSONDecodeError as error:
        raise HexcalError(f"{path}: not valid JSON ({error})") from None


# ---------------------------------------------------------------------- parts of a record
@dataclasses.dataclass(frozen=True)
class ProcedureRecord:
    """How the measuring went (counts over the whole measurement file; rounds of this session)."""

    planned: int
    accepted: int
    skipped: int
    approach: str
    correction_rounds: dict[str, int]


@dataclasses.dataclass(frozen=True)
class IdentificationRecord:
    """The identification's verdict and headline numbers (µm where the key says so).

    ``converged``: the solver converged; ``status``: the first rule the fit broke, or
    ``ok``; ``accepted``: a ``calibrated.toml`` was written (``ok``, or ``--accept``).
    """

    converged: bool
    status: str
    message: str
    constraint: str
    rank: int | None  # None: a set-up fit that never reached its rank
    gauge: tuple[str, ...]
    residual_rms_um: float
    budget_rms_um: float
    backlash_estimated_um: dict[str, float]
    predicted_standard_errors_um: dict[str, float]
    warnings: tuple[str, ...] = ()
    values: dict[str, float] = dataclasses.field(default_factory=dict)
    backlash_um: dict[str, dict[str, float]] = dataclasses.field(default_factory=dict)
    unobservable: tuple[str, ...] = ()
    iterations: int = 0
    nfev: int = 0
    accepted: bool = False
    equations: int = 0
    unknowns: int = 0
    chi2: float | None = None
    chi2_p: float | None = None
    lost_motion_at_bound: tuple[str, ...] = ()
    accuracy: StatementRecord = dataclasses.field(default_factory=StatementRecord)

    @classmethod
    def of(cls, result: IdentificationResult, accepted: bool | None = None) -> IdentificationRecord:
        """The record of ``result``; ``accepted``: whether its machine was written (default: it is ``ok``)."""
        return cls(
            converged=result.converged,
            status=result.status.label,
            message=result.message,
            constraint=result.constraint,
            rank=result.rank,
            gauge=tuple(result.gauge),
            residual_rms_um=result.residual_rms * 1e3,
            budget_rms_um=result.budget_rms * 1e3,
            backlash_estimated_um={k: v * 1e3 for k, (v, _) in result.backlash.items()},
            predicted_standard_errors_um=result.lengths_um(result.standard_errors) if result.converged else {},
            warnings=tuple(result.warnings),
            values=dict(zip(result.parameters, result.values.tolist(), strict=True)) if result.values.size else {},
            backlash_um={
                leg: {"lost_motion": v * 1e3, "standard_error": e * 1e3} for leg, (v, e) in result.backlash.items()
            },
            unobservable=tuple(result.unobservable),
            iterations=len(result.cost_history),
            nfev=result.nfev,
            accepted=result.success if accepted is None else accepted,
            equations=result.equations,
            unknowns=result.unknowns,
            chi2=None if math.isnan(result.chi2) else result.chi2,
            chi2_p=None if math.isnan(result.chi2_p) else result.chi2_p,
            lost_motion_at_bound=tuple(result.at_bound),
            accuracy=StatementRecord(result.workspace, result.tolerance * 1e3, result.accuracy),
        )


@dataclasses.dataclass(frozen=True)
class SetupRecord:
    """What a set-up's run records beyond the plate's keys.

    Attributes
    ----------
    setup : str
        The set-up's name; ``setup_source`` the name or file it was given as.
    machine : str
        The design model's name.
    caveat : str
        What the set-up's statement leaves out (:data:`calib.estimation.setup_fit.SETUP_CAVEAT`).
    standard_errors, units : dict
        Every unknown's 1σ in its unit, and the unit (``mm``, ``rad``, ``1``).
    machine_time_s : float or None
        The machine's clock at the end of the measuring (None: a controller that keeps none).
    testbed, recording : str or None
        A virtual run's testbed (``twin``, ``physics``) and recording file.
    """

    setup: str
    setup_source: str
    machine: str
    caveat: str
    standard_errors: dict[str, float] = dataclasses.field(default_factory=dict)
    units: dict[str, str] = dataclasses.field(default_factory=dict)
    machine_time_s: float | None = None
    testbed: str | None = None
    recording: str | None = None


@dataclasses.dataclass(frozen=True)
class ValidationRecord:
    """Peak-to-valley of the validation line commanded with each model, µm (None: not run)."""

    design_pv_um: float | None = None
    calibrated_pv_um: float | None = None

    @classmethod
    def of(cls, lines: dict[str, ValidationResult]) -> ValidationRecord:
        def pv(label: str) -> float | None:
            return lines[label].peak_to_valley * 1e3 if label in lines else None

        return cls(pv("design"), pv("calibrated"))


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """A virtual run's result against its truth (µm; the truth in the identification's gauge).

    Attributes
    ----------
    true_values_mm : dict
        The true value of every estimated parameter, in the identification's
        gauge, legs approached extending (what the calibration should find).
    parameter_errors_um, standard_errors_um : dict
        Identified − true, and the predicted σ, per estimated parameter.
    displacement_error_um : DisplacementErrors or None
        Largest true tool-point displacement error over the workspace moves,
        commanding with the design and the calibrated model.
    tool_point_error_um : ToolPointSummary or None
        The calibrated machine measured on the virtual machine itself (every
        imperfection of its profile at work) over the working volume, level and
        tilted, relative to home (conventions §16).
    accuracy_true : TrueAccuracy or None
        The same as the accuracy statement's prediction, true.
    ballbar : dict of str to BallbarCircles
        Per plane (``xy``, ``yz``, ``zx``) the circular deviations (ISO 230-4). Traces in the run's ``ballbar/``.
    """

    true_values_mm: dict[str, float] = dataclasses.field(default_factory=dict)
    parameter_errors_um: dict[str, float] = dataclasses.field(default_factory=dict)
    standard_errors_um: dict[str, float] = dataclasses.field(default_factory=dict)
    q_off_error_um: tuple[float, ...] | None = None
    max_param_error_um: float | None = None
    max_param_error_sigma: float | None = None
    displacement_error_um: DisplacementErrors | None = None
    displacement_predicted_um: float | None = None
    displacement_true_over_predicted: float | None = None
    displacement_improvement: float | None = None
    approach_comparison_twin: tuple[dict, ...] | None = None
    tool_point_error_um: ToolPointSummary | None = None
    accuracy_true: TrueAccuracy | None = None
    ballbar: dict[str, BallbarCircles] = dataclasses.field(default_factory=dict)

    def to_summary(self) -> dict[str, object]:
        """The evaluation's ``summary.json`` keys, in their order; what it does not hold is left out."""
        shown: dict[str, object] = {
            "q_off_error_um": list(self.q_off_error_um) if self.q_off_error_um is not None else None,
            "max_param_error_um": self.max_param_error_um,
            "max_param_error_sigma": self.max_param_error_sigma,
            "parameter_errors_um": dict(self.parameter_errors_um),
            "standard_errors_um": dict(self.standard_errors_um),
            "displacement_error_um": self.displacement_error_um.to_dict() if self.displacement_error_um else None,
            "displacement_predicted_um": self.displacement_predicted_um,
            "displacement_true_over_predicted": self.displacement_true_over_predicted,
            "displacement_improvement": self.displacement_improvement,
            "approach_comparison_twin": (
                [dict(row) for row in self.approach_comparison_twin] if self.approach_comparison_twin else None
            ),
            "tool_point_error_um": self.tool_point_error_um.to_dict() if self.tool_point_error_um else None,
            "ballbar": ballbar_to_dict(self.ballbar),
        }
        return {key: value for key, value in shown.items() if value is not None and value != {}}

    @classmethod
    def from_summary(cls, summary: dict[str, object]) -> Evaluation:
        """The evaluation of a virtual run's ``summary.json`` object."""
        q_off = summary.get("q_off_error_um")
        comparison = summary.get("approach_comparison_twin")
        return cls(
            true_values_mm=dict(summary.get("true_values_mm") or {}),
            parameter_errors_um=dict(summary.get("parameter_errors_um") or {}),
            standard_errors_um=dict(summary.get("standard_errors_um") or {}),
            q_off_error_um=tuple(q_off) if q_off is not None else None,
            max_param_error_um=summary.get("max_param_error_um"),
            max_param_error_sigma=summary.get("max_param_error_sigma"),
            displacement_error_um=DisplacementErrors.from_dict(summary.get("displacement_error_um")),
            displacement_predicted_um=summary.get("displacement_predicted_um"),
            displacement_true_over_predicted=summary.get("displacement_true_over_predicted"),
            displacement_improvement=summary.get("displacement_improvement"),
            approach_comparison_twin=tuple(comparison) if comparison is not None else None,
            tool_point_error_um=ToolPointSummary.from_dict(summary.get("tool_point_error_um")),
            accuracy_true=TrueAccuracy.from_dict((summary.get("accuracy") or {}).get("true")),
            ballbar=ballbar_from_dict(summary.get("ballbar")),
        )


@dataclasses.dataclass(frozen=True)
class Timings:
    """Wall time of the run and of its phases, s."""

    wall_s: float = 0.0
    wall_split_s: dict[str, float] = dataclasses.field(default_factory=dict)


# ---------------------------------------------------------------------- the record
#: The kinds of run made on a virtual machine, whose record holds an evaluation against the truth.
VIRTUAL_KINDS = ("virtual", "setup-commission")


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """Everything a run reports, typed (``summary.json``).

    Attributes
    ----------
    kind : {"virtual", "driver", "setup-commission", "setup-driver"}
    settings : dict
        What ran (``settings.json``).
    profile : str or None
        The virtual machine's profile of imperfections (``profile.toml``); None for a real machine.
    condition_number : float or None
        Of the design.
    procedure, identification, validation, evaluation, timings
        See their classes; ``evaluation`` only for virtual runs.
    setup : SetupRecord or None
        A set-up's run: what it records beyond the plate's keys (its summary has every key a plate's has).
    """

    kind: str
    settings: dict[str, object]
    condition_number: float | None
    procedure: ProcedureRecord
    identification: IdentificationRecord
    validation: ValidationRecord
    evaluation: Evaluation | None = None
    timings: Timings = dataclasses.field(default_factory=Timings)
    profile: str | None = None
    setup: SetupRecord | None = None

    def to_summary(self) -> dict[str, object]:
        """The flat ``summary.json`` object: the keys runs have always written."""
        ident, proc = self.identification, self.procedure
        summary: dict[str, object] = {
            "kind": self.kind,
            "profile": self.profile,
            "converged": ident.converged,
            "accepted": ident.accepted,
            "status": ident.status,
            "message": ident.message,
            "constraint": ident.constraint,
            "rank": ident.rank,
            "gauge": list(ident.gauge),
            "configurations_planned": proc.planned,
            "configurations_accepted": proc.accepted,
            "configurations_skipped": proc.skipped,
            "correction_rounds": dict(proc.correction_rounds),
            "approach": proc.approach,
            "residual_rms_um": ident.residual_rms_um,
            "budget_rms_um": ident.budget_rms_um,
            "backlash_estimated_um": dict(ident.backlash_estimated_um),
            "condition_number": self.condition_number,
            "predicted_standard_errors_um": dict(ident.predicted_standard_errors_um),
            "standard_errors_um": dict(ident.predicted_standard_errors_um),
            "values": dict(ident.values),
            "backlash_um": dict(ident.backlash_um),
            "unobservable": list(ident.unobservable),
            "iterations": ident.iterations,
            "nfev": ident.nfev,
            "warnings": list(ident.warnings),
            "validation_design_pv_um": self.validation.design_pv_um,
            "validation_calibrated_pv_um": self.validation.calibrated_pv_um,
            "equations": ident.equations,
            "unknowns": ident.unknowns,
            "chi2": ident.chi2,
            "dof": ident.equations - ident.unknowns,
            "chi2_p": ident.chi2_p,
            "lost_motion_at_bound": list(ident.lost_motion_at_bound),
            "accuracy": {**ident.accuracy.to_dict(), "true": self._true_accuracy()},
        }
        if self.evaluation is not None:
            summary.update(self.evaluation.to_summary())
            summary["true_values_mm"] = dict(self.evaluation.true_values_mm)
        if self.setup is not None:
            summary.update(dataclasses.asdict(self.setup))
        summary["wall_s"] = self.timings.wall_s
        summary["wall_split_s"] = dict(self.timings.wall_split_s)
        return summary

    def _true_accuracy(self) -> dict[str, float] | None:
        """``accuracy.true``: the evaluation's, or None (a driver run, or no calibrated machine to hold)."""
        evaluation = self.evaluation
        return evaluation.accuracy_true.to_dict() if evaluation is not None and evaluation.accuracy_true else None

    @classmethod
    def from_summary(cls, summary: dict[str, object], settings: dict[str, object]) -> RunRecord:
        """The record of a ``summary.json`` object (and the run's ``settings.json``)."""
        evaluation = Evaluation.from_summary(summary) if summary.get("kind", "virtual") in VIRTUAL_KINDS else None
        return cls(
            kind=str(summary.get("kind", "virtual")),
            settings=settings,
            condition_number=summary.get("condition_number"),
            procedure=ProcedureRecord(
                planned=int(summary["configurations_planned"]),
                accepted=int(summary["configurations_accepted"]),
                skipped=int(summary.get("configurations_skipped", 0)),
                approach=str(summary.get("approach", "")),
                correction_rounds=dict(summary.get("correction_rounds") or {}),
            ),
            identification=IdentificationRecord(
                converged=bool(summary["converged"]),
                status=str(summary["status"]),
                message=str(summary["message"]),
                constraint=str(summary["constraint"]),
                rank=None if summary["rank"] is None else int(summary["rank"]),
                gauge=tuple(summary["gauge"]),
                residual_rms_um=_number(summary["residual_rms_um"]),
                budget_rms_um=_number(summary["budget_rms_um"]),
                backlash_estimated_um=dict(summary.get("backlash_estimated_um") or {}),
                predicted_standard_errors_um=dict(summary.get("predicted_standard_errors_um") or {}),
                warnings=tuple(summary.get("warnings") or ()),
                values=dict(summary.get("values") or {}),
                backlash_um=dict(summary.get("backlash_um") or {}),
                unobservable=tuple(summary.get("unobservable") or ()),
                iterations=int(summary.get("iterations", 0)),
                nfev=int(summary.get("nfev", 0)),
                accepted=bool(summary.get("accepted", summary["converged"])),
                equations=int(summary.get("equations", 0)),
                unknowns=int(summary.get("unknowns", 0)),
                chi2=summary.get("chi2"),
                chi2_p=summary.get("chi2_p"),
                lost_motion_at_bound=tuple(summary.get("lost_motion_at_bound") or ()),
                accuracy=StatementRecord.from_dict(summary.get("accuracy")),
            ),
            validation=ValidationRecord(
                summary.get("validation_design_pv_um"), summary.get("validation_calibrated_pv_um")
            ),
            evaluation=evaluation,
            timings=Timings(float(summary.get("wall_s", 0.0)), dict(summary.get("wall_split_s") or {})),
            profile=summary.get("profile"),
            setup=SetupRecord(**{f.name: summary[f.name] for f in dataclasses.fields(SetupRecord)})
            if "setup_source" in summary
            else None,
        )

    def to_json(self) -> str:
        return _json(self.to_summary())

    @classmethod
    def from_json(cls, text: str, settings: dict[str, object] | None = None) -> RunRecord:
        return cls.from_summary(json.loads(text), settings or {})

    @classmethod
    def load(cls, folder: str | os.PathLike[str]) -> RunRecord:
        return cls.from_summary(*read_summary(folder))

    def save(self, folder: str | os.PathLike[str]) -> Path:
        return write_text_atomic(Path(folder) / SUMMARY_FILE, self.to_json())

    def as_saved(self) -> tuple[dict[str, object], dict[str, object]]:
        """What :func:`read_summary` will read once this record is saved (its settings as ``settings.json``).

        A run's report, made before its ``summary.json`` is written (once, when every phase is timed),
        so reads exactly what ``hexcal report`` on the folder reads later.
        """
        return json.loads(self.to_json()), json.loads(json.dumps(self.settings))


def read_summary(folder: str | os.PathLike[str]) -> tuple[dict[str, object], dict[str, object]]:
    """A run folder's ``summary.json`` and ``settings.json`` (empty when it has none) as objects."""
    folder = Path(folder)
    settings = _read_json(folder / SETTINGS_FILE) if (folder / SETTINGS_FILE).exists() else {}
    return _read_json(folder / SUMMARY_FILE), settings


# ---------------------------------------------------------------------- the identification, whole
def _array(value: object) -> np.ndarray:
    return np.array(value, dtype=float)


def identification_to_dict(result: IdentificationResult) -> dict[str, object]:
    """Everything of an identification, in JSON types (``identification.json``): the report's input."""
    return {
        "status": result.status.label,
        "message": result.message,
        "constraint": result.constraint,
        **({"setup": result.setup, "units": list(result.units)} if result.setup is not None else {}),
        "parameters": list(result.parameters),
        "values_mm": result.values.tolist(),
        "standard_errors_mm": result.standard_errors.tolist(),
        "covariance_mm2": result.covariance.tolist(),
        "gauge": list(result.gauge),
        "rank": result.rank,
        "unobservable": list(result.unobservable),
        "cost_history": result.cost_history.tolist(),
        "value_history_mm": result.value_history.tolist(),
        "residuals_mm": result.residuals.tolist(),
        "residual_rms_mm": result.residual_rms,
        "budget_rms_mm": result.budget_rms,
        "held_values_mm": result.held_values.tolist(),
        "budget_mm": result.budget.to_dict(),
        "nfev": result.nfev,
        "wall_s": result.wall,
        "backlash_mm": {leg: list(pair) for leg, pair in result.backlash.items()},
        "warnings": list(result.warnings),
        "calibrated": result.geometry.to_toml() if result.geometry is not None else None,
        "converged": result.converged,
        "equations": result.equations,
        "unknowns": result.unknowns,
        "chi2": None if math.isnan(result.chi2) else result.chi2,
        "chi2_p": None if math.isnan(result.chi2_p) else result.chi2_p,
        "accuracy": result.accuracy.to_dict() if result.accuracy is not None else None,
        "workspace": result.workspace.to_dict(),
        "tolerance_mm": result.tolerance,
        "lost_motion_at_bound": list(result.at_bound),
        "normalised": result.normalised.tolist(),
        "signatures": [test.to_dict() for test in result.signatures],
    }


def identification_from_dict(data: dict[str, object]) -> IdentificationResult:
    """The :class:`IdentificationResult` of :func:`identification_to_dict`, exactly."""
    parameters = tuple(data["parameters"])
    calibrated = data.get("calibrated")
    geometry = Geometry.from_toml(calibrated, source=IDENTIFICATION_FILE) if calibrated else None
    value_history = _array(data["value_history_mm"]).reshape(-1, len(parameters))
    setup = data.get("setup")
    operator = None if setup is not None else ConstraintOperator.from_name(data["constraint"])
    residuals = _array(data["residuals_mm"])
    if residuals.ndim == 1:
        residuals = residuals.reshape(-1, 1 if operator is None else operator.n_equations)
    held = _array(data["held_values_mm"])
    return IdentificationResult(
        status=IdentificationStatus.from_label(data["status"]),
        message=str(data["message"]),
        geometry=geometry,
        operator=operator,
        parameters=parameters,
        values=_array(data["values_mm"]),
        standard_errors=_array(data["standard_errors_mm"]),
        covariance=_array(data["covariance_mm2"]).reshape(len(data["values_mm"]), len(data["values_mm"])),
        gauge=tuple(data["gauge"]),
        rank=int(data["rank"]),
        unobservable=tuple(data["unobservable"]),
        cost_history=_array(data["cost_history"]),
        value_history=value_history,
        residuals=residuals,
        residual_rms=float(data["residual_rms_mm"]) if data["residual_rms_mm"] is not None else math.nan,
        budget_rms=float(data["budget_rms_mm"]),
        held_values=held.reshape(-1, residuals.shape[1]) if held.size else np.zeros((0, residuals.shape[1])),
        budget=ErrorBudget(**data["budget_mm"]),
        nfev=int(data["nfev"]),
        wall=float(data["wall_s"]),
        backlash={leg: (float(v), float(e)) for leg, (v, e) in data["backlash_mm"].items()},
        warnings=tuple(data["warnings"]),
        converged=bool(data.get("converged", geometry is not None)),
        equations=int(data.get("equations", 0)),
        unknowns=int(data.get("unknowns", 0)),
        chi2=math.nan if data.get("chi2") is None else float(data["chi2"]),
        chi2_p=math.nan if data.get("chi2_p") is None else float(data["chi2_p"]),
        accuracy=PredictedAccuracy(**data["accuracy"]) if data.get("accuracy") else None,
        workspace=Workspace.from_dict(data["workspace"]) if data.get("workspace") else Workspace(),
        tolerance=float(data["tolerance_mm"]),  # what the verdict was held to: never guessed
        at_bound=tuple(data.get("lost_motion_at_bound") or ()),
        normalised=_array(data.get("normalised") or np.zeros((0, residuals.shape[1]))).reshape(-1, residuals.shape[1]),
        signatures=tuple(SignatureTest.from_dict(test) for test in data.get("signatures") or ()),
        setup=setup,
        units=tuple(data.get("units") or ()),
    )


def save_identification(folder: str | os.PathLike[str], result: IdentificationResult) -> Path:
    return write_text_atomic(Path(folder) / IDENTIFICATION_FILE, _json(identification_to_dict(result)))


def load_identification(folder: str | os.PathLike[str]) -> IdentificationResult:
    """A run folder's ``identification.json``; a key it lacks is a :class:`HexcalError` naming the file and key."""
    path = Path(folder) / IDENTIFICATION_FILE
    data = _read_json(path)
    try:
        return identification_from_dict(data)
    except KeyError as error:
        raise HexcalError(f"{path}: missing key {error} (not written by this hexcal, or edited)") from None
    except HexcalError as error:  # a value the file holds that its class refuses (a negative budget term)
        raise HexcalError(f"{path}: {error}") from None


def save_validation(folder: str | os.PathLike[str], lines: dict[str, ValidationResult]) -> Path:
    return write_text_atomic(
        Path(folder) / VALIDATION_FILE, _json({label: line.to_dict() for label, line in lines.items()})
    )


def load_validation(folder: str | os.PathLike[str]) -> dict[str, ValidationResult]:
    path = Path(folder) / VALIDATION_FILE
    if not path.exists():
        return {}
    return {label: ValidationResult.from_dict(data) for label, data in _read_json(path).items()}
