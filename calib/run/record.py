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
from calib.estimation.accuracy import MeasurementBias, PredictedAccuracy
from calib.estimation.adequacy import ResidualNull, SignatureTest
from calib.estimation.result import IdentificationResult, IdentificationStatus
from calib.estimation.use import UseConditions
from calib.files import json_number, json_text, write_text_atomic
from calib.machine.geometry import Geometry
from calib.machine.workspace import Workspace
from calib.run.layout import IDENTIFICATION_FILE, SETTINGS_FILE, SUMMARY_FILE, VALIDATION_FILE
from calib.run.statement import (
    BallbarCircles,
    DisplacementErrors,
    ScrewErrors,
    StatementRecord,
    ToolPointSummary,
    TrueAccuracy,
)
from calib.setup.budget import ErrorBudget
from calib.setup.constraints import ConstraintOperator


def _plain(value: object) -> object:
    """A record's value in JSON types: arrays and tuples as lists, typed leaves by their ``to_dict``."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, tuple):
        return [_plain(item) for item in value]
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    return value.to_dict() if hasattr(value, "to_dict") else value


#: How :func:`_read_fields` reads a ``summary.json`` value by its field's type (a ``| None`` one: None stays None).
_READERS = {
    "bool": bool,
    "str": str,
    "int": int,
    "float": json_number,
    "dict": lambda value: dict(value or {}),
    "tuple": lambda value: tuple(value or ()),
    "DisplacementErrors": DisplacementErrors.from_dict,
    "ToolPointSummary": ToolPointSummary.from_dict,
    "ScrewErrors": ScrewErrors.from_dict,
}


def _read_fields(cls: type, summary: dict[str, object], **given: object) -> object:
    """A part of a record from the ``summary.json`` keys named as its fields (but those ``given``), each by its type.

    A field without a default must have its key; one with a default keeps it where its key is missing.
    """
    values = dict(given)
    for field in dataclasses.fields(cls):
        required = field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING
        if field.name in values or not (required or field.name in summary):
            continue
        kind, value = field.type.split("[")[0].removesuffix(" | None"), summary[field.name]
        values[field.name] = None if value is None and field.type.endswith("| None") else _READERS[kind](value)
    return cls(**values)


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
    backlash_estimated_um: dict[str, float] = dataclasses.field(default_factory=dict)
    predicted_standard_errors_um: dict[str, float] = dataclasses.field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    values: dict[str, float] = dataclasses.field(default_factory=dict)
    backlash_um: dict[str, dict[str, float]] = dataclasses.field(default_factory=dict)
    unobservable: tuple[str, ...] = ()
    iterations: int = 0
    nfev: int = 0
    accepted: bool = False
    equations: int = 0
    unknowns: int = 0
    dof: int = 0  # ν of χ²: the equations (a set-up's priors among them) less the unknowns
    chi2: float | None = None
    chi2_p: float | None = None
    lost_motion_at_bound: tuple[str, ...] = ()
    accuracy: StatementRecord = dataclasses.field(default_factory=StatementRecord)

    @classmethod
    def of(cls, result: IdentificationResult, accepted: bool | None = None) -> IdentificationRecord:
        """The record of ``result``; ``accepted``: whether its machine was written (default: it is ``ok``)."""
        named = "converged message constraint rank nfev equations unknowns dof".split()  # the result's own, by name
        return cls(
            **{name: getattr(result, name) for name in named},
            **{name: tuple(getattr(result, name)) for name in ("gauge", "warnings", "unobservable")},
            status=result.status.label,
            residual_rms_um=result.residual_rms * 1e3,
            budget_rms_um=result.budget_rms * 1e3,
            backlash_estimated_um={k: v * 1e3 for k, (v, _) in result.backlash.items()},
            predicted_standard_errors_um=result.lengths_um(result.standard_errors) if result.converged else {},
            values=dict(zip(result.parameters, result.values.tolist(), strict=True)) if result.values.size else {},
            backlash_um={
                leg: {"lost_motion": v * 1e3, "standard_error": e * 1e3} for leg, (v, e) in result.backlash.items()
            },
            iterations=len(result.cost_history),
            accepted=result.success if accepted is None else accepted,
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
    screw_errors : ScrewErrors or None
        Each screw's identified lead and periodic error against the virtual machine's (a fit that estimated them).
    """

    # in the order summary.json has them, but the two the record writes elsewhere (true_values_mm, accuracy.true)
    q_off_error_um: tuple[float, ...] | None = None
    max_param_error_um: float | None = None
    max_param_error_sigma: float | None = None
    parameter_errors_um: dict[str, float] = dataclasses.field(default_factory=dict)
    standard_errors_um: dict[str, float] = dataclasses.field(default_factory=dict)
    displacement_error_um: DisplacementErrors | None = None
    displacement_predicted_um: float | None = None
    displacement_true_over_predicted: float | None = None
    displacement_improvement: float | None = None
    approach_comparison_twin: tuple[dict, ...] | None = None
    tool_point_error_um: ToolPointSummary | None = None
    ballbar: dict[str, BallbarCircles] = dataclasses.field(default_factory=dict)
    screw_errors: ScrewErrors | None = None
    true_values_mm: dict[str, float] = dataclasses.field(default_factory=dict)
    accuracy_true: TrueAccuracy | None = None

    def to_summary(self) -> dict[str, object]:
        """The evaluation's ``summary.json`` keys, in their order; what it does not hold is left out."""
        shown = {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}
        del shown["true_values_mm"], shown["accuracy_true"]
        return {key: value for key, value in shown.items() if value is not None and value != {}}

    @classmethod
    def from_summary(cls, summary: dict[str, object]) -> Evaluation:
        """The evaluation of a virtual run's ``summary.json`` object."""
        ballbar = {
            plane: BallbarCircles.from_dict(circles) for plane, circles in (summary.get("ballbar") or {}).items()
        }
        true = TrueAccuracy.from_dict((summary.get("accuracy") or {}).get("true"))
        return _read_fields(cls, summary, ballbar=ballbar, accuracy_true=true)


