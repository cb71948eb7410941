"""Shared fixtures: the embedded machines, the reference vectors, seeded randomness."""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
from pathlib import Path

if os.environ.get("PYTEST_XDIST_WORKER"):
    # Each pytest-xdist worker is one of the cores: numba's threads of its own would only contend with the other
    # workers, and its OpenMP threads spin while they wait (a design search ten times slower). Set before numba
    # loads; the processes a test starts inherit it. The results are the same (OpenBLAS's thread count is left:
    # it changes results in the last bits).
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np
import pytest

from calib import Geometry

# A copy of ../shared/reference: vectors from an independent implementation of the model.
REFERENCE = Path(__file__).resolve().parent / "reference"


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    return REFERENCE


@pytest.fixture(scope="session", autouse=True)
def design_cache(tmp_path_factory):
    """Designs are computed once per test session, in a private cache (never the user's).

    Under pytest-xdist the workers share it (their temporary folders' common parent): a design one worker
    searched, the others read, and two asking at once search it once (the cache's lock).
    """
    if os.environ.get("PYTEST_XDIST_WORKER"):
        folder = tmp_path_factory.getbasetemp().parent / "design-cache"
        folder.mkdir(exist_ok=True)
    else:
        folder = tmp_path_factory.mktemp("design-cache")
    previous = os.environ.get("HEXCAL_CACHE")
    os.environ["HEXCAL_CACHE"] = str(folder)
    yield folder
    if previous is None:
        os.environ.pop("HEXCAL_CACHE", None)
    else:
        os.environ["HEXCAL_CACHE"] = previous


@pytest.fixture(scope="session")
def design() -> Geometry:
    return Geometry.load("pmc-design")


@pytest.fixture(scope="session")
def reference_machine(reference_dir: Path) -> Geometry:
    return Geometry.load(reference_dir / "reference-machine.toml")


@pytest.fixture(scope="session")
def reference_poses(reference_dir: Path) -> dict[str, np.ndarray]:
    data = np.genfromtxt(reference_dir / "poses-and-encoders.csv", delimiter=",", names=True)
    return {
        "poses": np.column_stack([data[c] for c in ("wx_rad", "wy_rad", "wz_rad", "px_mm", "py_mm", "pz_mm")]),
        "dq": np.column_stack([data[f"dq{i}_mm"] for i in range(1, 7)]),
        "probe": np.column_stack([data[c] for c in ("probe_x_mm", "probe_y_mm", "probe_z_mm")]),
    }


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20030303)


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture
def spawn():
    """Start processes for a test and kill whatever of them is left when it ends, pass or fail.

    Each process gets its own session (process group), so that its children go too, and SIGINT's default
    disposition: a suite started as a background job ignores SIGINT, and a child would inherit that, so a test
    that stops it with SIGINT (Ctrl-C) would wait on it for ever.
    """
    started: list[subprocess.Popen] = []

    def start(command: list[str], **options) -> subprocess.Popen:
        process = subprocess.Popen(command, start_new_session=True, preexec_fn=_default_sigint, **options)
        started.append(process)
        return process

    yield start
    for process in started:
        if process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=60)
        for stream in (process.stdin, process.stdout, process.stderr):
            if stream is not None:
                stream.close()


def read_line(stream, timeout: float) -> str:
    """The next line of a process's pipe, or an AssertionError after ``timeout`` s (never a hang)."""
    ready, _, _ = select.select([stream], [], [], timeout)
    assert ready, f"no line within {timeout:g} s"
    return stream.readline()


#: Module- and session-scoped fixtures that run a whole commissioning (or the README's runs): a test that uses
#: one is slow however quick its own body, since run alone it pays for the run.
RUNS = {
    "default_runs",
    "twin_measurements",
    "template",
    "outcomes",
    "mixed",
    "pool_study",
    "killed",
    "dask_cluster",
    "setup_twin_run",
    "twin_run",
}


def pytest_collection_modifyitems(config, items) -> None:
    """Mark ``slow`` every test over 5 s: those marked by hand, and those that use a whole run (:data:`RUNS`);
    ``pytest -m "not slow"`` is the fast lane.

    Under pytest-xdist (``-n``, with ``--dist loadgroup``) the tests that read one such run are one group, sent
    to one worker, so the run is made once; every other test goes to whichever worker is free.
    """
    for item in items:
        runs = sorted(RUNS & set(getattr(item, "fixturenames", ())))
        if runs:
            item.add_marker(pytest.mark.slow)
            item.add_marker(pytest.mark.xdist_group(f"{item.module.__name__}:{runs[0]}"))


#: Runs made on e1cae5a, the commit before issue 25 (``tests/stored-runs/README.md``): what a run finds must not
#: change when the code that finds it is made faster.
STORED_RUNS = Path(__file__).resolve().parent / "stored-runs"
#: What a run measured: its measuring is compared with a stored run's; its fit follows the error model, which
#: issues since have changed (the declaration, issue 27; the table's field, conventions §17).
MEASURED = ("measurements.csv", "outcomes.csv")


def _cell_differences(stored: list[list[str]], now: list[list[str]], tolerance: float, where: str) -> list[str]:
    """Where the CSV rows ``now`` differ from ``stored``: numbers within ``tolerance``, other cells as text."""
    if len(stored) != len(now):
        return [f"{where}: {len(now)} rows, stored {len(stored)}"]
    differences = []
    for k, (old_row, new_row) in enumerate(zip(stored, now, strict=True)):
        if len(old_row) != len(new_row):
            differences.append(f"{where}[{k}]: {len(new_row)} cells, stored {len(old_row)}")
            continue
        for j, (old, new) in enumerate(zip(old_row, new_row, strict=True)):
            try:  # a number read back from text; NaN is never the same
                same = old == new or abs(float(old) - float(new)) <= tolerance
            except ValueError:
                same = old == new
            if not same:
                differences.append(f"{where}[{k}][{j}]: {new!r}, stored {old!r}")
    return differences


def assert_same_results(stored: Path, folder: Path, tolerance: float = 0.0) -> None:
    """The stored run ``stored`` and the run folder ``folder`` measured the same, cell for cell (:data:`MEASURED`).

    Numbers within ``tolerance`` (0: the same float; in the file's unit, mm).
    """
    import csv

    differences = []
    for name in MEASURED:
        old, new = stored / name, folder / name
        if not new.is_file():
            differences.append(f"{name}: not written")
            continue
        rows = [list(csv.reader(path.read_text(encoding="utf-8").splitlines())) for path in (old, new)]
        differences += _cell_differences(*rows, tolerance, name)
    assert not differences, f"{len(differences)} results differ from {stored.name}:\n" + "\n".join(differences[:40])
