"""The accuracy statement as a run records it, and what a virtual run holds against it, typed.

The leaves of :class:`calib.run.record.RunRecord` that ``summary.json`` writes as small
objects: the statement (:class:`StatementRecord`: where it is claimed, what it is held to,
what the error model predicts), and a virtual run's truth — the same statistics true
(:class:`TrueAccuracy`), the tool-point errors over the working volume
(:class:`ToolPointSummary`), the displacement errors of the workspace moves
(:class:`DisplacementErrors`), the ballbar's circular deviations per plane
(:class:`BallbarCircles`) and each screw's identified lead and periodic error against its own
(:class:`ScrewErrors`). Each is read by attribute, its unit in its name, and written
and read by its own ``to_dict``/``from_dict`` under the keys ``summary.json`` has always had.
"""

from __future__ import annotations

import dataclasses

from calib.estimation.accuracy import PredictedAccuracy
from calib.files import json_number
from calib.machine.workspace import Workspace


@dataclasses.dataclass(frozen=True)
class StatementRecord:
    """The accuracy statement of a fit (conventions §17): ``summary.json``'s ``accuracy`` without ``true``.

    Attributes
    ----------
    workspace : Workspace
        Where it is claimed.
    tolerance_um : float
        What its ``max_um`` is held to.
    predicted : PredictedAccuracy or None
        The error model's prediction (None: no converged fit).
    """

    workspace: Workspace = dataclasses.field(default_factory=Workspace)
    tolerance_um: float | None = None
    predicted: PredictedAccuracy | None = None

    def to_dict(self) -> dict[str, object]:
        predicted = self.predicted.to_dict() if self.predicted is not None else None
        return {"workspace": self.workspace.to_dict(), "tolerance_um": self.tolerance_um, "predicted": predicted}

    @classmethod
    def from_dict(cls, data: dict[str, object] | None) -> StatementRecord:
        data = data or {}
        predicted = data.get("predicted")
        return cls(
            workspace=Workspace.from_dict(data["workspace"]) if data.get("workspace") else Workspace(),
            tolerance_um=data.get("tolerance_um"),
            predicted=PredictedAccuracy(**predicted) if predicted else None,
        )


@dataclasses.dataclass(frozen=True)
class TrueAccuracy:
    """The statement's statistics, true: the calibrated machine on the virtual machine over the working volume.

    Attributes
    ----------
    max_um : float
        Largest 3-D tool-point error.
    x_um, y_um, z_um : float
        Largest error along each axis of the identification's {W}.
    orientation_urad : float
        Largest turn of the platform.
    poses : float
        Poses reached.
    grid_per_axis, directions, working_period_h, tool_length_mm, play_compensated
        What it was taken under, as :class:`~calib.estimation.accuracy.PredictedAccuracy` names them
        (a run made before issue 27: 0, ``"extending"``, 0, 0, False).
    """

    max_um: float
    x_um: float
    y_um: float
    z_um: float
    orientation_urad: float
    poses: float
    grid_per_axis: int = 0
    directions: str = "extending"
    working_period_h: float = 0.0
    tool_length_mm: float = 0.0
    play_compensated: bool = False

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, float] | None) -> TrueAccuracy | None:
        if not data:
            return None
        kinds = {"grid_per_axis": int, "directions": str, "play_compensated": bool}
        fields = [f.name for f in dataclasses.fields(cls)]
        return cls(**{name: kinds.get(name, float)(data[name]) for name in fields if name in data})


@dataclasses.dataclass(frozen=True)
class ToolPointSummary:
    """The calibrated machine measured on the virtual machine over the working volume, relative to home (§16).

    ``summary.json``'s ``tool_point_error_um``: ``x``, ``y``, ``z`` (µm, the largest error along
    each axis), ``norm`` (the largest in 3-D), ``rms`` and ``poses`` (reached).
    """

    x_um: float
    y_um: float
    z_um: float
    norm_um: float
    rms_um: float
    poses: float

    def to_dict(self) -> dict[str, float]:
        return dict(zip(_TOOL_POINT_KEYS, dataclasses.astuple(self), strict=True))

    @classmethod
    def from_dict(cls, data: dict[str, float] | None) -> ToolPointSummary | None:
        return cls(*(float(data[key]) for key in _TOOL_POINT_KEYS)) if data else None


#: ``summary.json``'s keys of a :class:`ToolPointSummary`, its fields in order.
_TOOL_POINT_KEYS = ("x", "y", "z", "norm", "rms", "poses")


@dataclasses.dataclass(frozen=True)
class DisplacementErrors:
    """Largest true tool-point displacement error over the workspace moves, commanding with each model, µm.

    ``summary.json``'s ``displacement_error_um``: ``design`` and ``calibrated`` (None: no calibrated model).
    """

    design_um: float
    calibrated_um: float | None = None

    def to_dict(self) -> dict[str, float]:
        return {"design": self.design_um} | ({} if self.calibrated_um is None else {"calibrated": self.calibrated_um})

    @classmethod
    def from_dict(cls, data: dict[str, float] | None) -> DisplacementErrors | None:
        if not data:
            return None
        return cls(float(data["design"]), None if data.get("calibrated") is None else float(data["calibrated"]))


@dataclasses.dataclass(frozen=True)
class BallbarCircles:
    """One plane's circles (ISO 230-4): the circular deviation G, µm, the larger of the two directions.

    Attributes
    ----------
    design_um, calibrated_um : float or None
        Measured by the bar, commanded with the design and the calibrated model (None where the bar
        left its range, a move was refused, or the model did not exist).
    calibrated_truth_um : float or None
        The calibrated circles' G from the true tool points (no instrument errors).
    """

    design_um: float | None = None
    calibrated_um: float | None = None
    calibrated_truth_um: float | None = None

    def to_dict(self) -> dict[str, float | None]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, float | None]) -> BallbarCircles:
        return cls(**{f.name: data.get(f.name) for f in dataclasses.fields(cls)})


@dataclasses.dataclass(frozen=True)
class ScrewErrors:
    """Each leg's identified screw against the virtual machine's own (a fit that estimated the screws), per leg.

    ``summary.json``'s ``screw_errors``. Attributes, each (6,) legs 1–6 or None where the fit did not estimate it:

    lead_ppm, lead_sigma_ppm : tuple of float
        The identified lead scale less the true one, ppm of travel, and the fit's 1σ of it.
    periodic_um, periodic_sigma_um : tuple of float
        The distance between the identified and the true periodic error as vectors (amplitude at phase,
        conventions §19), µm — at least the amplitude's error — and the fit's 1σ of the amplitude (along the
        estimate's own direction: the phase's share of the distance is not in it).
    """

    lead_ppm: tuple[float, ...] | None = None
    lead_sigma_ppm: tuple[float, ...] | None = None
    periodic_um: tuple[float, ...] | None = None
    periodic_sigma_um: tuple[float, ...] | None = None

    def to_dict(self) -> dict[str, list[float]]:
        return {f.name: list(value) for f in dataclasses.fields(self) if (value := getattr(self, f.name)) is not None}

    @classmethod
    def from_dict(cls, data: dict[str, list[float]] | None) -> ScrewErrors | None:
        if not data:
            return None
        # JSON writes a number not known (NaN) as null, which reads back NaN
        return cls(**{f.name: tuple(map(json_number, data[f.name])) for f in dataclasses.fields(cls) if f.name in data})
