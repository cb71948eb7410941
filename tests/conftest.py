"""Shared fixtures: the embedded machines, the reference vectors, seeded randomness."""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
from pathlib import Path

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
    """Designs are computed once per test session, in a private cache (never the user's)."""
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


@pytest.fixture
def spawn():
    """Start processes for a test and kill whatever of them is left when it ends, pass or fail.

    Each process gets its own session (process group), so that its children go too.
    """
    started: list[subprocess.Popen] = []

    def start(command: list[str], **options) -> subprocess.Popen:
        process = subprocess.Popen(command, start_new_session=True, **options)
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
RUNS = {"default_runs", "twin_measurements", "template", "outcomes", "mixed"}


def pytest_collection_modifyitems(config, items) -> None:
    """Mark ``slow`` every test over 5 s: those marked by hand, and those that use a whole run (:data:`RUNS`);
    ``pytest -m "not slow"`` is the fast lane."""
    for item in items:
        if RUNS & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
