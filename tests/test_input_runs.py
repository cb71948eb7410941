"""Issue 24, items 9, 11 and 12: recording ids per run folder, what the manual driver reads, line ends of the
measurement file, and what a report says of the truth and of what to do next."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import re
import shlex
import shutil
from pathlib import Path

import numpy as np
import pytest

from calib import C1
from calib.acquisition.manual import ManualMachine, OperatorQuit
from calib.acquisition.measurements import MeasurementWriter, read_measurements
from calib.cli import build_parser
from calib.design import design_configurations
from calib.design.folder import save_design
from calib.run.advice import next_steps
from calib.run.report import truth_against_statement
from calib.setup.planes import ConstraintPlane
from testbed.lab.commission import CommissionSettings, recording_id

ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------- item 9: recording ids
def test_the_same_settings_in_two_run_folders_record_apart_and_a_resumed_session_joins_its_run(tmp_path):
    settings = CommissionSettings(physics=False)
    first, other = tmp_path / "a", tmp_path / "b"
    first.mkdir()
    other.mkdir()
    ids = recording_id(settings, first / "run.rrd"), recording_id(settings, other / "run.rrd")
    assert ids[0] != ids[1]  # the same command into two output folders: the viewer keeps the runs apart
    # a resumed session (its run-2.rrd), even with a resumable setting changed, is the same run
    resumed = dataclasses.replace(settings, tolerance=0.1)
    assert recording_id(resumed, first / "run-2.rrd") == ids[0]
    # a run that replaced the folder (--force starts a new one) is another run
    shutil.rmtree(first)
    first.mkdir()
    assert recording_id(settings, first / "run.rrd") not in ids


# ---------------------------------------------------------------------- item 11: the manual driver
def _read(machine: ManualMachine) -> np.ndarray:
    """The machine's encoder readings from what is typed; a failure (not pytest's stop) if it runs out of input."""
    try:
        return machine.read_encoders()
    except OperatorQuit:  # a KeyboardInterrupt: it would end the whole session
        pytest.fail(f"the driver asked again until the input ended:\n{machine.stdout.getvalue()}")


def _typed_encoders(answer: str) -> tuple[np.ndarray, str]:
    """The encoder readings a ManualMachine takes from ``answer`` after a confirmed move, and what it said."""
    out = io.StringIO()
    machine = ManualMachine(25.0, stdin=io.StringIO("\n" + answer + "\n"), stdout=out)
    machine.move_legs(np.array([[0.1, -0.2, 0.3, -0.4, 0.5, -0.6]]))
    return _read(machine), out.getvalue()


def test_the_manual_driver_reads_encoder_readings_typed_as_its_prompt_shows_them():
    for answer in (
        "1.2345, -2.5, 3.0000, 4, -5.1000, 6.0001",  # the prompt's own format
        "1.2345 -2.5 3.0000 4 -5.1000 6.0001",  # spaces
        "1.2345,-2.5,3.0000,4,-5.1000,6.0001",  # commas alone
        "1,2345 -2,5 3,0000 4 -5,1000 6,0001",  # decimal commas, spaces between
        "1,2345; -2,5; 3,0000; 4; -5,1000; 6,0001",  # decimal commas, semicolons between
    ):
        values, said = _typed_encoders(answer)
        np.testing.assert_array_equal(values, [1.2345, -2.5, 3.0, 4.0, -5.1, 6.0001], err_msg=answer)
        assert "could not read" not in said


def test_the_manual_driver_reads_back_the_line_its_prompt_shows_with_a_lagging_leg():
    out = io.StringIO()
    machine = ManualMachine(25.0, stdin=io.StringIO("\n"), stdout=out)
    machine.move_legs(np.array([[0.1, -0.2, 0.3, -0.4, 0.5, -0.6]]))
    with pytest.raises(OperatorQuit):  # no answer yet: the prompt is out
        machine.read_encoders()
    shown = re.search(r"READ encoders.*\[Enter = ([^\]]*)\]", out.getvalue()).group(1)
    assert shown.startswith("0.1000, -0.2000, ")
    machine.stdin = io.StringIO(shown.replace("0.1000", "0.1012", 1) + "\n")  # leg 1 lags its target
    np.testing.assert_array_equal(_read(machine), [0.1012, -0.2, 0.3, -0.4, 0.5, -0.6])


def test_the_manual_driver_asks_again_where_a_comma_could_be_either():
    # five values apart and one decimal comma, or six values: it does not guess
    values, said = _typed_encoders("1,5 2 3 4 5\n1.5 2 3 4 5 6")
    assert "could not read '1,5 2 3 4 5'" in said
    np.testing.assert_array_equal(values, [1.5, 2, 3, 4, 5, 6])


# ---------------------------------------------------------------------- item 11: line ends
def test_a_measurement_file_has_unix_line_ends_and_an_old_crlf_file_resumes_in_its_own(tmp_path):
    path = tmp_path / "measurements.csv"
    with MeasurementWriter(path, 1, directions=False) as writer:
        writer.append(0, 0, [0.0] * 6, [12.5])
        writer.append(0, 1, [0.1] * 6, [12.5])
    assert b"\r" not in path.read_bytes()
    assert len(read_measurements(path)) == 2
    # a file an older hexcal wrote (csv's default \r\n) is read, and resumed without mixing line ends
    old = tmp_path / "old.csv"
    with open(old, "w", newline="", encoding="utf-8") as stream:
        csv.writer(stream).writerows([["plane", "config", *[f"dq{i}" for i in range(1, 7)], "ind1"], [0, 0] + [0] * 7])
    with MeasurementWriter(old, 1, resume=True, directions=False) as writer:
        writer.append(0, 1, [0.1] * 6, [12.5])
    lines = old.read_bytes().split(b"\n")[:-1]
    assert len(lines) == 3 and all(line.endswith(b"\r") for line in lines)
    np.testing.assert_array_equal(read_measurements(old).config, [0, 1])


# ---------------------------------------------------------------------- item 12: the report
def _summary(status="ok", predicted=10.0, true=47.6, **extra) -> dict:
    accuracy = {"tolerance_um": 50.0, "predicted": {"max_um": predicted}, "true": {"max_um": true}}
    return {"kind": "virtual", "status": status, "accepted": status == "ok", "accuracy": accuracy, **extra}


def test_a_report_says_which_figure_to_believe_where_the_truth_exceeds_the_statement():
    (ok,) = truth_against_statement(_summary())
    assert "did not hold on this run" in ok and "4.76×" in ok and "believe the true figure" in ok
    assert "`ok`" in ok and "only of what a real machine would know" in ok  # why the verdict can be ok
    (refused,) = truth_against_statement(_summary("model-inadequate"))
    assert "did not hold" in refused and "refused anyway" in refused
    (held,) = truth_against_statement(_summary(true=8.0))
    assert "held on this run" in held and "did not hold" not in held
    assert truth_against_statement(_summary(true=None)) == []  # a real machine's run knows no truth


def _commands(steps: list[str]) -> list[list[str]]:
    """The ``hexcal`` commands the steps give, as argument lists (placeholders in capitals made values)."""
    found = [shlex.split(command) for step in steps for command in re.findall(r"`(hexcal [^`]+)`", step)]
    return [["1" if re.fullmatch(r"[A-Z_]+", word) else word for word in command[1:]] for command in found]


def _run_folder(tmp_path: Path, summary: dict, recording: bool = True) -> Path:
    folder = tmp_path / "my runs" / "c1 run"  # a path a shell must quote
    folder.mkdir(parents=True)
    (folder / "summary.json").write_text(json.dumps(summary), encoding="utf-8")
    if recording:
        (folder / "run.rrd").write_bytes(b"")
    return folder


def test_next_steps_of_an_accepted_run_export_validate_and_replay_this_folder(tmp_path):
    folder = _run_folder(tmp_path, _summary())
    steps = next_steps(folder)
    commands = _commands(steps)
    assert [c[0] for c in commands] == ["export", "validate", "validate", "replay"]
    assert commands[0][:5] == ["export", "linuxcnc", str(folder / "calibrated.toml"), "--run", str(folder)]
    assert commands[-1] == ["replay", str(folder)]
    for command in commands:
        build_parser().parse_args(command)  # each is a command hexcal takes (argparse exits 2 otherwise)


@pytest.mark.parametrize(
    ("status", "extra", "says"),
    [
        ("too-few-equations", {"equations": 41, "unknowns": 44}, "--planes 1 --per-plane 10 "),
        ("over-tolerance", {}, "--tolerance-um 11"),
        ("model-inadequate", {}, "--lead-ppm"),
        ("rank-deficient", {}, "--planes 3 --per-plane 8 "),
        ("not-converged", {}, "check the measurement file"),
    ],
)
def test_next_steps_of_a_refused_run_say_what_to_change(tmp_path, design, status, extra, says):
    folder = _run_folder(tmp_path, _summary(status, **extra), recording=False)
    # the run's design: one plane of 4 configurations (more of the same: 41 equations → 88 for 44 unknowns)
    save_design(design_configurations(design, C1, [ConstraintPlane(0.0)], 4, rng=1), folder / "design", plot=False)
    steps = next_steps(folder)
    assert steps[0].startswith(f"the calibration was refused ({status})") and says in steps[0]
    assert not any("export" in step for step in steps)  # nothing to put in a controller
    commands = _commands(steps)
    assert commands and all(str(folder) in " ".join(c) for c in commands if c[0] == "identify")
    for command in commands:
        build_parser().parse_args(command)


# ---------------------------------------------------------------------- an edited identification.json
def test_an_edited_identification_file_is_refused_naming_it_without_a_traceback(tmp_path, capsys):
    from calib.cli import EXIT_USER_ERROR, main
    from calib.errors import HexcalError
    from calib.run.record import IDENTIFICATION_FILE, load_identification

    run = tmp_path / "run"
    shutil.copytree(ROOT / "tests" / "stored-runs" / "e1cae5a-twin-c1-seed0", run)
    assert load_identification(run).chi2_null is None  # a file written before the χ² distribution was recorded
    path = run / IDENTIFICATION_FILE
    data = json.loads(path.read_text(encoding="utf-8"))
    data["chi2_null"] = {"dof": "many", "declared": 1.0, "declared_sq": 1.0}  # a word where a count belongs
    path.write_text(json.dumps(data), encoding="utf-8")
    with pytest.raises(HexcalError, match=r"identification\.json: a value is not what this hexcal writes"):
        load_identification(run)
    plan = tmp_path / "plan"
    command = ["validate", "--plan-ballbar", str(run / "calibrated.toml"), "--identification", str(path)]
    assert main([*command, "--out", str(plan)]) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert "identification.json" in err and "Traceback" not in err and "internal error" not in err
    assert not plan.exists()  # nothing half-written
