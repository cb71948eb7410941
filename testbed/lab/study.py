"""Running a Monte Carlo study (:mod:`testbed.lab.study_factors`): its runs, where they execute, their rows.

Execution is local (a process pool over all cores) or on a Dask distributed
cluster (``scheduler="local"`` starts a ``LocalCluster``). Results land as runs
finish, one small JSON part file per run written atomically (temporary file
and rename): killing the study loses at most the runs in flight, and running
the same study again resumes, skipping finished runs. A run that raises or
passes its deadline (checked between configurations) is recorded as failed.
The configuration design is computed once per cell, by the driver, and shared.
The per-cell statistics and plots of the rows are :mod:`testbed.lab.study_summary`.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import os
import socket
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from calib import defaults
from calib.checks.ballbar import PLANES
from calib.errors import HexcalError
from calib.files import json_text, write_text_atomic
from calib.run.record import Evaluation, RunRecord
from calib.run.statement import ScrewErrors

from .study_factors import Study, is_profile_key

logger = logging.getLogger(__name__)

STUDY_FILE = "study.json"
PARTS = "results"


#: Pin numerical libraries to one thread per worker (set before they load).
THREAD_ENVIRONMENT = {f"{library}_NUM_THREADS": "1" for library in ("OMP", "OPENBLAS", "MKL", "NUMBA")}


@dataclasses.dataclass(frozen=True)
class Task:
    """One run of a study: everything a worker needs (the design travels with it)."""

    study: str  # the study's digest
    cell: int
    run: int
    seed: int
    factors: dict[str, object]
    machine: str
    design: object  # calib.design.Design, or None for a set-up's run (it designs over its set-up)
    timeout: float


def _settings(task: Task):
    from .commission import CommissionSettings

    f = task.factors
    overrides = [name for name, value in f.items() if is_profile_key(name) and value is not None]
    return CommissionSettings(
        machine=task.machine,
        constraint=str(f["constraint"]),
        planes=int(f["planes"]) or None,
        per_plane=int(f["per_plane"]) or None,
        seed=task.seed,
        physics=f["testbed"] == "physics",
        backlash=None if f["backlash_um"] is None else float(f["backlash_um"]) * 1e-3,
        profile=str(f["profile"]),
        profile_overrides={name: f[name] if isinstance(f[name], bool) else float(f[name]) for name in overrides},
        approach=str(f["approach"]),
        recording=False,
        offset_error=float(f["offset_error_mm"]),
        other_error=float(f["other_error_mm"]),
        indicator_noise=float(f["noise_um"]) * 1e-3,
        indicator_resolution=float(f["resolution_um"]) * 1e-3,
        flatness=float(f["flatness_um"]) * 1e-3,
        tolerance=float(f["tolerance_um"]) * 1e-3,
        lead_ppm=None if f["lead_ppm"] is None else float(f["lead_ppm"]),
        setup=str(f["setup"]) or None,
    )


#: A row's per-leg columns (lists of 6, legs 1–6; None where the fit did not estimate them): each screw against the
#: truth (:class:`calib.run.statement.ScrewErrors`).
SCREW_COLUMNS = ("lead_error_ppm", "lead_sigma_ppm", "periodic_error_um", "periodic_sigma_um")
#: A run's columns in a study's results, the plate's run and a set-up's alike (one record, :func:`result_row`):
#: what a run has no record of is empty (None) — a set-up's parameters' errors, validation line, ballbar, …
RESULT_COLUMNS = (
    *("converged", "status", "rank", "condition_number"),
    *("q_off_error_um", "max_param_error_um", "max_param_error_sigma"),
    *("validation_design_pv_um", "validation_calibrated_pv_um", "displacement_error_um", "displacement_predicted_um"),
    *("tool_error_um", *(f"tool_error_{axis}_um" for axis in "xyz")),
    *("accepted", "chi2_over_dof", "predicted_max_um", "predicted_median_um", "true_max_um"),
    *(f"ballbar_{plane}_um" for plane in PLANES),
    *(f"ballbar_{plane}_truth_um" for plane in PLANES),
    *("residual_rms_um", "residual_over_budget", "predicted_se_median_um", "predicted_se_max_um"),
    *("configurations_accepted", "parameter_errors_um", "standard_errors_um"),
    *SCREW_COLUMNS,
    "error",
)


def _in_columns(values: dict[str, object]) -> dict[str, object]:
    """``values`` as a row of :data:`RESULT_COLUMNS`, in their order (what a run has no record of: None)."""
    unknown = sorted(set(values) - set(RESULT_COLUMNS))
    if unknown:
        raise ValueError(f"a study row has no columns {unknown}")
    return {column: values.get(column) for column in RESULT_COLUMNS}


def _screw_columns(screws: ScrewErrors | None) -> dict[str, list[float] | None]:
    """The screws' columns of a row: each leg's error and σ as lists (None: not estimated)."""
    names = {"lead_error_ppm": "lead_ppm", "lead_sigma_ppm": "lead_sigma_ppm"}
    names |= {"periodic_error_um": "periodic_um", "periodic_sigma_um": "periodic_sigma_um"}
    values = {column: getattr(screws, field) if screws is not None else None for column, field in names.items()}
    return {column: list(value) if value is not None else None for column, value in values.items()}


def result_row(record: RunRecord) -> dict[str, object]:
    """A run's row of a study's results, from its record: the columns ``summary.json`` has by name, and the rest."""
    ident, evaluation = record.identification, record.evaluation or Evaluation()
    sigma = list(ident.predicted_standard_errors_um.values())
    moved, tool, true = evaluation.displacement_error_um, evaluation.tool_point_error_um, evaluation.accuracy_true
    predicted, ballbar = ident.accuracy.predicted, evaluation.ballbar.items()
    named = {key: value for key, value in record.to_summary().items() if key in RESULT_COLUMNS}
    row = {
        **named,
        "q_off_error_um": float(np.max(np.abs(evaluation.q_off_error_um))) if evaluation.q_off_error_um else None,
        "displacement_error_um": moved.calibrated_um if moved is not None else None,
        # the calibrated machine on the virtual one over the working volume (conventions §16)
        "tool_error_um": tool.norm_um if tool is not None else None,
        **{f"tool_error_{axis}_um": getattr(tool, f"{axis}_um", None) for axis in "xyz"},
        "chi2_over_dof": ident.chi2 / ident.dof if ident.chi2 is not None and ident.dof > 0 else None,
        "predicted_max_um": predicted.max_um if predicted is not None else None,
        "predicted_median_um": predicted.median_um if predicted is not None else None,  # the statement's draws'
        "true_max_um": true.max_um if true is not None else None,
        **{f"ballbar_{plane}_um": circles.calibrated_um for plane, circles in ballbar},
        **{f"ballbar_{plane}_truth_um": circles.calibrated_truth_um for plane, circles in ballbar},
        "residual_over_budget": ident.residual_rms_um / ident.budget_rms_um if ident.budget_rms_um else None,
        "predicted_se_median_um": float(np.median(sigma)) if sigma else None,
        "predicted_se_max_um": float(np.max(sigma)) if sigma else None,
        "parameter_errors_um": dict(evaluation.parameter_errors_um),
        **_screw_columns(evaluation.screw_errors),
        "error": "",
    }
    return _in_columns(row)


def _one_thread() -> None:
    """Pin this worker's numerical libraries to one thread (a study runs one process per core)."""
    for key, value in THREAD_ENVIRONMENT.items():
        os.environ.setdefault(key, value)
    try:
        import numba

        numba.set_num_threads(1)
    except (ImportError, ValueError):  # pragma: no cover - numba is a dependency
        pass


