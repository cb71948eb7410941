"""A run folder through interruptions, resumes and replacements (issue: nothing lost, nothing wrong accepted).

The expensive part is paid once: one finished twin run of a 12-configuration
design (the template), copied for every case. Signals are sent when the run's
progress output names the phase, never after a sleep.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import read_line

from calib import Geometry
from calib.acquisition.measurements import read_measurements
from calib.cli import EXIT_INTERRUPTED, EXIT_OK, EXIT_REFUSED, EXIT_TERMINATED, EXIT_USER_ERROR, main
from calib.design.cache import cached_design
from calib.design.folder import save_design
from calib.run.folder import RunFolder
from calib.run.plan import PlatePlan
from calib.run.procedure import SetupMoved
from calib.run.resume import ResumeState

HEXCAL = str(Path(sys.executable).with_name("hexcal"))
RUN = ["commission", "--twin", "--no-recording", "--seed", "0"]
PHASE_TIMEOUT = 240.0  # s: a busy machine's worst case for one phase


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def small_design(tmp_path_factory) -> Path:
    """2 planes × 6 configurations of C1 (12): cheap to measure."""
    plan = cached_design(Geometry.load("pmc-design"), "C1", 2, 6)
    return save_design(plan, tmp_path_factory.mktemp("design") / "design")


@pytest.fixture(scope="module")
def template(tmp_path_factory, small_design) -> Path:
    """A finished run of the small design (refused: 12 equations cannot identify C1; that is not the point)."""
    out = tmp_path_factory.mktemp("template") / "run"
    assert main([*RUN, "--design", str(small_design), "--out", str(out)]) == EXIT_REFUSED
    assert (out / "summary.json").is_file()
    return out


#: ``hexcal``, as its console script runs it, that sends itself a signal as it writes the progress line of a phase:
#: the signal lands in that phase however busy the machine. (Sent from the test on reading the line, it can arrive
#: after a short phase has ended, when the test process was not scheduled in time.)
TRIPWIRE = """
import os, sys
phase, number = sys.argv[1], int(sys.argv[2])


class Tripwire:
    def __init__(self, stream):
        self.stream = stream

    def write(self, text):
        written = self.stream.write(text)
        if phase in text:
            self.stream.flush()
            os.kill(os.getpid(), number)  # handled before the next line of Python runs: here, in the phase
        return written

    def __getattr__(self, name):
        return getattr(self.stream, name)


sys.stderr = Tripwire(sys.stderr)
sys.argv = ["hexcal", *sys.argv[3:]]
from calib.cli import main

