"""What the command line does with what a user types: ranges, names, exit statuses, interrupts at start-up."""

from __future__ import annotations

import argparse
import logging
import math
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import read_line

from calib import Geometry
from calib.cli import EXIT_INTERNAL_ERROR, EXIT_OK, EXIT_STATUSES, EXIT_USAGE, EXIT_USER_ERROR, build_parser, main
from calib.cli.ranges import CHECKED_BY_TYPE, RANGES, numeric_actions, ranges_markdown
from calib.cli.virtual import fresh_folder
from calib.setup.references import ReferenceSetup

ROOT = Path(__file__).resolve().parents[1]
HEXCAL = str(Path(sys.executable).with_name("hexcal"))


# ---------------------------------------------------------------------- every number is range-checked at the entry
def _commands_with(option: str) -> list[str]:
    return sorted({path for path, action in numeric_actions(build_parser()) if action.option_strings[-1] == option})


def _outside(option: str) -> list[str]:
    """Values just outside the option's range (and NaN), as typed."""
    allowed = RANGES[option]
    values = [] if allowed.integer else ["nan"]  # not a whole number at all: argparse's usage error (2)
    below = (
        allowed.low if allowed.low_open else allowed.low - (1 if allowed.integer else 1e-9 * max(1, abs(allowed.low)))
    )
    values.append(f"{int(below)}" if allowed.integer else repr(below))
    if math.isfinite(allowed.high):
        above = allowed.high + (1 if allowed.integer else 1e-6 * max(1.0, allowed.high))
        values.append(f"{int(above)}" if allowed.integer else repr(above))
    return values


def _argv(command: str, option: str, value: str) -> list[str]:
    """A command line of ``command`` with ``option value`` and its required arguments filled in."""
    required = {
        "identify": ["--machine", "pmc-design", "--data", "x.csv", "--out", "x.toml"],
        "setup": ["plate"],
        "design": ["--out", "design-x"],
        "study run": ["--runs", "1", "--out", "study-x"],
        "validate": ["--machine", "pmc-design", "--data", "x.csv"],
    }.get(command, [])
    if option == "--runs":
        required = ["--out", "study-x"]
    if option == "--heights" and value != "nan":
        value = f"0,{value}"
    return [*command.split(), *required, f"{option}={value}"]


CASES = [
    (command, option, value)
    for option in sorted(set(RANGES) - set(CHECKED_BY_TYPE))
    for command in _commands_with(option)
    for value in _outside(option)
]


@pytest.mark.parametrize(("command", "option", "value"), CASES, ids=[f"{c} {o} {v}" for c, o, v in CASES])
def test_every_number_outside_its_range_is_bad_input_naming_the_option_and_range(
    tmp_path, monkeypatch, capsys, command, option, value
):
    monkeypatch.chdir(tmp_path)
    assert main(_argv(command, option, value)) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert f"hexcal: error: {option} " in err and RANGES[option].text() in err, err
    assert "internal error" not in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # checked before anything is written


def test_every_numeric_option_has_a_range_and_the_docs_print_the_table():
    options = {action.option_strings[-1] for _, action in numeric_actions(build_parser())}
    assert options == set(RANGES), f"without a range: {sorted(options - set(RANGES))}"
    doc = (ROOT / "docs" / "conventions.md").read_text(encoding="utf-8")
    table = re.search(r"<!-- ranges: [^>]*-->\n(.*?)<!-- /ranges -->", doc, re.S)
    assert table and table.group(1) == ranges_markdown()


def test_values_within_range_pass_the_check():
    from calib.cli.ranges import check_value

    for option, allowed in RANGES.items():
        inside = allowed.low + (1 if allowed.low_open else 0)
        check_value(option, min(inside, allowed.high))


def test_the_workspace_range_is_checked_by_its_own_parser(capsys):
    assert main(["observe", "--workspace", "-1,150,100"]) == EXIT_USAGE
    assert "--workspace" in capsys.readouterr().err


# ---------------------------------------------------------------------- exit statuses
def test_each_exit_status_is_the_readme_s(monkeypatch, capsys):
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    for status, meaning in EXIT_STATUSES.items():
        assert f"| {status} | {meaning} |" in readme, status
    assert main(["machine", "show", "pmc-design"]) == EXIT_OK
    assert main(["machine", "show", "no-such-machine"]) == EXIT_USER_ERROR
    assert main(["machine", "show", "--no-such-option"]) == EXIT_USAGE
    import calib.cli.machine

    def broken(args: argparse.Namespace) -> int:
        raise RuntimeError("a bug")

    monkeypatch.setattr(calib.cli.machine, "run_machine_show", broken)
    assert main(["machine", "show", "pmc-design"]) == EXIT_INTERNAL_ERROR
    assert "internal error: RuntimeError: a bug" in capsys.readouterr().err
    # 4 (refused), 130 and 143: tests/test_run_lifecycle.py, on real runs


