"""Monte Carlo studies: seeds, process pool vs Dask, kill and resume, failures as rows.

What costs here is starting processes (every pool or cluster worker imports the testbed: seconds) and the runs
(seconds each, most of it the ballbar, twice as long when the fit converges). So the studies are as small as
what they check allows, their runs cut short by a time limit where only their seeds matter, and shared by
module-scoped fixtures: one study run by ``hexcal study run`` on the process pool (:func:`pool_study`: the
identical-rows and the summary tests read it), one study killed part-way and resumed (:func:`killed`: the
resume and the orphaned-workers tests read it), and one Dask cluster for every test that needs a scheduler's
address (:func:`dask_cluster`). No test sleeps to wait: progress lines, pidfds and the studies' own progress
callbacks say when something happened.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import os
import re
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dask.distributed")

from calib.cli import EXIT_USER_ERROR, main
from calib.errors import HexcalError
from calib.setup.references import ReferenceSetup
from testbed.lab.study import RESULT_COLUMNS, STUDY_FILE, THREAD_ENVIRONMENT, _check_folder, read_rows, run_study
from testbed.lab.study_factors import Study, parse_factor, run_seed
from testbed.lab.study_summary import flat_row, write_summary

TIMING = {"wall_s", "worker_peak_mb", "worker"}  # where and how fast a run ran, not what it found
HEXCAL = str(Path(sys.executable).with_name("hexcal"))
#: /proc, to see a process group's members, and pidfds, to wait for them to end (Linux).
PIDFD = Path("/proc/self/stat").exists() and hasattr(os, "pidfd_open")

#: The study the pool and the cluster must agree on: two cells of a float factor (given as "0,5"), runs that
#: converge (C3 on 3 planes × 12 is about the smallest design that does), one run per cell.
POOL_STUDY = [
    "--runs",
    "1",
    "--factor",
    "constraint=C3",
    "--factor",
    "planes=3",
    "--factor",
    "per_plane=12",
    "--factor",
    "backlash_um=0,5",
]
POOL_SEED = 5
#: Runs for what is about orchestration, not accuracy: a small design (the fit is refused: too few equations).
CHEAP = {"constraint": ["C3"], "planes": [3], "per_plane": [6]}
CHEAP_OPTIONS = ["--factor", "constraint=C3", "--factor", "planes=3", "--factor", "per_plane=6"]
#: A time limit (s) for runs that need only last a little: each ends after about this long, as a row "timed out".
SHORT = 0.5
#: The killed study: killed once two of its runs are written. It cannot have finished by then: the run its
#: worker started when the second was written lasts KILLED_TIMEOUT s (the time limit every run reaches).
KILLED_RUNS, KILLED_SEED, KILLED_TIMEOUT = 4, 3, 1.0


def _strip(rows):
    return sorted(({k: v for k, v in r.items() if k not in TIMING} for r in rows), key=lambda r: (r["cell"], r["run"]))


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """This process drives the studies (it searches their designs): one numba thread, as a study's workers have.

    The parallel kernels' threads wait for each other: on two cores busy with other work, a design that takes a
    second on one thread takes ten on two. The designs are the same either way.
    """
    import numba

    previous = numba.get_num_threads()
    numba.set_num_threads(1)  # this thread's: the one the drivers run in
    yield
    numba.set_num_threads(previous)


@pytest.fixture(scope="module")
def pool_study(tmp_path_factory) -> tuple[Path, int]:
    """:data:`POOL_STUDY` run by ``hexcal study run`` on a local pool of two workers: its folder and exit status."""
    out = tmp_path_factory.mktemp("pool-study") / "study"
    status = main(["study", "run", *POOL_STUDY, "--seed", str(POOL_SEED), "--workers", "2", "--out", str(out)])
    return out, status


@pytest.fixture(scope="module")
def dask_cluster():
    """A Dask cluster of two worker processes, one thread each, pinned as ``--scheduler local`` pins its own."""
    from dask.distributed import LocalCluster

    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
        env=THREAD_ENVIRONMENT,
        silence_logs=50,
    ) as cluster:
        yield cluster


def test_pool_and_local_cluster_give_identical_rows(pool_study, tmp_path):
    out, status = pool_study
    assert status == 0
    study = Study.from_dict(json.loads((out / "study.json").read_text()))
    assert study == Study(
        {"constraint": ["C3"], "planes": [3], "per_plane": [12], "backlash_um": [0.0, 5.0]}, runs=1, seed=POOL_SEED
    )
    pool = read_rows(out)
    cluster = run_study(study, tmp_path / "dask", workers=2, scheduler="local")
    assert len(pool) == 2
    assert _strip(pool) == _strip(cluster)
    assert all(set(RESULT_COLUMNS) <= set(row) for row in pool)  # the columns a set-up's row has too
    assert all(r["converged"] for r in pool)
    seeds = {(r["cell"], r["run"]): r["seed"] for r in pool}
    assert seeds == {(c, 0): run_seed(POOL_SEED, c, 0) for c in range(2)}
    assert len(set(seeds.values())) == 2


def test_summary_and_cli(pool_study, capsys):
    out, status = pool_study
    assert status == 0
    capsys.readouterr()
    assert main(["study", "summarize", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "backlash_um=0.0" in printed and "backlash_um=5.0" in printed  # the varied factor, typed from "0,5"
    assert main(["study", "summarize", str(out), "--json"]) == 0
    cells = json.loads(capsys.readouterr().out)["cells"]
    with open(out / "summary.csv", newline="") as stream:
        header = next(csv.reader(stream))
    assert len(cells) == 2 and all(set(header) <= set(cell) for cell in cells)
    for name in ("summary.csv", "results.csv", "results.parquet", "distributions.png", "predicted-vs-empirical.png"):
        assert (out / name).exists()
    # one column per parameter, numbers at their precision, the same table in Parquet
    import pyarrow.parquet as pq

    rows = read_rows(out)
    with open(out / "results.csv", newline="") as stream:
        written = list(csv.DictReader(stream))
    parquet = pq.read_table(out / "results.parquet").to_pylist()
    assert len(written) == len(parquet) == len(rows) == 2
    assert all(row["parameter_errors_um"] and row["standard_errors_um"] for row in rows)  # converged: columns to check
    for row, line, typed in zip(sorted(rows, key=lambda r: (r["cell"], r["run"])), written, parquet, strict=True):
        for name, error in row["parameter_errors_um"].items():
            assert float(line[f"error_{name}_um"]) == pytest.approx(error, rel=1e-11, abs=1e-9)
            assert typed[f"error_{name}_um"] == error
            assert typed[f"sigma_{name}_um"] == row["standard_errors_um"][name]
        assert typed["seed"] == row["seed"] and typed["status"] == row["status"]
    numbers = [value for line in written for value in line.values() if re.fullmatch(r"-?[0-9.]+(e-?[0-9]+)?", value)]
    assert numbers and max(len(value.lstrip("-").split("e")[0].replace(".", "").strip("0")) for value in numbers) <= 12
    # a different study in the same folder is refused, not mixed in
    assert main(["study", "run", "--runs", "3", "--factor", "constraint=C3", "--out", str(out)]) == EXIT_USER_ERROR
    assert "different study" in capsys.readouterr().err


def test_a_resumed_study_names_the_runs_other_code_made(pool_study, monkeypatch):
    """Each row records the code that made it (a digest of hexcal's sources): resuming a finished study says how
    many of its runs other code made, and keeps them (they are the user's)."""
    import testbed.lab.study

    out, _ = pool_study
    study = Study.from_dict(json.loads((out / "study.json").read_text()))
    rows = read_rows(out)
    assert {row["code"] for row in rows} == {testbed.lab.study.code_digest()}
    said: list[str] = []
    run_study(study, out, progress=said.append)
    assert "resuming: 2 of 2 runs already done" in said
    monkeypatch.setattr(testbed.lab.study, "code_digest", lambda: "other")
    said.clear()
    assert _strip(run_study(study, out, progress=said.append)) == _strip(rows)
    assert any(line.startswith("resuming: 2 of 2 runs already done (2 made by other code than this") for line in said)


def test_the_code_digest_follows_the_files_text_not_where_they_are(tmp_path, monkeypatch):
    """The same files elsewhere (an installed copy's MJCF) give the same digest; a changed file another."""
    import shutil

    import testbed.lab.study
    import testbed.model

    here = testbed.lab.study.code_digest.__wrapped__()
    copy = tmp_path / "mjcf"
    shutil.copytree(testbed.model.mjcf_dir(), copy)
    monkeypatch.setattr(testbed.model, "mjcf_dir", lambda: copy)
    assert testbed.lab.study.code_digest.__wrapped__() == here
    (copy / "scene.xml").write_text((copy / "scene.xml").read_text() + "<!-- changed -->\n")
    assert testbed.lab.study.code_digest.__wrapped__() != here


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("noise", "expected name=value"),
        ("colour=red", "unknown factor"),
        ("planes=two", "expected int"),
        ("constraint=C2", "C1 or C3"),
        ("testbed=real", "twin or physics"),
    ],
)
def test_bad_factors(text, message):
    with pytest.raises(ValueError, match=message):
        parse_factor(text)