sys.exit(main())
"""


def _interrupt(spawn, argv, phase: str, number: int, cwd: Path, env=None) -> tuple[int, str]:
    """Run ``hexcal argv`` until it signals itself ``number`` on a progress line containing ``phase``;
    (status, stderr)."""
    command = [sys.executable, "-c", TRIPWIRE, phase, str(int(number)), *argv]
    process = spawn(command, cwd=cwd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env)
    seen = []
    while True:
        line = read_line(process.stderr, PHASE_TIMEOUT)
        assert line, f"the run ended before {phase!r}: {''.join(seen)}"
        seen.append(line)
        if phase in line:
            break
    rest = process.stderr.read()
    return process.wait(timeout=PHASE_TIMEOUT), "".join(seen) + rest


def _resume(cwd: Path) -> subprocess.CompletedProcess:
    """``hexcal commission --out run --resume`` in ``cwd``, as a user continues a stopped run."""
    command = [HEXCAL, "commission", "--out", "run", "--resume"]
    return subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=PHASE_TIMEOUT)


@pytest.mark.slow
@pytest.mark.parametrize("number", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_interrupted_replacement_keeps_the_old_run_or_leaves_a_resumable_new_one(
    spawn, tmp_path, template, small_design, number
):
    status = EXIT_INTERRUPTED if number == signal.SIGINT else EXIT_TERMINATED
    force = [*RUN, "--design", str(small_design), "--force", "--out", "run"]

    # before the first row: the design search of a cold cache (seconds long) is where the signal lands
    run = tmp_path / "run"
    shutil.copytree(template, run)
    cold = {**os.environ, "HEXCAL_CACHE": str(tmp_path / "cold-cache")}
    code, err = _interrupt(
        spawn, [*RUN, "--planes", "2", "--per-plane", "6", "--force", "--out", "run"], "design:", number, tmp_path, cold
    )
    assert code == status, err
    assert _tree(run) == _tree(template), "the old run must be kept as it was"
    assert "previous run in run is kept as it was" in err and "--resume" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # nothing left aside
    assert "Traceback" not in err

    # after some rows: the new run replaces the old one and can be resumed
    code, err = _interrupt(spawn, force, "configuration 3/12", number, tmp_path)
    assert code == status, err
    rows = read_measurements(run / "measurements.csv")
    assert 2 <= len(rows) < 12 and not (run / "summary.json").exists()
    assert f"{len(rows)} accepted row(s) are in run/measurements.csv" in err and "--out run --resume" in err, err
    assert not list(tmp_path.glob(".run.replaced-*"))
    resumed = _resume(tmp_path)
    assert resumed.returncode == EXIT_REFUSED, resumed.stderr
    final = read_measurements(run / "measurements.csv")
    assert len(final) == 12 and np.array_equal(final.dq[: len(rows)], rows.dq)

    # during the identification: every row is kept, and --resume goes straight to the fit
    shutil.rmtree(run)
    shutil.copytree(template, run)
    code, err = _interrupt(spawn, force, "identifying over", number, tmp_path)
    assert code == status, err
    assert len(read_measurements(run / "measurements.csv")) == 12 and "--out run --resume" in err
    resumed = _resume(tmp_path)
    assert resumed.returncode == EXIT_REFUSED and "12 accepted configuration(s) kept" in resumed.stderr
    assert json.loads((run / "summary.json").read_text())["configurations_accepted"] == 12


def test_a_replacement_that_was_killed_is_named_by_the_next_run(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "measurements.csv").write_text("plane,config\n")
    aside = tmp_path / ".run.replaced-abc" / "run"
    aside.mkdir(parents=True)
    (aside / "summary.json").write_text("{}")
    folder = RunFolder(run, resume=True)
    assert str(aside) in folder.stop_message("hexcal commission")


@pytest.mark.slow
def test_a_manual_run_stopped_at_its_first_prompt_keeps_the_old_run(spawn, tmp_path, template, small_design):
    run = tmp_path / "run"
    shutil.copytree(template, run)
    process = spawn(
        [HEXCAL, "commission", "--driver", "manual", "--design", str(small_design), "--force", "--out", "run"],
        cwd=tmp_path,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    output = []
    while True:  # the operator's first prompt: mount the indicators
        line = read_line(process.stdout, PHASE_TIMEOUT)
        assert line, "".join(output)
        output.append(line)
        if "mount" in line.lower():
            break
    process.send_signal(signal.SIGINT)
    rest = process.stdout.read()
    assert process.wait(timeout=60) == EXIT_INTERRUPTED
    assert _tree(run) == _tree(template)
    assert "previous run in run is kept as it was" in rest, rest


# ---------------------------------------------------------------------- a resumed session checks what it is told
class _Remounted:
    """A machine whose indicator was remounted between sessions: every reading ``offset`` mm off."""

    def __init__(self, machine, offset: float) -> None:
        self._machine, self._offset = machine, offset

    def __getattr__(self, name):
        return getattr(self._machine, name)

    def read_indicators(self):
        readings = self._machine.read_indicators()
        return type(readings)(readings.values + self._offset, readings.in_travel)


def _twin(seed: int = 0):
    from testbed.lab.commission import CommissionSettings, virtual_machine

    return virtual_machine(CommissionSettings(physics=False, recording=False, seed=seed), Geometry.load("pmc-design"))


def test_a_resumed_session_refuses_a_moved_indicator_and_continues_machine_time(tmp_path):
    plan = cached_design(Geometry.load("pmc-design"), "C1", 2, 6)

    def stop_at_row_4(line: str) -> None:
        if "configuration 4/" in line:
            raise KeyboardInterrupt

    machine = _twin()
    with pytest.raises(KeyboardInterrupt):
        PlatePlan(plan).measure(machine, tmp_path, ResumeState.empty(), stop_at_row_4)
    machine.close()
    before = (tmp_path / "measurements.csv").read_bytes()
    recorded = read_measurements(tmp_path / "measurements.csv")

    # the indicator reads 7.5 mm more than at the recorded touch-off (20.0 against 12.5): refused, nothing written
    machine = _Remounted(_twin(), 7.5)
    with pytest.raises(SetupMoved, match=r"plane 0: back at the recorded touch-off the indicators read"):
        PlatePlan(plan).measure(machine, tmp_path, ResumeState.read(tmp_path), lambda line: None)
    machine.close()
    assert (tmp_path / "measurements.csv").read_bytes() == before

    # the same set-up: the session goes on, and its machine time continues the first one's
    machine = _twin()
    PlatePlan(plan).measure(machine, tmp_path, ResumeState.read(tmp_path), lambda line: None)
    machine.close()
    final = read_measurements(tmp_path / "measurements.csv")
    assert len(final) == 12
    assert np.all(np.diff(final.time) > 0.0), final.time
    assert final.time[len(recorded)] > recorded.time[-1]


# ---------------------------------------------------------------------- a resumed driver run keeps its settings
def _driver_run(folder: Path, plan) -> Path:
    """A driver run's folder as a first session leaves it (its settings resolved by the driver's own rule)."""
    from calib.cli import build_parser
    from calib.cli.run_settings import driver_settings

    save_design(plan, folder / "design")
    args = build_parser().parse_args(["commission", "--driver", "manual", "--tolerance-um", "30"])
    record = {"driver": "manual", "design": "d", **driver_settings(args)}
    (folder / "settings.json").write_text(json.dumps(record))
    (folder / "measurements.csv").write_text(
        "plane,config,dq1,dq2,dq3,dq4,dq5,dq6,ind1,time_s,dir1,dir2,dir3,dir4,dir5,dir6\n"
    )
    return folder / "settings.json"


@pytest.mark.parametrize(
    ("option", "named"),
    [
        (["--approach", "unidirectional"], "--approach 'unidirectional' against 'paper'"),
        (["--backlash", "20"], "--backlash 20.0 against 5.0"),
        (["--no-backlash"], "--no-backlash 0.0 against 5.0"),
    ],
)
def test_a_resumed_driver_run_refuses_another_approach_or_backlash(tmp_path, capsys, option, named):
    plan = cached_design(Geometry.load("pmc-design"), "C1", 2, 6)
    settings = _driver_run(tmp_path / "run", plan)
    before = settings.read_bytes()
    code = main(["commission", "--driver", "manual", "--out", str(tmp_path / "run"), "--resume", *option])
    err = capsys.readouterr().err
    assert code == EXIT_USER_ERROR and named in err and "settings.json" in err, err
    assert settings.read_bytes() == before


def test_a_resumed_driver_run_keeps_its_recorded_settings_by_the_precedence_rule(tmp_path):
    from calib.cli import build_parser
    from calib.cli.run_settings import driver_settings

    plan = cached_design(Geometry.load("pmc-design"), "C1", 2, 6)
    _driver_run(tmp_path / "run", plan)
    args = build_parser().parse_args(["commission", "--driver", "manual", "--resume"])
    resolved = driver_settings(args, tmp_path / "run")
    assert resolved["tolerance_um"] == 30.0  # recorded, not the default's 50
    args = build_parser().parse_args(["commission", "--driver", "manual", "--resume", "--tolerance-um", "40"])
    assert driver_settings(args, tmp_path / "run")["tolerance_um"] == 40.0  # a verdict's setting may change


def test_the_exit_status_of_success_is_zero(capsys):
    assert main(["machine", "show", "pmc-design"]) == EXIT_OK


SETUP_RUN = ["commission", "--twin", "--ideal", "--no-recording", "--setup", "plate+square", "--seed", "3"]


@pytest.mark.slow
def test_a_killed_set_up_run_resumes_keeping_its_rows_and_measures_what_an_unbroken_one_does(spawn, tmp_path):
    unbroken = tmp_path / "unbroken"
    assert main([*SETUP_RUN, "--out", str(unbroken)]) in (EXIT_OK, EXIT_REFUSED)
    # killed outright after 20 configurations: no handler runs, the last row may be cut
    status, _ = _interrupt(spawn, [*SETUP_RUN, "--out", "run"], "set-up plate+square: 20/", signal.SIGKILL, tmp_path)
    assert status == -signal.SIGKILL
    before = read_measurements(tmp_path / "run" / "measurements.csv")
    assert len(before) >= 19
    resumed = _resume(tmp_path)
    assert resumed.returncode in (EXIT_OK, EXIT_REFUSED), resumed.stderr
    assert "resuming:" in resumed.stderr
    after, whole = (read_measurements(path / "measurements.csv") for path in (tmp_path / "run", unbroken))
    keys = lambda m: list(zip(m.plane.tolist(), m.config.tolist(), strict=True))  # noqa: E731
    assert keys(after)[: len(before)] == keys(before)  # the rows of the killed session, kept as they were
    np.testing.assert_array_equal(after.dq[: len(before)], before.dq)
    assert sorted(keys(after)) == sorted(keys(whole))  # the same configurations as the unbroken run
    order = np.lexsort((after.config, after.plane)), np.lexsort((whole.config, whole.plane))
    np.testing.assert_allclose(after.dq[order[0]], whole.dq[order[1]], rtol=0, atol=1e-9)  # --ideal: the same rows
    np.testing.assert_allclose(after.readings[order[0]], whole.readings[order[1]], rtol=0, atol=1e-9)
    # approached both ways by planned place, in both sessions alike
    assert set(np.unique(after.directions)) == {-1, 1}
    np.testing.assert_array_equal(after.directions[order[0]], whole.directions[order[1]])
    fit, again = (json.loads((path / "summary.json").read_text()) for path in (unbroken, tmp_path / "run"))
    assert again["configurations_accepted"] == fit["configurations_accepted"] == len(whole)
    for name, value in fit["values"].items():
        assert abs(again["values"][name] - value) <= 1e-8, name  # rows in another order: sums rounded apart