def test_ctrl_c_while_the_command_loads_prints_one_line_not_a_traceback(spawn):
    # -X importtime writes a line as each import completes: the signal lands after calib's first module
    process = spawn(
        [sys.executable, "-X", "importtime", HEXCAL, "machine", "show", "pmc-design"],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
    )
    while True:
        line = read_line(process.stderr, 120)
        assert line, "the command ended before calib was imported"
        if line.rstrip().endswith("calib._startup"):
            break
    process.send_signal(signal.SIGINT)
    rest = process.stderr.read()
    assert process.wait(timeout=60) in (-signal.SIGINT, 130)
    assert "Traceback" not in rest and "hexcal: interrupted" in rest, rest


# ---------------------------------------------------------------------- names resolve by one rule
def test_a_folder_named_like_an_embedded_name_is_never_a_file(tmp_path, monkeypatch, capsys):
    from testbed.profiles import Profile

    monkeypatch.chdir(tmp_path)
    for name in ("pmc-design", "precision", "plate"):
        (tmp_path / name).mkdir()  # e.g. hexcal design --out pmc-design
    assert Geometry.load("pmc-design").name == "pmc-design"
    assert Profile.load("precision").name == "precision"
    assert ReferenceSetup.load("plate").name == "plate"
    assert main(["machine", "show", "pmc-design"]) == EXIT_OK
    (tmp_path / "mine").mkdir()
    assert main(["machine", "show", "mine"]) == EXIT_USER_ERROR
    assert "mine is a folder, not a machine file" in capsys.readouterr().err


def test_a_file_named_like_an_embedded_name_is_the_file_and_the_clash_is_said(tmp_path, monkeypatch, caplog):
    monkeypatch.chdir(tmp_path)
    machine = Geometry.load("pmc-design").to_toml().replace('name = "pmc-design"', 'name = "my-own"')
    (tmp_path / "pmc-design").write_text(machine)
    with caplog.at_level(logging.WARNING):
        assert Geometry.load("pmc-design").name == "my-own"
    assert "using the file" in caplog.text and "not the embedded machine of that name" in caplog.text


# ---------------------------------------------------------------------- a second run into the default folder
def test_a_run_into_a_taken_default_folder_says_where_it_writes(tmp_path, capsys):
    base = tmp_path / "commission-c1-seed0"
    base.mkdir()
    assert fresh_folder(base) == tmp_path / "commission-c1-seed0-2"
    assert f"{base} holds an earlier run (kept): writing this run to {base}-2" in capsys.readouterr().err
    assert fresh_folder(tmp_path / "unused") == tmp_path / "unused"
    assert capsys.readouterr().err == ""


# ---------------------------------------------------------------------- files that would run something else than meant
def test_an_empty_profile_file_is_refused_not_run_as_the_ideal_machine(tmp_path, capsys):
    from testbed.profiles import Profile, ProfileError

    empty = tmp_path / "empty.toml"
    empty.write_text("")
    with pytest.raises(ProfileError, match="no imperfection table"):
        Profile.load(empty)
    assert main(["commission", "--twin", "--profile", str(empty), "--out", str(tmp_path / "run")]) == EXIT_USER_ERROR
    assert "--profile ideal" in capsys.readouterr().err and not (tmp_path / "run").exists()
    assert Profile.load("ideal").name == "ideal"  # the embedded ideal machine says what it is


HEADER = "plane,config,dq1,dq2,dq3,dq4,dq5,dq6,ind1,time_s\n"


@pytest.mark.parametrize(
    ("times", "message"),
    [
        ((-1.0, 2.0, 3.0), "row 1, column time_s = -1 s: expected a machine time ≥ 0"),
        ((5.0, 2.0, 9.0), "row 2, column time_s = 2 s is earlier than row 1's 5 s"),
    ],
)
def test_machine_time_that_is_negative_or_goes_back_is_an_error(tmp_path, times, message):
    from calib.acquisition.measurements import MeasurementError, read_measurements

    path = tmp_path / "m.csv"
    path.write_text(HEADER + "".join(f"0,{k},0,0,0,0,0,0,12.5,{t}\n" for k, t in enumerate(times)))
    with pytest.raises(MeasurementError, match=re.escape(message)):
        read_measurements(path)


def test_setup_help_lists_every_embedded_set_up(capsys, monkeypatch):
    from calib import defaults

    monkeypatch.setenv("COLUMNS", "400")  # no wrapping (textwrap would break a name at its hyphens)
    from calib.setup.references import SETUPS

    assert tuple(SETUPS) == defaults.EMBEDDED_SETUPS
    assert main(["setup", "--help"]) == EXIT_OK
    shown = capsys.readouterr().out
    assert all(name in shown for name in SETUPS)
