"""What a session measures: a plate's design or a set-up's, behind one interface (conventions §13, §19).

A session (:func:`calib.run.session.run_session`) takes the same steps for every
calibration — keep the design in the run folder, measure it through the hardware
protocol into ``measurements.csv``, read the file back once, identify, record — and
asks its plan only what differs between the plate (the one-reference set-up, C1/C3)
and a set-up of references: which procedure visits the configurations, how the
file's rows are read, what the identification is over, and whether a validation line
can be run on it.
"""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from calib import defaults
from calib.acquisition.hardware import Machine
from calib.acquisition.measurements import Measurements, MeasurementWriter
from calib.acquisition.setup_measurements import SetupData, setup_data
from calib.design.folder import save_design
from calib.design.mixed import SavedSetupDesign
from calib.design.record import Design
from calib.estimation.result import IdentificationResult
from calib.estimation.setup_fit import SETUP_CAVEAT
from calib.files import make_folder_atomic
from calib.machine.geometry import Geometry
from calib.run.layout import MEASUREMENTS_FILE, OUTCOMES_FILE
from calib.run.procedure import OutcomeLog, ProcedureResult, ProcedureSettings, run_procedure
from calib.run.record import SetupRecord
from calib.run.resume import ResumeState
from calib.run.setup_procedure import SetupVisits
from calib.setup.planes import CalibrationSetup
from calib.setup.references import PROBE, ReferenceSetup


class _Plan:
    """What both plans share: the model they command, and the one procedure into the run folder's files."""

    @property
    def model(self) -> Geometry:
        return self.design.machine

    def measure(
        self, machine: Machine, folder: Path, resume: ResumeState, progress: Callable[[str], None]
    ) -> ProcedureResult:
        """The plan's procedure into ``folder``'s measurement file and outcome log (appending when resuming)."""
        visits, readings = self._visits(progress)
        setup, appending = isinstance(visits, SetupVisits), bool(resume.done or resume.skipped)
        earlier = dict(done=resume.done, skipped=resume.skipped, touch_offs=resume.touch_offs, after=resume.last_time)
        with (
            MeasurementWriter(folder / MEASUREMENTS_FILE, readings, time=True, setup=setup, resume=appending) as writer,
            OutcomeLog(folder / OUTCOMES_FILE, resume=appending) as log,
        ):
            return run_procedure(machine, visits, writer, self.settings, progress=progress, log=log, **earlier)


@dataclasses.dataclass(frozen=True)
class PlatePlan(_Plan):
    """A plate design (C1, C3): the plate's procedure with its approach, and the validation line.

    Attributes
    ----------
    design : Design
    settings : ProcedureSettings
        The procedure's approach, feed and overshoot.
    """

    design: Design
    settings: ProcedureSettings = dataclasses.field(default_factory=ProcedureSettings)

    references: ReferenceSetup | None = dataclasses.field(default=None, init=False)
    #: The validation line runs on the plate's table (``set_table``), not on a placed reference.
    line_reference: str | None = dataclasses.field(default=None, init=False)

    @property
    def travel(self) -> float:
        return self.design.setup.indicator_travel

    @property
    def planned(self) -> int:
        return int(self.design.plane_of.size)

    @property
    def condition_number(self) -> float:
        return self.design.indices().condition_number

    @property
    def approach(self) -> str:
        return self.settings.approach

    @property
    def line_setup(self) -> CalibrationSetup | None:
        """The plate set-up the validation line runs on."""
        return self.design.setup

    def setup_record(
        self, identification: IdentificationResult, clock: float | None, testbed: str | None, recording: str | None
    ) -> None:
        """What a plate's record holds beyond the plate's keys: nothing."""
        return None

    def keep(self, folder: Path) -> None:
        """Write the design into the run folder's ``design/``."""
        save_design(self.design, folder)

    def _visits(self, progress: Callable[[str], None]) -> tuple[Design, int]:
        """What the procedure visits (the plate's design: :class:`calib.run.procedure.PlateVisits`), and its
        readings per row."""
        return self.design, self.design.operator.n_equations

    def read(self, folder: Path, measurements: Measurements) -> Measurements:
        """The data the identification takes from the run's measurement file (read once, ``measurements``)."""
        return measurements

    def source(self, path: Path) -> str:
        """How the identification's messages name the data: the measurement file."""
        return str(path)


