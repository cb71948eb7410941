"""A run folder read back: what a run's files hold, each file read once, when first needed.

:class:`RunContents` is what the report (:mod:`calib.run.report`) and its figures
(:mod:`calib.run.figures`) are made of: the record, the design (a plate's, or a
set-up's design folder), the identification and the validation lines, then what a
virtual run adds (the true errors over the working volume, the resolved profile,
the ballbar traces), all named by :mod:`calib.run.layout`.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import tomllib
from pathlib import Path

import numpy as np

from calib.acquisition.measurements import Measurements, read_measurements
from calib.acquisition.setup_measurements import setup_groups, setup_row_labels
from calib.checks.ballbar import BallbarTrace, read_trace
from calib.checks.validation import ValidationResult
from calib.design.folder import load_design
from calib.design.mixed import SavedSetupDesign, is_setup_design, load_setup_design
from calib.design.record import Design
from calib.errors import HexcalError
from calib.estimation.result import IdentificationResult, row_labels
from calib.run import layout
from calib.run.record import (
    VIRTUAL_KINDS,
    Evaluation,
    RunRecord,
    RunSettings,
    load_identification,
    load_validation,
    read_summary,
)
from calib.setup.references import ReferenceSetup


@dataclasses.dataclass(frozen=True)
class RunContents:
    """A run folder read back: what its report is made of (each file read once, when first needed).

    A plate run's ``design`` is its :class:`~calib.design.record.Design`, a set-up run's its
    :class:`~calib.design.mixed.SavedSetupDesign` (:attr:`setup` says which). Not
    :class:`calib.run.folder.RunFolder`, which decides the folder's life while a run writes it.
    """

    folder: Path
    record: RunRecord
    design: Design | SavedSetupDesign
    identification: IdentificationResult
    validation: dict[str, ValidationResult]
    #: ``summary.json`` as its object (what :func:`calib.run.advice.next_steps` reads).
    summary: dict[str, object] = dataclasses.field(default_factory=dict, repr=False, compare=False)
    #: ``measurements.csv`` as the run read it, when it passes it on (None: read from the folder).
    given_measurements: Measurements | None = dataclasses.field(default=None, repr=False, compare=False)

    @classmethod
    def load(
        cls,
        folder: str | os.PathLike[str],
        *,
        record: RunRecord | None = None,
        measurements: Measurements | None = None,
        design: Design | SavedSetupDesign | None = None,
    ) -> RunContents:
        """The run in ``folder``; ``record``: its record before it is saved, read as ``summary.json`` will say it.

        ``measurements`` and ``design``: the run's ``measurements.csv`` and ``design/``, when already at hand.
        """
        folder = Path(folder)
        if record is None and not (folder / layout.SUMMARY_FILE).is_file():
            raise FileNotFoundError(f"{folder}: not a run folder (no summary.json)")
        summary, settings = read_summary(folder) if record is None else record.as_saved()
        if design is None:
            saved = folder / layout.DESIGN_FOLDER
            design = load_setup_design(saved) if is_setup_design(saved) else load_design(saved)
        if record is None and "setup_source" in summary and not (folder / layout.IDENTIFICATION_FILE).is_file():
            raise HexcalError(
                f"{folder}: a set-up run written before set-up runs kept {layout.IDENTIFICATION_FILE}; its report "
                f"cannot be rebuilt from the folder. Its measurements are all there: identify them again with "
                f"`hexcal identify --setup {summary['setup_source']} --data {folder / layout.MEASUREMENTS_FILE}`, or "
                "run it again"
            )
        read = RunRecord.from_summary(summary, settings)
        return cls(folder, read, design, load_identification(folder), load_validation(folder), summary, measurements)

    @property
    def settings(self) -> RunSettings:
        return self.record.settings

    @property
    def virtual(self) -> bool:
        """A run on the virtual machine (a plate's or a set-up's): its folder holds the truth."""
        return self.record.kind in VIRTUAL_KINDS

    @property
    def evaluation(self) -> Evaluation:
        """A virtual run's evaluation against its truth; an empty one (nothing known) for a driver run's."""
        return self.record.evaluation or Evaluation()

    @property
    def setup(self) -> ReferenceSetup | None:
        """A set-up run's references (None: a plate run, whose :attr:`design` is a plate design)."""
        return self.design.setup if isinstance(self.design, SavedSetupDesign) else None

    @property
    def recording(self) -> str | None:
        """The run's recording file, where it was recorded (a virtual run's; a set-up run's record names it)."""
        if self.record.setup is not None:
            return self.record.setup.recording
        return layout.RECORDING_FILE if self.virtual and self.settings.recording else None

    @functools.cached_property
    def row_labels(self) -> list[str]:
        """Each row of ``measurements.csv`` as the fit's verdict names it (:func:`calib.estimation.result.worst_rows`).

        A plate's by its plane and config columns; a set-up's by its mounting, reference and level, as the
        set-up fit names them (its ``plane`` column is the (touch, level) group).
        """
        data = self.measurements
        if self.setup is None:
            return row_labels(data.plane, data.config)
        groups = np.array(setup_groups(self.setup), dtype=int).reshape(-1, 2)[data.plane]  # (n, 2): touch, level
        return setup_row_labels(self.setup, groups[:, 0], groups[:, 1])

    @functools.cached_property
    def measurements(self) -> Measurements:
        """The run's ``measurements.csv``."""
        if self.given_measurements is not None:
            return self.given_measurements
        return read_measurements(self.folder / layout.MEASUREMENTS_FILE)

    @functools.cached_property
    def true_volume(self) -> dict[str, np.ndarray] | None:
        """A virtual run's true errors per pose of the working volume (``accuracy.json``), or None."""
        path = self.folder / layout.ACCURACY_FILE
        if not path.is_file():
            return None
        data = json.loads(path.read_text(encoding="utf-8"))
        return {key: np.array(value, dtype=float) for key, value in data.items()}

    @functools.cached_property
    def volume_poses(self) -> np.ndarray:
        """The poses (n, 6) of the accuracy statement's working volume for the calibrated model."""
        return self.identification.workspace.poses(self.identification.geometry)

    @functools.cached_property
    def profile(self) -> dict[str, object]:
        """A virtual run's resolved profile of imperfections (``profile.toml``), as data; empty otherwise."""
        path = self.folder / layout.PROFILE_FILE
        return tomllib.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}


def ballbar_traces(folder: Path) -> dict[str, dict[str, BallbarTrace]]:
    """A run's ballbar traces by model, then ``{plane}-{direction}``."""
    traces: dict[str, dict[str, BallbarTrace]] = {}
    for path in sorted((folder / layout.BALLBAR_FOLDER).glob("*.csv")):
        model, _, circle = path.stem.partition("-")
        traces.setdefault(model, {})[circle] = read_trace(path)
    return traces
