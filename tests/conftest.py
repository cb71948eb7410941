"""Shared fixtures: the embedded machines, the reference vectors, seeded randomness."""

from __future__ import annotations

import contextlib
import os
import re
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
#: What a stored run's files hold that is not a result: how long it took, and what later commits added or made
#: optional (the approach comparison, off by default since issue 25).
NOT_RESULTS = {"wall_s", "wall_split_s", "approach_comparison_twin", "compare_approaches", "recording"}
#: What issue 27 changed by design: the statement holds at use (either direction, a working period, a tool, on a
#: 5 × 5 × 5 grid) and the truth is taken at least as strictly — its keys and ``accuracy.json``; the measuring, the
#: fit and every other check are compared as before.
AT_USE = {
    *("accuracy", "use", "tool_point_error_um", "accuracy_true", "accuracy.json", "working_period_h", "tool_length"),
    *("grid_per_axis", "message"),  # the statement's grid, and the verdict's words that quote it (its status is kept)
    "bias",  # identification.json's record of the fit's shifts, kept since the ballbar check draws the statement again
    *("chi2_null", "chi2_p"),  # χ² held to the declared sources the equations leave out (its χ² and status are kept)
}
#: A calibrated machine file's line that says the controller compensates the play (issue 27: ``[controller]``).
MACHINE_FILE_HEAD = "# hexcal machine file"
PLAY_LINE = re.compile(r'^(\[controller\]|"backlash[1-6]" = )')
#: What a run measured, and the machine it measured: what issue 27 left as it was whatever the declaration.
MEASURED = {"measurements.csv", "outcomes.csv"}
#: A signature test's figures the rule sets, not the fit: its statistic and p (since issue 27, under every declared
#: source); its name, directions, estimates and unit are compared.
RULE = frozenset({"statistic", "p"})


def machine_lines(text: str) -> list[str]:
    """A machine file's lines, but blank ones and the play compensation issue 27 added (:data:`PLAY_LINE`)."""
    return [line for line in text.splitlines() if line and not PLAY_LINE.match(line)]


def _same(stored, now, tolerance: float, where: str, ignore: frozenset[str] = frozenset()) -> list[str]:
    """Where ``now`` differs from ``stored`` (parsed JSON or CSV cells): numbers within ``tolerance``; keys in
    ``ignore`` (and :data:`NOT_RESULTS`) left out."""
    if isinstance(stored, dict) and isinstance(now, dict):
        differences = []
        for key in sorted(set(stored) | set(now)):
            if key in NOT_RESULTS or key in ignore:
                continue
            if key not in stored or key not in now:
                differences.append(f"{where}.{key}: only in the {'new' if key in now else 'stored'} run")
            else:  # a tolerance in mm holds a figure in µm a thousand times as large
                within = tolerance * (1e3 if key.endswith("_um") else 1.0)
                differences += _same(stored[key], now[key], within, f"{where}.{key}", ignore)
        return differences
    if isinstance(stored, list) and isinstance(now, list):
        if len(stored) != len(now):
            return [f"{where}: {len(now)} items, stored {len(stored)}"]
        return [
            d
            for k, (a, b) in enumerate(zip(stored, now, strict=True))
            for d in _same(a, b, tolerance, f"{where}[{k}]", ignore)
        ]
    if isinstance(stored, str) and isinstance(now, str) and stored != now:
        if stored.startswith(MACHINE_FILE_HEAD):  # a calibrated machine file inside a JSON file
            return _same(machine_lines(stored), machine_lines(now), tolerance, where, ignore)
        try:  # a CSV cell: a number read back from text
            stored, now = float(stored), float(now)
        except ValueError:
            return [f"{where}: {now!r}, stored {stored!r}"]
    if isinstance(stored, (int, float)) and isinstance(now, (int, float)) and not isinstance(stored, bool):
        if stored == now or abs(stored - now) <= tolerance:  # NaN is never the same
            return []
        return [f"{where}: {now!r}, stored {stored!r}"]
    return [] if stored == now else [f"{where}: {now!r}, stored {stored!r}"]


def assert_same_results(
    stored: Path, folder: Path, tolerance: float = 0.0, ignore: frozenset[str] = frozenset(), only: set | None = None
) -> None:
    """Every file of the stored run ``stored`` equals the run folder ``folder``'s, cell for cell.

    JSON files leaf for leaf (but the signature tests added since, and every test's statistic and p, which the
    rule sets: :data:`RULE`), CSV files cell for cell (a trace's header line by line, but its ``model`` line,
    which names a file, and lines added since), TOML files line for line; numbers within ``tolerance`` (0: the
    same float; in mm or the file's unit, and a key named ``*_um`` takes it in µm). A message naming the run
    folder names it ``{run}`` in the stored files. ``ignore``: keys and file names left out (:data:`AT_USE`);
    ``only``: the files compared (:data:`MEASURED`), by name.
    """
    import csv
    import json

    differences = []
    for path in sorted(p for p in stored.rglob("*") if p.is_file() and p.name != "README.md"):
        name = path.relative_to(stored).as_posix()
        if name in ignore or (only is not None and name not in only):
            continue
        new = folder / name
        if not new.is_file():
            differences.append(f"{name}: not written")
            continue
        if path.suffix == ".json":
            old_data = json.loads(path.read_text(encoding="utf-8"))
            new_data = json.loads(new.read_text(encoding="utf-8").replace(json.dumps(str(folder))[1:-1], "{run}"))
            if isinstance(old_data, dict) and isinstance(old_data.get("signatures"), list):  # a test added since
                known = {test["name"] for test in old_data["signatures"]}
                new_data["signatures"] = [test for test in new_data.get("signatures", []) if test["name"] in known]
                for data in (old_data, new_data):  # T and p follow the rule (every declared source, issue 27)
                    data["signatures"] = [{k: v for k, v in t.items() if k not in RULE} for t in data["signatures"]]
        elif path.suffix == ".csv":

            def cells(p: Path) -> list[list[str]]:
                lines = p.read_text(encoding="utf-8").splitlines()
                header = [line for line in lines if line.startswith("#") and not line.startswith("# model:")]
                return [header, *csv.reader(line for line in lines if not line.startswith("#"))]

            old_data, new_data = cells(path), cells(new)
            added = [line for line in new_data[0] if line not in old_data[0]]
            new_data[0] = [line for line in new_data[0] if line not in added]  # a header line added since
        else:
            old_data, new_data = (machine_lines(p.read_text(encoding="utf-8")) for p in (path, new))
        differences += _same(old_data, new_data, tolerance, name, frozenset(ignore))
    assert not differences, f"{len(differences)} results differ from {stored.name}:\n" + "\n".join(differences[:40])
