"""The hexcal command line: machine show / check, and errors without tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from calib import PARAMETER_NAMES, Geometry
from calib.cli import EXIT_USER_ERROR, main


def test_machine_show_text(capsys):
    assert main(["machine", "show", "pmc-design"]) == 0
    out = capsys.readouterr().out
    assert "machine pmc-design" in out
    assert "1088.940" in out and "-551.110" in out
    assert "W_B1z" in out and "reach from home" in out


def test_machine_show_json(capsys, tmp_path):
    path = Geometry.load("pmc-paper-table2").save(tmp_path / "t2.toml")
    assert main(["machine", "show", str(path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert list(report["parameters"]) == list(PARAMETER_NAMES)
    assert report["parameters"]["q_off1"] == 848.42
    assert set(report["workspace"]["reach_from_home"]) == {"wx", "wy", "wz", "px", "py", "pz"}


def test_machine_check_ok_and_reports_changes(capsys, tmp_path):
    text = Geometry.load("pmc-design").to_toml()
    text = text.replace("[0.0, 0.0, 0.0],", "[5.0, 0.0, 0.0],", 1)  # B1 off the origin
    path = tmp_path / "shifted.toml"
    path.write_text(text)
    assert main(["machine", "check", str(path)]) == 0
    out = capsys.readouterr().out
    assert "ok: machine 'pmc-design'" in out
    assert "B1 is the origin" in out


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        ("name = 'x'\n[base]\njoints = []\n", "[platform]: table is missing"),
        ("name = 'x'\n[base\n", "not a valid TOML file"),
        (None, "no such machine file"),
    ],
)
def test_machine_check_errors_without_traceback(capsys, tmp_path, content, expected):
    path = tmp_path / "bad.toml"
    if content is not None:
        path.write_text(content)
    assert main(["machine", "check", str(path)]) == EXIT_USER_ERROR
    captured = capsys.readouterr()
    assert expected in captured.err
    assert "Traceback" not in captured.err
    assert all(line.startswith(f"hexcal: error: {path}: ") for line in captured.err.strip().splitlines())


def test_machine_check_names_every_problem_once(capsys, tmp_path):
    """One message per problem, not only the first (README: machine check)."""
    text = Geometry.load("pmc-design").to_toml()
    text = text.replace("[850.0, 850.0,", "[850.0, -850.0,").replace("[-150.0, 150.0]", "[150.0, -150.0]")
    text = text.replace("[probe]\nball", "[probe]\ncolour = 'red'\nball")
    path = tmp_path / "three.toml"
    path.write_text(text)
    assert main(["machine", "check", str(path)]) == EXIT_USER_ERROR
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 3, lines
    assert "[probe]: unknown key(s) ['colour']" in lines[0]
    assert "legs.offset[1]: expected a positive leg length" in lines[1]
    assert "legs.stroke: expected [lower, upper] with lower < upper" in lines[2]


def test_machine_check_refuses_a_probe_that_never_reaches_the_table(capsys, tmp_path):
    path = tmp_path / "high.toml"
    path.write_text(Geometry.load("pmc-design").to_toml().replace("1190.45]", "2500.0]"))
    assert main(["machine", "check", str(path)]) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert "probe.ball: at home the ball is at z = 1309.5 mm" in err and "can never touch the table top" in err


def test_console_script_runs_and_fails_cleanly(tmp_path):
    """The installed entry point, as a user runs it."""
    script = Path(sys.executable).with_name("hexcal")
    assert script.exists(), "the hexcal console script is not installed beside this Python"
    ok = subprocess.run([script, "machine", "show", "pmc-design"], capture_output=True, text=True)
    assert ok.returncode == 0 and "machine pmc-design" in ok.stdout
    bad = tmp_path / "nan.toml"
    bad.write_text(Geometry.load("pmc-design").to_toml().replace("-551.11", "nan"))
    failed = subprocess.run([script, "machine", "check", str(bad)], capture_output=True, text=True)
    assert failed.returncode == EXIT_USER_ERROR
    assert "probe.ball[2]: expected a finite number" in failed.stderr
    assert "Traceback" not in failed.stderr


# ---------------------------------------------------------------------- every command: help, --json
def _commands(parser, path=()):
    """Every (sub)command parser of the command line, with its path of command names."""
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                if not any(isinstance(a, argparse._SubParsersAction) for a in sub._actions):
                    yield (*path, name), sub
                yield from _commands(sub, (*path, name))


#: Commands that report no result of their own: a server, the viewer.
NO_RESULT = {("serve-virtual",), ("replay",)}


def test_every_option_has_help_with_its_default_and_every_result_has_json():
    import argparse

    from calib.cli import build_parser

    commands = dict(_commands(build_parser()))
    assert len(commands) >= 15
    for path, parser in commands.items():
        options = {}
        for action in parser._actions:
            if isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
                continue
            name = "/".join(action.option_strings) or action.dest
            assert action.help, f"hexcal {' '.join(path)} {name}: no help text"
            options[name] = action
            if action.option_strings and not action.required:
                shown = parser._get_formatter()._get_help_string(action)
                assert "default" in shown.lower(), f"hexcal {' '.join(path)} {name}: its help shows no default"
        assert ("--json" in options) == (path not in NO_RESULT), f"hexcal {' '.join(path)}: --json"
        text = parser.format_help()
        assert "(default: None)" not in text, f"hexcal {' '.join(path)}: a default shown as None"


def _json_of(capsys, argv):
    code = main(argv)
    captured = capsys.readouterr()
    return code, json.loads(captured.out)


def test_json_outputs_carry_the_keys_of_the_files_written(tmp_path, capsys):
    import tomllib

    # design: design.toml's tables
    folder = tmp_path / "design"
    code, data = _json_of(
        capsys, ["design", "--constraint", "C3", "--planes", "2", "--per-plane", "6", "--out", str(folder), "--json"]
    )
    written = tomllib.loads((folder / "design.toml").read_text())
    assert code == 0 and {key: data[key] for key in written} == json.loads(json.dumps(written))
    assert data["standard_errors_um"] and "problems" in data
    # export and import: the machine file's tables, the pins written
    code, exported = _json_of(capsys, ["export", "linuxcnc", "pmc-paper-table2", "--out", str(tmp_path), "--json"])
    hal = (tmp_path / "genhexkins.hal").read_text()
    assert code == 0 and exported["setp"] and all(f"setp {pin} " in hal for pin in exported["setp"])
    machine = tmp_path / "imported.toml"
    code, imported = _json_of(
        capsys,
        [
            "import",
            "linuxcnc",
            str(tmp_path / "genhexkins.hal"),
            "--ini",
            str(tmp_path / "genhexkins-joints.ini"),
            "--probe",
            "128.18,53.49,-551.11",
            "--out",
            str(machine),
            "--json",
        ],
    )
    tables = tomllib.loads(machine.read_text())
    assert code == 0 and {key: imported[key] for key in tables} == json.loads(json.dumps(tables))
    # machine check: machine show's keys, and the verdict
    code, checked = _json_of(capsys, ["machine", "check", str(machine), "--json"])
    _, shown = _json_of(capsys, ["machine", "show", str(machine), "--json"])
    assert code == 0 and checked["ok"] and set(shown) <= set(checked)
    # validate: the keys of a run's validation.json entries
    line = tmp_path / "line.csv"
    line.write_text("position,reading\n0,12.5\n100,12.501\n200,12.4995\n")
    code, validated = _json_of(capsys, ["validate", "--machine", "pmc-design", "--data", str(line), "--json"])
    assert code == 0 and set(validated) == {"model", "positions_mm", "heights_mm", "heights_um", "peak_to_valley_um"}
    assert validated["peak_to_valley_um"] == pytest.approx(1.5)