def warm_up(machine: str = "pmc-design") -> None:
    """Make a worker warm before its first run: imports, numba's compiled kernels, the MuJoCo model of ``machine``.

    A worker pays this once (≈ 3 s cold) instead of in its first run; workers warm up
    side by side.
    """
    _one_thread()
    from calib import Geometry, forward_kinematics, inverse_kinematics

    from ..model import build_model
    from ..twin import KinematicTwin  # noqa: F401 - the import is the warming
    from .commission import run_commissioning  # noqa: F401

    model = Geometry.load(machine)
    home = np.asarray(model.home_pose, dtype=float)[None]
    forward_kinematics(model, inverse_kinematics(model, home), guess=home)
    build_model(model)


def execute(task: Task) -> dict[str, object]:
    """Run one task and return its result row (never raises: failures are rows)."""
    _one_thread()
    import resource

    from .commission import RunTimeout, run_commissioning

    started = time.perf_counter()
    row: dict[str, object] = dict(study=task.study, cell=task.cell, run=task.run, seed=task.seed, **task.factors)
    deadline = time.monotonic() + task.timeout
    try:
        settings = _settings(task)
        with tempfile.TemporaryDirectory(prefix="hexcal-run-") as scratch:
            result = run_commissioning(settings, scratch, design=task.design, report=False, deadline=deadline)
            row.update(result_row(result.record))
    except RunTimeout as error:
        row.update({"converged": False, "status": "timed out", "error": f"timed out after {task.timeout:g} s: {error}"})
    except Exception as error:
        failure = f"{type(error).__name__}: {error}\n{traceback.format_exc(limit=3)}"
        row.update({"converged": False, "status": "failed", "error": failure})
    row["wall_s"] = time.perf_counter() - started
    row["worker_peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"  # which process ran it (host:pid)
    row["code"] = code_digest()  # which code made it (a resumed study tells runs of other code apart)
    return row


# ---------------------------------------------------------------------- storage
def part_path(folder: Path, cell: int, run: int) -> Path:
    return folder / PARTS / f"cell{cell:03d}-run{run:05d}.json"


def read_rows(folder: str | os.PathLike[str]) -> list[dict[str, object]]:
    """Every finished run's row (part files; leftovers of a killed write are ignored)."""
    rows = []
    for path in sorted((Path(folder) / PARTS).glob("cell*-run*.json")):
        try:
            rows.append(json.loads(path.read_text(encoding="utf-8")))
        except json.JSONDecodeError as error:  # pragma: no cover - writes are atomic
            logger.warning("skipping an unreadable part %s: %s", path, error)
    return rows


@functools.cache
def code_digest() -> str:
    """A digest of the code a run is made by: the ``calib`` and ``testbed`` packages' sources, embedded machines,
    set-ups and profiles, and the MJCF model (:func:`testbed.model.mjcf_dir`), each by its name in the package and
    its text — the same for a checkout and an installed copy. A study's row records it, so that a resumed study
    says which of its finished runs other code made."""
    import calib
    import testbed
    from testbed.model import mjcf_dir

    digest = hashlib.sha256()

    def add(name: str, path: Path) -> None:
        digest.update(name.encode() + b"\0" + path.read_bytes() + b"\0")

    for package in (calib, testbed):
        root = Path(package.__file__).resolve().parent
        for path in sorted(root.rglob("*")):
            inside = path.relative_to(root).parts
            if path.suffix in {".py", ".toml"} and path.is_file() and "mjcf" not in inside[:1]:
                add(f"{package.__name__}/{'/'.join(inside)}", path)
    for path in sorted(mjcf_dir().glob("*.xml")):
        add(f"testbed.mjcf/{path.name}", path)
    return digest.hexdigest()[:12]


def _check_folder(folder: Path, study: Study) -> None:
    """Write the study's ``study.json`` into ``folder`` (made if need be), or check that the one there is it."""
    spec = folder / STUDY_FILE
    if not spec.exists():
        write_text_atomic(spec, json.dumps(study.to_dict(), indent=2) + "\n")
    elif json.loads(spec.read_text(encoding="utf-8")) != json.loads(json.dumps(study.to_dict())):
        raise HexcalError(
            f"--out {folder}: holds a different study ({spec}); use another folder or the same settings to resume"
        )


# ---------------------------------------------------------------------- execution
def pending_tasks(study: Study, folder: Path, say: Callable[[str], None]) -> tuple[list[Task], int]:
    """Tasks not finished yet, and the total number of runs.

    Each cell's design is searched once, first to last cell, and shared by the cells of the same one.
    """
    from calib.design import cached_design
    from calib.machine.geometry import Geometry
    from calib.setup.planes import design_size

    model, cells = Geometry.load(study.machine), study.cells()
    designs, tasks = {}, []  # designs by (constraint, planes, per plane)
    for index, cell in enumerate(cells):
        key = (cell["constraint"], *design_size(str(cell["constraint"]), int(cell["planes"]), int(cell["per_plane"])))
        if key not in designs:
            say(f"design for {key[0]}, {key[1]} planes × {key[2]} (once per cell, shared)")
            designs[key] = cached_design(model, *key)
        # a set-up's run designs over its set-up (its plate's design is the cell's, searched here once)
        design = None if cell.get("setup") else designs[key]
        tasks += [
            Task(study.digest, index, run, study.seed_of(index, run), cell, study.machine, design, study.timeout)
            for run in range(study.runs)
            if not part_path(folder, index, run).exists()
        ]
    return tasks, len(cells) * study.runs


def run_study(
    study: Study,
    out: str | os.PathLike[str],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[str], None] | None = None,
    worker_timeout: float = defaults.WORKER_TIMEOUT_S,
) -> list[dict[str, object]]:
    """Run (or resume) ``study`` into the folder ``out``; returns every row.

    Parameters
    ----------
    workers : int, optional
        Processes of the local pool (default: all cores), or of the LocalCluster.
    scheduler : str, optional
        ``None``: the local process pool; ``"local"``: a Dask ``LocalCluster``;
        otherwise the address of a Dask scheduler (``tcp://host:8786``).
    worker_timeout : float, s
        With a scheduler address: how long to wait for a first worker before giving up.
    """
    say = progress or (lambda line: logger.info(line))
    folder = Path(out)
    _check_folder(folder, study)
    workers = workers or os.cpu_count() or 1
    for key, value in THREAD_ENVIRONMENT.items():
        os.environ.setdefault(key, value)  # inherited by the workers, before numpy loads there
    # connect before the designs are computed: a cluster that is not there fails within its timeout
    client, cluster = _dask_connect(scheduler, workers, worker_timeout) if scheduler else (None, None)
    try:
        tasks, total = pending_tasks(study, folder, say)
        already = total - len(tasks)
        if already:
            other = sum(row.get("code") != code_digest() for row in read_rows(folder))
            again = "another --out folder, or this one's results/ removed, remakes them"
            made = f" ({other} made by other code than this; {again})" if other else ""
            say(f"resuming: {already} of {total} runs already done{made}")
        started = time.perf_counter()
        if tasks:
            rows = _run_dask(tasks, client, scheduler, worker_timeout) if client else _run_pool(tasks, workers)
            for done, row in enumerate(rows, start=already + 1):
                if row.get("study") != study.digest:  # never file another study's result under this one
                    raise RuntimeError(
                        f"a worker returned a row of study {row.get('study')!r} for study {study.digest!r} "
                        f"(cell {row.get('cell')}, run {row.get('run')}); nothing of it was written"
                    )
                write_text_atomic(part_path(folder, int(row["cell"]), int(row["run"])), json_text(row, indent=None))
                elapsed, finished_now = time.perf_counter() - started, done - already
                rate = finished_now / elapsed if elapsed > 0 and finished_now else 0.0
                eta = (total - done) / rate if rate else float("nan")
                say(f"{done}/{total} runs done, {rate * 60:.1f} runs/min, ETA {eta:.0f} s")
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    return read_rows(folder)