@dataclasses.dataclass(frozen=True)
class SetupPlan(_Plan):
    """A set-up design (references beyond the plate): the set-up's procedure, with its approach.

    Attributes
    ----------
    design : SavedSetupDesign
    travel : float, mm
        The indicators' travel (default the default sensing's).
    settings : ProcedureSettings
        Its approach (``"paper"``: both ways, alternately from below and from above, so the fit
        estimates each leg's lost motion; ``"unidirectional"``: one way), feed rate and overshoot
        (:class:`calib.run.setup_procedure.SetupVisits`).
    """

    design: SavedSetupDesign
    travel: float = dataclasses.field(default_factory=lambda: defaults.SENSING.indicator_travel)
    settings: ProcedureSettings = dataclasses.field(default_factory=ProcedureSettings)

    @property
    def approach(self) -> str:
        return self.settings.approach

    @property
    def references(self) -> ReferenceSetup:
        return self.design.setup

    @property
    def line_reference(self) -> str | None:
        """The reference the validation line runs on: one the probe touches face up at level 0 (the plate)."""
        for touch in self.design.setup.touches:
            normal = np.asarray(self.design.setup.reference(touch.reference).normal, dtype=float)
            if touch.mounting == PROBE and 0.0 in touch.levels and normal[2] > 1.0 - 1e-9:
                return touch.reference
        return None

    @property
    def line_setup(self) -> CalibrationSetup | None:
        """The sensing the validation line assumes (the default's, centred under the probe), where it can run."""
        return CalibrationSetup(indicator_travel=self.travel) if self.line_reference is not None else None

    def setup_record(
        self, identification: IdentificationResult, clock: float | None, testbed: str | None, recording: str | None
    ) -> SetupRecord:
        """What a set-up's record holds beyond the plate's keys (``clock``: the machine's at the measuring's end, s;
        ``testbed`` and ``recording``: a virtual run's)."""
        return SetupRecord(
            setup=self.references.name,
            setup_source=self.design.source,
            machine=self.model.name,
            caveat=SETUP_CAVEAT,
            standard_errors=identification.sigma_by_name(),
            units=identification.units_by_name(),
            machine_time_s=None if clock is None else float(clock),
            testbed=testbed,
            recording=recording,
        )

    @property
    def planned(self) -> int:
        return len(self.design.rows.poses)

    @property
    def condition_number(self) -> float | None:
        return self.design.condition_number

    def keep(self, folder: Path) -> None:
        """Copy the design folder into the run folder's ``design/``."""
        make_folder_atomic(folder, lambda staging: shutil.copytree(self.design.folder, staging, dirs_exist_ok=True))

    def _visits(self, progress: Callable[[str], None]) -> tuple[SetupVisits, int]:
        """The set-up's procedure (:class:`calib.run.setup_procedure.SetupVisits`), one reading per row."""
        setup = self.design.setup
        progress(
            f"measuring {len(self.design.rows.poses)} configurations over {len(setup.touches)} touches of set-up "
            f"{setup.name}"
        )
        return SetupVisits(self.model, setup, self.design.rows, self.travel), 1

    def read(self, folder: Path, measurements: Measurements) -> SetupData:
        """The set-up's rows of the run's measurement file (every session's), offsets from mid-travel."""
        return setup_data(measurements, self.design.setup, self.travel, folder / MEASUREMENTS_FILE)

    def source(self, path: Path) -> None:
        """How the identification's messages name the data: by the set-up (its default)."""
        return None


#: Either plan.
Plan = PlatePlan | SetupPlan