@dataclasses.dataclass(frozen=True)
class Timings:
    """Wall time of the run and of its phases, s."""

    wall_s: float = 0.0
    wall_split_s: dict[str, float] = dataclasses.field(default_factory=dict)


# ---------------------------------------------------------------------- the record
#: The kinds of run made on a virtual machine, whose record holds an evaluation against the truth.
VIRTUAL_KINDS = ("virtual", "setup-commission")
#: ``summary.json``'s keys before a virtual run's evaluation and a set-up's keys, in the order runs have always
#: written them: the identification's by its fields' names.
_SUMMARY_KEYS = (
    "kind profile converged accepted status message constraint rank gauge configurations_planned"
    " configurations_accepted configurations_skipped correction_rounds approach residual_rms_um budget_rms_um"
    " backlash_estimated_um condition_number predicted_standard_errors_um standard_errors_um values backlash_um"
    " unobservable iterations nfev warnings validation_design_pv_um validation_calibrated_pv_um equations unknowns"
    " chi2 dof chi2_p lost_motion_at_bound accuracy"
).split()


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """What ran (``settings.json``), read by attribute: lengths in mm, None where the run's kind has no such setting.

    A virtual run's file is the lab's settings, a driver run's the options it ran with (``driver`` names the
    driver); :attr:`values` keeps the file's object whole, so it is written back as it was read.
    """

    values: dict[str, object] = dataclasses.field(default_factory=dict)
    seed: int | None = None
    physics: bool = False
    ideal: bool = False
    recording: bool = False
    driver: str | None = None
    indicator_noise_mm: float | None = None
    indicator_resolution_mm: float | None = None
    flatness_mm: float | None = None
    offset_error_mm: float | None = None
    other_error_mm: float | None = None

    @classmethod
    def from_json(cls, values: dict[str, object]) -> RunSettings:
        """The settings of a ``settings.json`` object (its keys carry no unit: every length in it is in mm)."""
        keys = {field.name: field.name.removesuffix("_mm") for field in dataclasses.fields(cls)[1:]}
        given = {name: values[key] for name, key in keys.items() if values.get(key) is not None}
        return cls(dict(values), **given)

    def to_json(self) -> dict[str, object]:
        """The ``settings.json`` object."""
        return json.loads(json.dumps(self.values))


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """Everything a run reports, typed (``summary.json``).

    Attributes
    ----------
    kind : {"virtual", "driver", "setup-commission", "setup-driver"}
    settings : RunSettings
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
    settings: RunSettings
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
        ident, proc, evaluation = self.identification, self.procedure, self.evaluation
        values = {
            **{f.name: _plain(getattr(ident, f.name)) for f in dataclasses.fields(ident)},
            "kind": self.kind,
            "profile": self.profile,
            "configurations_planned": proc.planned,
            "configurations_accepted": proc.accepted,
            "configurations_skipped": proc.skipped,
            "correction_rounds": dict(proc.correction_rounds),
            "approach": proc.approach,
            "condition_number": self.condition_number,
            "standard_errors_um": dict(ident.predicted_standard_errors_um),
            "validation_design_pv_um": self.validation.design_pv_um,
            "validation_calibrated_pv_um": self.validation.calibrated_pv_um,
            # the truth of the statement: a virtual run's (None: a driver run, or no calibrated machine to hold)
            "accuracy": {**ident.accuracy.to_dict(), "true": _plain(evaluation.accuracy_true) if evaluation else None},
        }
        summary = {key: values[key] for key in _SUMMARY_KEYS}
        if evaluation is not None:
            summary.update(evaluation.to_summary())
            summary["true_values_mm"] = dict(evaluation.true_values_mm)
        if self.setup is not None:
            summary.update(dataclasses.asdict(self.setup))
        summary.update(wall_s=self.timings.wall_s, wall_split_s=dict(self.timings.wall_split_s))
        return summary

    @classmethod
    def from_summary(cls, summary: dict[str, object], settings: dict[str, object]) -> RunRecord:
        """The record of a ``summary.json`` object (and the run's ``settings.json``)."""
        kind = str(summary.get("kind", "virtual"))
        return cls(
            kind=kind,
            settings=RunSettings.from_json(settings),
            condition_number=summary.get("condition_number"),
            procedure=ProcedureRecord(
                planned=int(summary["configurations_planned"]),
                accepted=int(summary["configurations_accepted"]),
                skipped=int(summary.get("configurations_skipped", 0)),
                approach=str(summary.get("approach", "")),
                correction_rounds=dict(summary.get("correction_rounds") or {}),
            ),
            identification=_read_fields(
                IdentificationRecord,
                summary,
                accepted=bool(summary.get("accepted", summary["converged"])),
                accuracy=StatementRecord.from_dict(summary.get("accuracy")),
            ),
            validation=ValidationRecord(
                summary.get("validation_design_pv_um"), summary.get("validation_calibrated_pv_um")
            ),
            evaluation=Evaluation.from_summary(summary) if kind in VIRTUAL_KINDS else None,
            timings=Timings(float(summary.get("wall_s", 0.0)), dict(summary.get("wall_split_s") or {})),
            profile=summary.get("profile"),
            setup=SetupRecord(**{f.name: summary[f.name] for f in dataclasses.fields(SetupRecord)})
            if "setup_source" in summary
            else None,
        )

    def to_json(self) -> str:
        return json_text(self.to_summary())

    def save(self, folder: str | os.PathLike[str]) -> Path:
        return write_text_atomic(Path(folder) / SUMMARY_FILE, self.to_json())

    def as_saved(self) -> tuple[dict[str, object], dict[str, object]]:
        """What :func:`read_summary` will read once this record is saved (its settings as ``settings.json``).

        A run's report, made before its ``summary.json`` is written (once, when every phase is timed),
        so reads exactly what ``hexcal report`` on the folder reads later.
        """
        return json.loads(self.to_json()), self.settings.to_json()


def read_summary(folder: str | os.PathLike[str]) -> tuple[dict[str, object], dict[str, object]]:
    """A run folder's ``summary.json`` and ``settings.json`` (empty when it has none) as objects."""
    folder = Path(folder)
    settings = _read_json(folder / SETTINGS_FILE) if (folder / SETTINGS_FILE).exists() else {}
    return _read_json(folder / SUMMARY_FILE), settings


# ---------------------------------------------------------------------- the identification, whole
def _array(value: object) -> np.ndarray:
    return np.array(value, dtype=float)


#: ``identification.json``'s keys, in the file's order: each holds the result's attribute of its name, a unit suffix
#: aside (``values_mm`` holds ``values``, ``wall_s`` ``wall``), but those :func:`identification_to_dict` names.
_IDENTIFICATION_KEYS = (
    "status message constraint setup units parameters values_mm standard_errors_mm covariance_mm2 gauge rank"
    " unobservable cost_history value_history_mm residuals_mm residual_rms_mm budget_rms_mm held_values_mm budget_mm"
    " nfev wall_s backlash_mm warnings calibrated converged equations unknowns priors chi2 chi2_p chi2_null accuracy"
    " workspace"
    " tolerance_mm lost_motion_at_bound normalised signatures use bias"
).split()


def identification_to_dict(result: IdentificationResult) -> dict[str, object]:
    """Everything of an identification, in JSON types (``identification.json``): the report's input."""
    named = {
        "status": result.status.label,
        "calibrated": result.geometry.to_toml() if result.geometry is not None else None,
        "chi2": None if math.isnan(result.chi2) else result.chi2,
        "chi2_p": None if math.isnan(result.chi2_p) else result.chi2_p,
        "chi2_null": None if result.chi2_null is None else result.chi2_null.to_dict(),
        "lost_motion_at_bound": list(result.at_bound),
        "bias": None if result.bias is None else _bias_dict(result.bias),
    }
    keys = [key for key in _IDENTIFICATION_KEYS if result.setup is not None or key not in ("setup", "units", "priors")]
    attribute = {key: key.removesuffix("_mm2").removesuffix("_mm").removesuffix("_s") for key in keys}
    return {key: named[key] if key in named else _plain(getattr(result, attribute[key])) for key in keys}


def _bias_dict(bias: MeasurementBias) -> dict[str, object]:
    """How the fit's systematic sources shifted it (∂θ̂/∂s per leg's lead scale, ∂θ̂/∂ per joint's offset and per
    leg's drift rate)."""
    extra = {name: None if getattr(bias, name) is None else getattr(bias, name).tolist() for name in ("at_use", "heat")}
    return {"lead": bias.lead.tolist(), **extra}


def _bias(data: dict[str, object] | None) -> MeasurementBias | None:
    if not data:
        return None
    extra = [data.get(name) for name in ("at_use", "heat")]  # files before the heat's: none
    return MeasurementBias(_array(data["lead"]), *(None if value is None else _array(value) for value in extra))


def identification_from_dict(data: dict[str, object]) -> IdentificationResult:
    """The :class:`IdentificationResult` of :func:`identification_to_dict`, exactly."""
    parameters, calibrated, setup = tuple(data["parameters"]), data.get("calibrated"), data.get("setup")
    geometry = Geometry.from_toml(calibrated, source=IDENTIFICATION_FILE) if calibrated else None
    operator = None if setup is not None else ConstraintOperator.from_name(data["constraint"])
    residuals = _array(data["residuals_mm"])
    if residuals.ndim == 1:
        residuals = residuals.reshape(-1, 1 if operator is None else operator.n_equations)
    readings = residuals.shape[1]  # per row: the held values' and the normalised residuals' too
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
        value_history=_array(data["value_history_mm"]).reshape(-1, len(parameters)),
        residuals=residuals,
        residual_rms=json_number(data["residual_rms_mm"]),
        budget_rms=float(data["budget_rms_mm"]),
        held_values=_array(data["held_values_mm"]).reshape(-1, readings),
        budget=ErrorBudget(**data["budget_mm"]),
        nfev=int(data["nfev"]),
        wall=float(data["wall_s"]),
        backlash={leg: (float(v), float(e)) for leg, (v, e) in data["backlash_mm"].items()},
        warnings=tuple(data["warnings"]),
        converged=bool(data.get("converged", geometry is not None)),
        equations=int(data.get("equations", 0)),
        unknowns=int(data.get("unknowns", 0)),
        priors=int(data.get("priors", 0)),
        chi2=json_number(data.get("chi2")),
        chi2_p=json_number(data.get("chi2_p")),
        chi2_null=ResidualNull.from_dict(data["chi2_null"]) if data.get("chi2_null") else None,
        accuracy=PredictedAccuracy(**data["accuracy"]) if data.get("accuracy") else None,
        workspace=Workspace.from_dict(data["workspace"]) if data.get("workspace") else Workspace(),
        tolerance=float(data["tolerance_mm"]),  # what the verdict was held to: never guessed
        at_bound=tuple(data.get("lost_motion_at_bound") or ()),
        normalised=_array(data.get("normalised") or []).reshape(-1, readings),
        signatures=tuple(SignatureTest.from_dict(test) for test in data.get("signatures") or ()),
        setup=setup,
        units=tuple(data.get("units") or ()),
        use=UseConditions.from_dict(data.get("use")) if data.get("use") else UseConditions(directions="extending"),
        bias=_bias(data.get("bias")),
    )


def save_identification(folder: str | os.PathLike[str], result: IdentificationResult) -> Path:
    return write_text_atomic(Path(folder) / IDENTIFICATION_FILE, json_text(identification_to_dict(result)))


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
    except (TypeError, ValueError) as error:  # a value of the wrong kind (a word where a number belongs)
        raise HexcalError(f"{path}: a value is not what this hexcal writes ({error}); was it edited?") from None


def save_validation(folder: str | os.PathLike[str], lines: dict[str, ValidationResult]) -> Path:
    return write_text_atomic(
        Path(folder) / VALIDATION_FILE, json_text({label: line.to_dict() for label, line in lines.items()})
    )


def load_validation(folder: str | os.PathLike[str]) -> dict[str, ValidationResult]:
    path = Path(folder) / VALIDATION_FILE
    if not path.exists():
        return {}
    return {label: ValidationResult.from_dict(data) for label, data in _read_json(path).items()}