#: How often a pool worker checks that the study that started it is still there, s.
PARENT_CHECK_INTERVAL = 0.5


def _pool_worker(parent: int, machine: str) -> None:
    """Pool-worker initialiser: exit as soon as the process ``parent`` (the study) is gone, and start warm.

    A study killed with SIGKILL cannot shut its pool down; without this its
    workers would go on computing runs nobody collects. A daemon thread
    watches the parent (re-parented children see another ``getppid()``).
    """

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_CHECK_INTERVAL)
        os._exit(1)

    threading.Thread(target=watch, name="hexcal-parent-watch", daemon=True).start()
    warm_up(machine)


def _run_pool(tasks: Sequence[Task], workers: int) -> Iterable[dict[str, object]]:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    spawn = multiprocessing.get_context("spawn")  # a fresh interpreter per worker: no inherited state
    initargs = (os.getpid(), tasks[0].machine)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=spawn, initializer=_pool_worker, initargs=initargs)
    with pool:
        for future in as_completed([pool.submit(execute, task) for task in tasks]):
            yield future.result()


def task_key(task: Task) -> str:
    """The Dask key of a task: unique per study, cell and run (a shared cluster keeps studies apart)."""
    return f"hexcal-{task.study}-cell{task.cell}-run{task.run}"


def _dask_connect(scheduler: str, workers: int, worker_timeout: float = defaults.WORKER_TIMEOUT_S):
    """A Dask client (and the LocalCluster it started, or None), with at least one worker to run on."""
    from dask.distributed import Client, LocalCluster

    if scheduler == "local":
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",  # a free port: None still binds the scheduler's HTTP server to 8787
            env=THREAD_ENVIRONMENT,
            silence_logs=logging.ERROR,  # a study's progress lines, not Dask's INFO
        )
        return Client(cluster), cluster
    try:
        client = Client(scheduler, timeout=worker_timeout)
    except (OSError, TimeoutError) as error:
        raise HexcalError(f"--scheduler {scheduler}: no Dask scheduler answered ({error})") from None
    try:
        client.wait_for_workers(1, timeout=worker_timeout)
    except TimeoutError:
        client.close()
        raise HexcalError(
            f"--scheduler {scheduler}: no worker joined within {worker_timeout:g} s (--worker-timeout); "
            f"start workers with `dask worker {scheduler}`"
        ) from None
    return client, None


