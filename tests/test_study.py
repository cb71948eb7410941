"""Monte Carlo studies: seeds, process pool vs Dask, kill and resume, failures as rows."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("dask.distributed")

from calib.cli import EXIT_USER_ERROR, main
from calib.errors import HexcalError
from testbed.lab.study import Study, parse_factor, read_rows, run_seed, run_study, write_summary

SMALL = {"constraint": ["C3"], "per_plane": [12], "backlash_um": [0.0, 5.0]}
TIMING = {"wall_s", "worker_peak_mb", "worker"}  # where and how fast a run ran, not what it found


@pytest.fixture(autouse=True)
def private_design_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("HEXCAL_CACHE", str(tmp_path_factory.getbasetemp() / "study-design-cache"))


def _strip(rows):
    return sorted(({k: v for k, v in r.items() if k not in TIMING} for r in rows), key=lambda r: (r["cell"], r["run"]))


def test_pool_and_local_cluster_give_identical_rows(tmp_path):
    study = Study(SMALL, runs=2, seed=5)
    pool = run_study(study, tmp_path / "pool", workers=2)
    cluster = run_study(study, tmp_path / "dask", workers=2, scheduler="local")
    assert len(pool) == 4
    assert _strip(pool) == _strip(cluster)
    assert all(r["converged"] for r in pool)
    seeds = {(r["cell"], r["run"]): r["seed"] for r in pool}
    assert seeds == {(c, k): run_seed(5, c, k) for c in range(2) for k in range(2)}
    assert len(set(seeds.values())) == 4


def test_killed_study_resumes_with_every_seed_once(tmp_path, spawn):
    out = tmp_path / "killed"
    command = [
        str(Path(sys.executable).with_name("hexcal")),
        "study",
        "run",
        "--runs",
        "6",
        "--workers",
        "2",
        "--factor",
        "constraint=C3",
        "--factor",
        "per_plane=6",
        "--seed",
        "3",
        "--out",
        str(out),
    ]
    process = spawn(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=os.environ.copy())
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and len(list((out / "results").glob("*.json"))) < 2:
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    before = list((out / "results").glob("*.json"))
    assert 2 <= len(before) < 6, "the study should have been killed part-way"
    for path in before:
        json.loads(path.read_text())  # every part is whole
    assert subprocess.run(command, capture_output=True, timeout=600).returncode == 0
    rows = read_rows(out)
    assert sorted((r["cell"], r["run"]) for r in rows) == [(0, k) for k in range(6)]
    assert sorted(r["seed"] for r in rows) == sorted(run_seed(3, 0, k) for k in range(6))


def test_a_run_past_its_deadline_is_a_failed_row(tmp_path):
    study = Study({"constraint": ["C3"], "per_plane": [6]}, runs=2, seed=1, timeout=0.0)
    rows = run_study(study, tmp_path / "late", workers=1)
    assert len(rows) == 2
    assert all(r["status"] == "timed out" and not r["converged"] and "timed out" in r["error"] for r in rows)
    table = write_summary(tmp_path / "late")
    assert table[0]["failure_rate"] == 1.0


def test_a_set_up_is_a_study_factor_with_the_plate_s_columns(tmp_path):
    study = Study({"setup": ["plate+square"], "testbed": ["twin"]}, runs=1, seed=2)
    (row,) = run_study(study, tmp_path / "setups", workers=1)
    assert row["setup"] == "plate+square" and row["converged"] and row["error"] == "", row.get("error")
    assert row["predicted_max_um"] > 0.0 and row["true_max_um"] > 0.0 and row["configurations_accepted"] > 250
    # its deadline holds between configurations too
    late = Study({"setup": ["plate+square"], "testbed": ["twin"]}, runs=1, seed=2, timeout=0.0)
    (row,) = run_study(late, tmp_path / "late", workers=1)
    assert row["status"] == "timed out"


def test_summary_and_cli(tmp_path, capsys):
    out = tmp_path / "cli"
    assert (
        main(
            [
                "study",
                "run",
                "--runs",
                "2",
                "--factor",
                "constraint=C3",
                "--factor",
                "per_plane=6",
                "--factor",
                "noise_um=0.3,1",
                "--workers",
                "2",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["study", "summarize", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "noise_um=0.3" in printed and "noise_um=1.0" in printed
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
    assert len(written) == len(parquet) == len(rows) == 4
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


def test_two_studies_on_one_cluster_keep_their_own_results(tmp_path):
    """Studies share a Dask cluster without sharing tasks: each folder holds its own seeds, and says whose."""
    import threading

    from dask.distributed import LocalCluster

    studies = {
        "a": Study({"constraint": ["C3"], "per_plane": [6]}, runs=3, seed=11),
        "b": Study({"constraint": ["C3"], "per_plane": [6]}, runs=3, seed=12),
    }
    assert studies["a"].digest != studies["b"].digest
    results, errors = {}, []
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=50
    ) as cluster:

        def run(name):
            try:
                results[name] = run_study(studies[name], tmp_path / name, scheduler=cluster.scheduler_address)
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
        assert sorted(r["seed"] for r in rows) == sorted(run_seed(study.seed, 0, k) for k in range(3))
        assert {r["study"] for r in rows} == {study.digest}


def _live_members(group: int) -> list[int]:
    """Processes of a process group that are still alive (zombies excluded), from /proc."""
    members = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        state, process_group = fields[0], int(fields[2])
        if process_group == group and state != "Z":
            members.append(int(stat.parent.name))
    return members


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_a_killed_study_takes_its_pool_workers_with_it(tmp_path, spawn):
    out = tmp_path / "orphans"
    process = spawn(
        [
            str(Path(sys.executable).with_name("hexcal")),
            "study",
            "run",
            "--runs",
            "40",
            "--workers",
            "2",
            "--factor",
            "constraint=C3",
            "--factor",
            "per_plane=6",
            "--out",
            str(out),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not list((out / "results").glob("*.json")):
        time.sleep(0.2)
    assert len(_live_members(process.pid)) >= 3, "the study and its two workers should be running"
    os.kill(process.pid, signal.SIGKILL)  # the study alone: it cannot shut its pool down
    process.wait()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and _live_members(process.pid):
        time.sleep(0.2)
    assert _live_members(process.pid) == [], "pool workers outlived the study that started them"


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


def _completions(dask_scheduler) -> dict[str, int]:
    """How often each task finished on the scheduler (its transition log): 2 means computed twice."""
    counts: dict[str, int] = {}
    for entry in dask_scheduler.transition_log:
        key, finish = entry[0], entry[2]
        if finish == "memory":
            counts[str(key)] = counts.get(str(key), 0) + 1
    return counts


def test_a_lost_worker_costs_only_the_runs_it_had_in_flight(tmp_path):
    from dask.distributed import Client, LocalCluster

    study = Study({"constraint": ["C3"], "per_plane": [6]}, runs=6, seed=13)
    out, killed = tmp_path / "lost", {}
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=50
    ) as cluster:

        def progress(line: str) -> None:
            rows = read_rows(out)
            if not killed and len(rows) >= 2:  # kill the worker that ran a run already written
                killed["worker"] = rows[0]["worker"]
                killed["written"] = {(r["cell"], r["run"]) for r in rows}
                os.kill(int(killed["worker"].rsplit(":", 1)[1]), signal.SIGKILL)

        rows = run_study(study, out, scheduler=cluster.scheduler_address, progress=progress)
        with Client(cluster) as client:
            completions = client.run_on_scheduler(_completions)
    assert killed and len(rows) == 6 and not any(r["error"] for r in rows)
    assert {r["worker"] for r in rows} - {killed["worker"]}, "the study went on on the other worker"
    for cell, run in killed["written"]:
        key = f"hexcal-{study.digest}-cell{cell}-run{run}"
        assert completions.get(key) == 1, f"{key} was computed {completions.get(key)} times"


def test_losing_every_worker_is_a_clear_error_within_the_timeout(tmp_path):
    from dask.distributed import LocalCluster

    study = Study({"constraint": ["C3"], "per_plane": [6]}, runs=4, seed=14)
    out, lost = tmp_path / "gone", []
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0") as cluster:

        def progress(line: str) -> None:
            if not lost and read_rows(out):
                lost.append(time.perf_counter())
                cluster.scale(0)

        with pytest.raises(HexcalError, match="every worker is gone and none joined within 2 s"):
            run_study(study, out, scheduler=cluster.scheduler_address, progress=progress, worker_timeout=2.0)
        assert lost and time.perf_counter() - lost[0] < 60.0
    assert 1 <= len(read_rows(out)) < 4  # what was written stays
