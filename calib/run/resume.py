"""A stopped run's state: what its earlier sessions measured and skipped, read from its files.

:class:`ResumeState` is what a resumed session (``--resume``) starts from: the rows
``measurements.csv`` holds (kept, never measured again), the configurations
``outcomes.csv`` says were skipped, each plane's recorded touch-off and the last
machine time; :func:`resume_hint` says how to continue a stopped run.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from calib.acquisition.measurements import MeasurementError, read_measurements
from calib.run.layout import MEASUREMENTS_FILE, OUTCOMES_FILE
from calib.run.procedure import read_skipped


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