#: How often a Dask study looks for live workers while no run finishes, s.
WORKER_CHECK_INTERVAL = 1.0


def _warm_up_plugin(machine: str):
    """A Dask worker plugin: every worker, present or joining later, warms up once (:func:`warm_up`)."""
    from dask.distributed import WorkerPlugin

    class WarmUp(WorkerPlugin):
        name = "hexcal-warm-up"

        def setup(self, worker) -> None:
            warm_up(machine)

    return WarmUp()


def _run_dask(
    tasks: Sequence[Task], client, scheduler: str, worker_timeout: float = defaults.WORKER_TIMEOUT_S
) -> Iterable[dict[str, object]]:
    """Each task's row as it finishes; its future released once the row is written.

    Released futures let the scheduler forget finished runs, so a worker lost
    later costs only the runs it had in flight (Dask recomputes a lost result
    only while someone holds its future). With no worker left for
    ``worker_timeout`` seconds, a :class:`HexcalError` names the scheduler.
    """
    import queue

    from dask.distributed import as_completed

    client.register_plugin(_warm_up_plugin(tasks[0].machine))
    finished: queue.Queue = queue.Queue()
    submitted = [client.submit(execute, task, pure=False, key=task_key(task)) for task in tasks]
    futures = as_completed(submitted, loop=client.loop)
    # this client's loop, not the default client's: another study's client in this process may be the default
    # (dask/distributed#4357: as_completed on another client's loop hangs at random)

    def collect() -> None:
        try:
            for future in futures:
                finished.put(future)
        except Exception as error:  # pragma: no cover - reported by the driver
            finished.put(error)

    threading.Thread(target=collect, name="hexcal-dask-collect", daemon=True).start()
    remaining, without_workers = len(tasks), None
    while remaining:
        try:
            future = finished.get(timeout=WORKER_CHECK_INTERVAL)
        except queue.Empty:
            without_workers = _check_workers(client, scheduler, worker_timeout, without_workers)
            continue
        if isinstance(future, Exception):
            raise future
        without_workers, remaining = None, remaining - 1
        yield future.result()  # the driver writes it before asking for the next
        future.release()


def _check_workers(client, scheduler: str, worker_timeout: float, since: float | None) -> float | None:
    """When the cluster lost its last worker (None while it has one); raises after ``worker_timeout`` s without."""
    try:
        workers = client.scheduler_info(n_workers=-1).get("workers", {})
    except (OSError, TimeoutError) as error:
        raise HexcalError(f"--scheduler {scheduler}: the scheduler stopped answering ({error})") from None
    if workers:
        return None
    now = time.monotonic()
    if since is not None and now - since > worker_timeout:
        raise HexcalError(
            f"--scheduler {scheduler}: every worker is gone and none joined within {worker_timeout:g} s "
            f"(--worker-timeout); the runs written so far are kept — start workers with `dask worker {scheduler}` "
            "and run the study again to resume"
        )
    return now if since is None else since