def test_a_scheduler_without_workers_is_a_clear_error_within_the_timeout(tmp_path):
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=0, processes=False, dashboard_address=":0") as cluster:
        started = time.perf_counter()
        with pytest.raises(HexcalError, match="no worker joined within 1 s"):
            run_study(
                Study({}, runs=1, plain_seeds=True),
                tmp_path / "s",
                scheduler=cluster.scheduler_address,
                worker_timeout=1.0,
            )
        assert time.perf_counter() - started < 30.0
    assert not list((tmp_path / "s").glob("results*"))  # nothing run, nothing half-written


@pytest.mark.slow  # over 5 s alone: this process's first design and run, then the study's wait for a worker
def test_losing_every_worker_is_a_clear_error_within_the_timeout(tmp_path):
    from dask.distributed import LocalCluster

    study = Study(CHEAP, runs=4, seed=14, timeout=SHORT)  # runs that last, but not long
    out, lost = tmp_path / "gone", []
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0") as cluster:

        def progress(line: str) -> None:
            if not lost and read_rows(out):
                lost.append(time.perf_counter())
                cluster.scale(0)

        with pytest.raises(HexcalError, match="every worker is gone and none joined within 1 s"):
            run_study(study, out, scheduler=cluster.scheduler_address, progress=progress, worker_timeout=1.0)
        assert lost and time.perf_counter() - lost[0] < 60.0
    assert 1 <= len(read_rows(out)) < 4  # what was written stays


