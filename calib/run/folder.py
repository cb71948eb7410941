"""A run's folder: created only once every input has been checked, replaced only once the new run has measured.

A run writes into its folder as it goes (the measurement file row by row).
:class:`RunFolder` decides what happens to the folder around that:

- a new run may only write into a folder that does not exist or is empty;
- ``force``: an existing run is *moved aside* (to a hidden sibling) before the new
  one starts; it is removed only once the new run holds a measured row
  (``measurements.csv`` with at least one row), and put back on every other exit —
  an error, Ctrl-C or SIGTERM (:mod:`calib.cli` turns SIGTERM into
  :class:`Terminated`) before the first row;
- ``resume``: the folder must hold a run, which is continued in place;
- a run that ends before measuring leaves no folder behind (nor an empty one).

After the block, :attr:`RunFolder.outcome` says which of these happened and
:meth:`RunFolder.stop_message` says it to the user. A replacement cut short by
SIGKILL (nothing can run then) leaves the old run aside: the next run on the same
folder names where it is.
"""

from __future__ import annotations

import enum
import os
import shutil
import tempfile
from pathlib import Path

from calib.errors import HexcalError
from calib.run.layout import MEASUREMENTS_FILE


class RunFolderError(HexcalError):
    """A run folder that cannot be used as asked (exists, is not a run, …)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the process is, so that a run folder is left as it should be (as for Ctrl-C)."""


class Outcome(enum.Enum):
    """What a run folder holds after its run ended (or stopped)."""

    RUNNING = "running"
    #: The new run holds measured rows (kept, resumable), or a resumed run went on in place.
    MEASURED = "measured"
    #: Nothing was measured: the previous run was put back as it was.
    RESTORED = "restored"
    #: Nothing was measured and no run was there before: no folder left.
    REMOVED = "removed"


def measured_rows(folder: Path) -> int:
    """How many whole rows ``folder``'s measurement file holds (0 without one; comments and the header aside)."""
    try:
        text = (folder / MEASUREMENTS_FILE).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return 0
    lines = [line for line in text.splitlines(keepends=True) if line.strip() and not line.startswith("#")]
    return sum(line.endswith("\n") for line in lines[1:])


def left_aside(path: Path) -> list[Path]:
    """Runs of ``path`` left aside by a replacement that was killed (SIGKILL) before it could restore them."""
    return sorted(
        holder / path.name for holder in path.parent.glob(f".{path.name}.replaced-*") if (holder / path.name).is_dir()
    )


class RunFolder:
    """The output folder of one run (see the module's notes).

    Parameters
    ----------
    path : path-like
    force : bool
        Replace an existing run.
    resume : bool
        Continue the run in ``path``.
    option : str
        How the user named the folder (for messages).
    """

    def __init__(
        self, path: str | os.PathLike[str], *, force: bool = False, resume: bool = False, option: str = "--out"
    ) -> None:
        self.path = Path(path)
        self.force, self.resume, self.option = force, resume, option
        self.aside: Path | None = None
        self.outcome = Outcome.RUNNING
        self._created = False
        if force and resume:
            raise RunFolderError(f"{option} {self.path}: --force and --resume exclude each other")
        #: Runs of this folder an earlier, killed replacement left aside (named by every stop message).
        self.orphans = left_aside(self.path)
        if resume:
            if not (self.path / MEASUREMENTS_FILE).is_file():
                raise RunFolderError(
                    f"{option} {self.path}: nothing to resume (no {MEASUREMENTS_FILE}); start the run without --resume"
                    + self._orphan_note()
                )
        elif self.path.exists():
            if not self.path.is_dir():
                raise RunFolderError(f"{option} {self.path}: exists and is not a folder")
            if any(self.path.iterdir()) and not force:
                what = "holds a measurement file" if (self.path / MEASUREMENTS_FILE).exists() else "is not empty"
                raise RunFolderError(
                    f"{option} {self.path}: the folder exists and {what}; use --resume to continue it, "
                    "--force to replace it, or another folder"
                )

    def _orphan_note(self) -> str:
        aside = ", ".join(str(p) for p in self.orphans)
        return f"; an earlier replacement of this run was killed and left the old run aside in {aside}" if aside else ""

    def __enter__(self) -> RunFolder:
        if self.resume:
            return self
        if self.path.exists() and any(self.path.iterdir()):
            # force: keep the old run until the new one has measured
            holder = Path(tempfile.mkdtemp(dir=self.path.parent, prefix=f".{self.path.name}.replaced-"))
            self.aside = holder / self.path.name
            os.replace(self.path, self.aside)
        if not self.path.exists():
            self.path.mkdir(parents=True)
            self._created = True
        return self

    def __exit__(self, kind, error, traceback) -> None:
        # measured, or ended without measuring anything (e.g. nothing left to measure): keep what it wrote
        if self.resume or measured_rows(self.path) > 0 or kind is None:
            self.outcome = Outcome.MEASURED
            if self.aside is not None:  # the new run stands: the old one goes
                shutil.rmtree(self.aside.parent, ignore_errors=True)
                self.aside = None
            return
        # stopped before the first row: leave things as they were
        if self._created or self.aside is not None:
            shutil.rmtree(self.path, ignore_errors=True)
        self.outcome = Outcome.REMOVED
        if self.aside is not None:
            os.replace(self.aside, self.path)
            shutil.rmtree(self.aside.parent, ignore_errors=True)
            self.aside = None
            self.outcome = Outcome.RESTORED

    def stop_message(self, resume_command: str | None) -> str:
        """What a stopped run left, true to :attr:`outcome`.

        ``resume_command`` continues the run with ``--out PATH --resume`` added; None: the run cannot be
        resumed (a set-up's), and ``hexcal identify`` reads its rows.
        """
        rows = measured_rows(self.path)
        if self.outcome is Outcome.RESTORED:
            text = f"stopped before the first measurement: the previous run in {self.path} is kept as it was"
        elif self.outcome is Outcome.REMOVED:
            text = f"stopped before the first measurement: nothing was measured and no folder {self.path} was left"
        elif resume_command is None:
            text = f"stopped: {rows} row(s) are in {self.path / MEASUREMENTS_FILE} (hexcal identify reads them)"
        else:
            file = self.path / MEASUREMENTS_FILE
            held = f"{rows} accepted row(s) are in {file}" if rows else f"{self.path} holds no measured row yet"
            text = f"stopped: {held}; continue with: {resume_command} --out {self.path} --resume"
        return text + self._orphan_note()