# ---------------------------------------------------------------------- a study killed part-way
def _stat(pid: int) -> tuple[str, int] | None:
    """A process's state and process group, from /proc (None once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return fields[0], int(fields[2])


def _live_members(group: int) -> list[int]:
    """Processes of a process group that are still alive (zombies excluded), from /proc."""
    members = []
    for stat in Path("/proc").glob("[0-9]*"):
        state = _stat(int(stat.name)) if stat.name.isdigit() else None
        if state is not None and state[1] == group and state[0] != "Z":
            members.append(int(stat.name))
    return members


def _wait_until_gone(group: int, timeout: float) -> None:
    """Return once every live member of the process group ``group`` has ended, or after ``timeout`` s.

    Waits on each member's pidfd (readable when it ends): the wait ends with the last of them, not a poll later.
    """
    handles = []
    try:
        for pid in _live_members(group):
            try:
                handle = os.pidfd_open(pid)
            except ProcessLookupError:
                continue
            if (_stat(pid) or ("", -1))[1] != group:  # gone since, its pid perhaps another's: nothing to wait for
                os.close(handle)
                continue
            handles.append(handle)
        deadline = time.monotonic() + timeout
        waiting = list(handles)
        while waiting:
            ready, _, _ = select.select(waiting, [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                return  # the caller's check says which are left
            waiting = [handle for handle in waiting if handle not in ready]
    finally:
        for handle in handles:
            os.close(handle)


def _runs_done(stream, total: int, timeout: float) -> Iterator[int]:
    """How many of a study's ``total`` runs are done, at each of its progress lines, as they are written.

    Reads its standard error (``stream``: a pipe) without polling; a run's part file is written before its
    line. AssertionError when ``timeout`` s pass, or when the study ends first.
    """
    pattern = re.compile(rf"(\d+)/{total} runs done".encode())
    deadline, pending, said = time.monotonic() + timeout, b"", b""
    while True:
        *lines, pending = pending.split(b"\n")
        for line in lines:
            if match := pattern.search(line):
                yield int(match[1])
        ready, _, _ = select.select([stream], [], [], max(0.0, deadline - time.monotonic()))
        assert ready, f"no progress within {timeout:g} s; the study said: {said[-2000:]!r}"
        chunk = os.read(stream.fileno(), 65536)
        assert chunk, f"the study ended first; it said: {said[-2000:]!r}"
        pending, said = pending + chunk, said + chunk


@dataclasses.dataclass(frozen=True)
class Killed:
    """What :func:`killed` saw."""

    out: Path
    members: list[int]  # the study's process group once it had a result (empty without PIDFD)
    left: list[int]  # what of the group was still alive once its members ended or 60 s passed
    parts: dict[str, str]  # the part files after the kill: name → text
    resumed: int  # the resume's exit status


@pytest.fixture(scope="module")
def killed(tmp_path_factory, dask_cluster) -> Killed:
    """``hexcal study run`` on a pool of two workers, the study process alone SIGKILLed once two runs are written
    (it cannot shut its pool down), then the same study run again into its folder (on the cluster: a study
    resumes wherever it runs)."""
    out = tmp_path_factory.mktemp("killed") / "study"
    arguments = ["study", "run", "--runs", str(KILLED_RUNS), *CHEAP_OPTIONS, "--seed", str(KILLED_SEED)]
    arguments += ["--timeout", str(KILLED_TIMEOUT), "--out", str(out)]
    process = subprocess.Popen(
        [HEXCAL, *arguments, "--workers", "2"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,  # its own process group: the pool's workers with it
        env={**os.environ, **THREAD_ENVIRONMENT},  # its driver on one thread too (:func:`one_thread`)
    )
    members, left = [], []
    try:
        done = _runs_done(process.stderr, KILLED_RUNS, timeout=240)
        next(count for count in done if count >= 1)
        members = _live_members(process.pid) if PIDFD else []  # once it has a result: its workers are up
        next(count for count in done if count >= 2)
        os.kill(process.pid, signal.SIGKILL)
        process.wait()
        if PIDFD:
            _wait_until_gone(process.pid, timeout=60)
            left = _live_members(process.pid)
        parts = {path.name: path.read_text() for path in (out / "results").glob("*.json")}
    finally:
        with contextlib.suppress(ProcessLookupError):  # whatever of the group is left, pass or fail
            os.killpg(process.pid, signal.SIGKILL)  # (a process group's id is not reused while it has members)
        process.wait()
        process.stderr.close()
    resumed = main([*arguments, "--scheduler", dask_cluster.scheduler_address])
    return Killed(out, members, left, parts, resumed)


def test_killed_study_resumes_with_every_seed_once(killed):
    parts = killed.parts
    assert 2 <= len(parts) < KILLED_RUNS, "the study should have been killed part-way"
    for text in parts.values():
        json.loads(text)  # every part is whole
    assert killed.resumed == 0
    rows = read_rows(killed.out)
    assert sorted((r["cell"], r["run"]) for r in rows) == [(0, k) for k in range(KILLED_RUNS)]
    assert sorted(r["seed"] for r in rows) == sorted(run_seed(KILLED_SEED, 0, k) for k in range(KILLED_RUNS))
    for name, text in parts.items():  # a finished run is not run again
        assert (killed.out / "results" / name).read_text() == text


@pytest.mark.skipif(not PIDFD, reason="needs /proc and pidfd_open")
def test_a_killed_study_takes_its_pool_workers_with_it(killed):
    assert len(killed.members) >= 3, "the study and its two workers should be running"
    assert killed.left == [], "pool workers outlived the study that started them"


# ---------------------------------------------------------------------- on one Dask cluster
def test_a_run_past_its_deadline_is_a_failed_row(tmp_path, dask_cluster):
    # the plate's run and a set-up's (by its embedded name): the deadline holds for both
    study = Study({**CHEAP, "setup": ["", "plate+square"]}, runs=2, seed=1, timeout=0.0)
    rows = run_study(study, tmp_path / "late", scheduler=dask_cluster.scheduler_address)
    assert len(rows) == 4 and sorted(r["setup"] for r in rows) == ["", "", "plate+square", "plate+square"]
    assert all(r["status"] == "timed out" and not r["converged"] and "timed out" in r["error"] for r in rows)
    table = write_summary(tmp_path / "late")
    assert [cell["failure_rate"] for cell in table] == [1.0, 1.0]


def _smaller_set_up(name: str, per_level: int, path: Path) -> Path:
    """The embedded set-up ``name`` as a set-up file, every touch with ``per_level`` configurations per level."""
    from calib import _toml

    setup = ReferenceSetup.load(name)

    def table(item) -> dict[str, object]:  # a [[table]] of the file: the item's fields that are set
        return {f.name: getattr(item, f.name) for f in dataclasses.fields(item) if getattr(item, f.name) is not None}

    assert not setup.standards and not setup.lead_model  # what the file below leaves out
    data = {
        "name": f"{setup.name}-{per_level}",
        "description": f"{setup.name} with {per_level} configurations per level",
        "reference": [table(reference) for reference in setup.references],
        "mounting": [table(mounting) for mounting in setup.mountings],
        "square": [table(square) for square in setup.squares],
        "touch": [table(dataclasses.replace(touch, per_level=per_level)) for touch in setup.touches],
        "periodic_model": True,  # each screw's periodic error estimated: the row holds it against the truth
    }
    path.write_text(_toml.dumps(data))
    return path


def test_a_set_up_is_a_study_factor_with_the_plate_s_columns(tmp_path, dask_cluster):
    # plate+square with 30 configurations per level (enough for the six lost motions and the screws' periodic errors
    # it estimates, approached both ways): a shorter run, and a smaller design of its plate to search (C1, 3 heights
    # × 25: made the cell's, so the driver searches it and the run reads it from the cache)
    setup = _smaller_set_up("plate+square", 30, tmp_path / "setup.toml")
    study = Study({"setup": [str(setup)], "testbed": ["twin"], "per_plane": [25]}, runs=1, seed=2)
    (row,) = run_study(study, tmp_path / "setups", scheduler=dask_cluster.scheduler_address)
    assert row["setup"] == str(setup) and row["converged"] and row["error"] == "", (row.get("error"), row["status"])
    assert set(RESULT_COLUMNS) <= set(row)  # one row schema: the plate's columns, what it has no record of empty
    assert row["validation_design_pv_um"] > 100.0  # the plate's line, on its plate: the design model is mm off
    assert not row["parameter_errors_um"]  # no record of them: its unknowns are the set-up's
    assert row["predicted_max_um"] > 0.0 and row["true_max_um"] > 0.0
    # the screws the fit estimated, per leg against the twin's (the precision profile's 1 µm at a random phase)
    errors, sigma = np.array(row["periodic_error_um"]), np.array(row["periodic_sigma_um"])
    assert row["lead_error_ppm"] is None and errors.shape == sigma.shape == (6,)
    assert np.all(sigma > 0.0) and np.all(errors < 4.0 * sigma + 0.1), (errors, sigma)
    flat = flat_row(row)
    assert [flat[f"periodic_error_um_leg{leg}"] for leg in range(1, 7)] == row["periodic_error_um"]
    # most of every touch's configurations (the plate's three heights, the square's two faces), not the plate's alone
    configurations = sum(30 * len(touch.levels) for touch in ReferenceSetup.load(str(setup)).touches)
    assert configurations == 150 and 0.8 * configurations < row["configurations_accepted"] <= configurations


def test_two_studies_on_one_cluster_keep_their_own_results(tmp_path, dask_cluster):
    """Studies share a Dask cluster without sharing tasks: each folder holds its own seeds, and says whose."""
    import threading

    # runs that last long enough for the two studies' tasks to be on the cluster together
    studies = {name: Study(CHEAP, runs=2, seed=seed, timeout=SHORT) for name, seed in (("a", 11), ("b", 12))}
    assert studies["a"].digest != studies["b"].digest
    results, errors = {}, []

    def run(name):
        try:
            results[name] = run_study(studies[name], tmp_path / name, scheduler=dask_cluster.scheduler_address)
        except Exception as error:  # reported below, not lost in the thread
            errors.append(error)

    # daemons: a study that hangs fails this test, not the interpreter's exit
    threads = [threading.Thread(target=run, args=(name,), daemon=True) for name in studies]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(600)
    hung = [thread.name for thread in threads if thread.is_alive()]
    assert not hung, f"studies still waiting on the cluster: {hung}"
    assert not errors and set(results) == {"a", "b"}
    for name, study in studies.items():
        rows = read_rows(tmp_path / name)
        assert sorted(r["seed"] for r in rows) == sorted(run_seed(study.seed, 0, k) for k in range(2))
        assert {r["study"] for r in rows} == {study.digest}


def _completions(dask_scheduler) -> dict[str, int]:
    """How often each task finished on the scheduler (its transition log): 2 means computed twice."""
    counts: dict[str, int] = {}
    for entry in dask_scheduler.transition_log:
        key, finish = entry[0], entry[2]
        if finish == "memory":
            counts[str(key)] = counts.get(str(key), 0) + 1
    return counts


def test_a_lost_worker_costs_only_the_runs_it_had_in_flight(tmp_path, dask_cluster):
    """Last of the cluster's tests: it kills one of the cluster's workers (its nanny starts another)."""
    from dask.distributed import Client

    study = Study(CHEAP, runs=6, seed=13, timeout=SHORT)
    out, seen, victim = tmp_path / "lost", set(), {}

    def progress(line: str) -> None:
        rows = {(r["cell"], r["run"]): r for r in read_rows(out)}
        newest = [row for key, row in rows.items() if key not in seen]
        seen.update(rows)
        if victim or len(rows) < 2 or len(newest) != 1:
            return
        # kill a worker that wrote a run, but not the newest: its future is still held, so Dask would run it again
        others = sorted({row["worker"] for row in rows.values()} - {newest[0]["worker"]})
        if others:
            victim["worker"], victim["written"] = others[0], set(rows)
            os.kill(int(others[0].rsplit(":", 1)[1]), signal.SIGKILL)

    rows = run_study(study, out, scheduler=dask_cluster.scheduler_address, progress=progress)
    with Client(dask_cluster) as client:
        completions = client.run_on_scheduler(_completions)
    assert victim and len(rows) == 6 and not any(r["status"] == "failed" for r in rows)  # a deadline, no error
    later = [r for r in rows if (r["cell"], r["run"]) not in victim["written"]]
    assert later and victim["worker"] not in {r["worker"] for r in later}, "the study went on on the other worker"
    for cell, run in victim["written"]:
        key = f"hexcal-{study.digest}-cell{cell}-run{run}"
        assert completions.get(key) == 1, f"{key} was computed {completions.get(key)} times"


def test_a_study_records_the_default_design_it_takes_so_an_older_folder_never_resumes_with_another(tmp_path):
    c3 = Study({"constraint": ["C3"]}, runs=1)
    assert c3.to_dict()["default_designs"] == {"C3": [5, 12]} and Study.from_dict(c3.to_dict()) == c3
    assert "default_designs" not in Study({"constraint": ["C1"]}, runs=1).to_dict()  # C1's is as it was
    assert "default_designs" not in Study({"constraint": ["C3"], "planes": [3], "per_plane": [20]}, runs=1).to_dict()
    # a folder made when C3's default was the paper's 3 × 20 (the same factors, no design recorded)
    before = {name: value for name, value in c3.to_dict().items() if name != "default_designs"}
    (tmp_path / STUDY_FILE).write_text(json.dumps(before), encoding="utf-8")
    with pytest.raises(HexcalError, match="holds a different study"):
        _check_folder(tmp_path, c3)
