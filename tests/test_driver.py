"""From the virtual machine to a real one: JSON driver protocol, operator driver, validation, LinuxCNC."""

from __future__ import annotations

import io
import json
import re
import shlex
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from conftest import read_line

from calib import Geometry, inverse_kinematics
from calib.acquisition.driver import ConnectionLost, JsonMachine, ProtocolError, handle, serve_stream, serve_tcp
from calib.acquisition.hardware import MoveRefused
from calib.acquisition.measurements import MeasurementWriter, read_measurements
from calib.cli import EXIT_REFUSED, EXIT_USER_ERROR, main
from calib.design import DesignError, design_configurations
from calib.design.folder import save_design
from calib.design.mixed import load_setup_design
from calib.machine.linuxcnc import export_hal, genhexkins_inverse, hexcal_pose_to_linuxcnc, import_hal
from calib.machine.machine_file import MachineFileError
from calib.machine.workspace import sample_poses
from calib.run.procedure import run_procedure
from calib.setup.planes import ConstraintPlane, default_planes
from testbed import HardwareOptions, KinematicTwin, draw_true_machine

HEXCAL = str(Path(sys.executable).with_name("hexcal"))


@pytest.fixture(scope="module")
def small_design(design):
    return design_configurations(design, __import__("calib").C3, default_planes(__import__("calib").C3, 2), 6, rng=2)


def _twin(design, seed=5):
    return KinematicTwin(draw_true_machine(design, seed), HardwareOptions(), rng=seed)


def _serve_in_thread(machine, sessions=1):
    ready = threading.Event()
    port = {}

    def started(number):
        port["value"] = number
        ready.set()

    thread = threading.Thread(target=serve_tcp, args=(machine, "127.0.0.1", 0, "test", sessions, started), daemon=True)
    thread.start()
    ready.wait(10)
    return port["value"], thread


def test_a_run_through_the_protocol_gives_the_direct_run_s_measurements(design, small_design, tmp_path):
    direct = tmp_path / "direct.csv"
    with MeasurementWriter(direct, 3) as writer:
        run_procedure(_twin(design), small_design, writer)
    port, thread = _serve_in_thread(_twin(design))
    served = tmp_path / "served.csv"
    with JsonMachine.connect("127.0.0.1", port) as machine, MeasurementWriter(served, 3) as writer:
        run_procedure(machine, small_design, writer)
    thread.join(10)
    assert served.read_text() == direct.read_text()
    assert len(read_measurements(served)) >= 10


def test_serve_virtual_over_stdio_and_the_commission_driver(design, small_design, tmp_path):
    folder = save_design(small_design, tmp_path / "design")
    out = tmp_path / "run"
    command = f"stdio:{HEXCAL} serve-virtual --stdio --twin --seed 5"
    code = main(["commission", "--driver", command, "--design", str(folder), "--out", str(out), "--no-validation"])
    assert (out / "measurements.csv").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["configurations_accepted"] >= 10
    # 2 planes × 6 configurations cannot identify every parameter of C3 (the design's gauge says so):
    # the run says why, and writes no calibrated machine
    assert len(small_design.report.gauge.fixed) > 4
    assert code == EXIT_REFUSED and summary["status"] == "rank-deficient" and not summary["converged"]
    assert not (out / "calibrated.toml").exists()
    # a driver run keeps its design and what ran, like a virtual one
    assert (out / "design" / "design.toml").is_file() and (out / "outcomes.csv").is_file()
    settings = json.loads((out / "settings.json").read_text())
    assert settings["driver"] == command and settings["approach"] == "paper"
    assert "residual_rms_um" in summary and "rms_residual_um" not in summary  # the names virtual runs use


SMALL_SQUARE_SETUP = """
name = "small-square"
description = "the plate at three heights and the square's two faces, few configurations (a test's)"
[[reference]]
name = "plate"
normal = [0, 0, 1]
[[reference]]
name = "square-x"
normal = [-1, 0, 0]
flatness = 0.002
side = 300.0
square = "square"
[[reference]]
name = "square-y"
normal = [0, -1, 0]
flatness = 0.002
side = 300.0
square = "square"
second_face = true
[[mounting]]
name = "probe"
axis = [0, 0, 1]
[[mounting]]
name = "stylus-x"
axis = [1, 0, 0]
ball = [278.18, 53.49, -551.11]
[[mounting]]
name = "stylus-y"
axis = [0, 1, 0]
ball = [128.18, 203.49, -551.11]
[[square]]
name = "square"
[[touch]]
reference = "plate"
mounting = "probe"
levels = [0, 100, -100]
per_level = 26
[[touch]]
reference = "square-x"
mounting = "stylus-x"
per_level = 25
[[touch]]
reference = "square-y"
mounting = "stylus-y"
per_level = 25
"""


@pytest.mark.slow
def test_a_set_up_through_the_driver_measures_its_design_and_keeps_a_run_folder(tmp_path, capsys):
    """hexcal design --setup, then commission --driver on a served virtual lab: the operator's steps travel the
    protocol, the run folder holds what a virtual set-up run holds but the truth."""
    setup_file = tmp_path / "small-square.toml"
    setup_file.write_text(SMALL_SQUARE_SETUP)
    design = tmp_path / "design"
    assert main(["design", "--setup", str(setup_file), "--seed", "2", "--out", str(design)]) == 0
    capsys.readouterr()
    out = tmp_path / "run"
    server = f"stdio:{HEXCAL} serve-virtual --stdio --twin --seed 2 --setup {shlex.quote(str(setup_file))}"
    code = main(["commission", "--driver", server, "--design", str(design), "--out", str(out), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert summary == json.loads((out / "summary.json").read_text())
    assert summary["kind"] == "setup-driver" and summary["setup"] == "small-square" and summary["converged"]
    assert "true" not in summary["accuracy"] or summary["accuracy"]["true"] is None  # no truth behind a driver
    assert (code == 0) == (summary["status"] == "ok") and (out / "calibrated.toml").exists() == summary["accepted"]
    assert summary["configurations_planned"] == 128  # enough for 6 lost motions more: approached both ways
    assert summary["configurations_accepted"] >= 0.9 * summary["configurations_planned"]
    rows = read_measurements(out / "measurements.csv")
    assert len(rows.dq) == summary["configurations_accepted"] and rows.time is not None
    for name in ("design/design.toml", "design/configurations.csv", "settings.json", "report.md", "accuracy.png"):
        assert (out / name).is_file(), name
    report = (out / "report.md").read_text()
    assert summary["status"] in report and f"{summary['accuracy']['predicted']['max_um']:.1f}" in report
    # what it measured is a set-up's measurement file: identify --setup gives the run's statement from it
    argv = ["identify", "--setup", str(setup_file), "--machine", str(design / "machine.toml")]
    argv += ["--data", str(out / "measurements.csv"), "--out", str(tmp_path / "again.toml"), "--json"]
    main(argv)
    again = json.loads(capsys.readouterr().out)
    assert again["accuracy"]["predicted"]["max_um"] == pytest.approx(summary["accuracy"]["predicted"]["max_um"])
    # resumed, the finished run keeps every row, visits nothing again and comes to the same fit
    before = (out / "measurements.csv").read_bytes()
    assert main(["commission", "--driver", server, "--out", str(out), "--resume", "--json"]) == code
    captured = capsys.readouterr()
    resumed = json.loads(captured.out)
    assert f"resuming: {summary['configurations_accepted']} accepted configuration(s) kept" in captured.err
    assert (out / "measurements.csv").read_bytes() == before
    assert resumed["values"] == summary["values"] and resumed["accuracy"] == summary["accuracy"]
    # the design names its set-up: another one is refused by name, before anything is touched
    for argv, message in (
        (["--setup", "plate+square"], "the design is for set-up 'small-square'"),
        (["--setup", "plate+square", "--design", str(tmp_path / "missing")], "not a design folder"),
    ):
        if "--design" not in argv:
            argv = [*argv, "--design", str(design)]
        assert main(["commission", "--driver", server, *argv, "--out", str(tmp_path / "x")]) == EXIT_USER_ERROR
        assert message in capsys.readouterr().err
    assert main(["commission", "--driver", "manual", "--setup", "plate", "--out", str(tmp_path / "x")]) == 1
    assert "needs --design DIR" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    # a design folder whose configurations do not match its set-up is named by file and line
    configurations = design / "configurations.csv"
    lines = configurations.read_text().splitlines()
    lines[1] = ",".join(["0", "plate", "probe", "7.0", *lines[1].split(",")[4:]])
    configurations.write_text("\n".join(lines) + "\n")
    with pytest.raises(DesignError, match=r"configurations.csv, line 2: level 7 mm is not one of touch 0's levels"):
        load_setup_design(design)


DYING_DRIVER = """
import json, os, sys
from calib import Geometry
from calib.acquisition.driver import handle
from testbed import HardwareOptions, KinematicTwin, draw_true_machine
machine = KinematicTwin(draw_true_machine(Geometry.load("pmc-design"), 5), HardwareOptions(), rng=5)
for count, line in enumerate(sys.stdin):
    if count == 60:
        os._exit(1)  # the controller's link goes down mid-run
    reply, _ = handle(machine, line)
    print(json.dumps(reply), flush=True)
"""


def test_a_lost_link_says_how_to_resume(small_design, tmp_path, capsys):
    folder = save_design(small_design, tmp_path / "design")
    out = tmp_path / "run"
    (tmp_path / "driver.py").write_text(DYING_DRIVER)
    command = f"stdio:{shlex.quote(sys.executable)} {tmp_path / 'driver.py'}"
    code = main(["commission", "--driver", command, "--design", str(folder), "--out", str(out), "--no-validation"])
    err = capsys.readouterr().err
    assert code == EXIT_USER_ERROR and "ConnectionLost" in err and "Traceback" not in err
    assert f"--out {out} --resume" in err
    kept = read_measurements(out / "measurements.csv")
    assert 1 <= len(kept) < 12


@pytest.mark.parametrize(
    ("line", "name"),
    [
        ("not json", "MalformedRequest"),
        ('{"id": 1}', "MalformedRequest"),
        ('{"id": 2, "op": "fly"}', "UnknownOperation"),
        ('{"id": 3, "op": "move_legs", "path": [[0, 0, 151, 0, 0, 0]]}', "MoveRefused"),
        ('{"id": 4, "op": "move_legs", "path": "up"}', "MalformedRequest"),
        ('{"id": 5, "op": "set_table"}', "MalformedRequest"),
    ],
)
def test_protocol_errors_are_named(design, line, name):
    reply, done = handle(_twin(design), line)
    assert not reply["ok"] and reply["error"]["name"] == name and not done


def test_an_out_of_travel_reading_is_a_flag_not_an_error(design):
    machine = _twin(design)
    reply, _ = handle(machine, json.dumps({"id": 1, "op": "set_table", "height": 60.0}))
    assert reply["ok"]
    reply, _ = handle(machine, json.dumps({"id": 2, "op": "read_indicators"}))
    assert reply["ok"] and reply["result"]["in_travel"] == [False]


def test_a_set_up_s_operator_steps_travel_the_protocol_and_a_plate_machine_says_it_has_none(design):
    from calib.setup.references import SETUPS
    from testbed.lab.references import SetupBench, draw_true_references

    setup = SETUPS["plate+square"]
    truth = draw_true_machine(design, 5)
    bench = SetupBench(_twin(design), draw_true_references(setup, design, truth, 5), 0.0, 1e-3, 25.0)
    for k, request in enumerate(
        (
            {"op": "place_reference", "name": "square-x", "level": 0.0},
            {"op": "mount_indicators", "mount": "stylus-x"},
            {"op": "read_indicators"},
        )
    ):
        reply, _ = handle(bench, json.dumps({"id": k, **request}))
        assert reply["ok"], reply
    assert len(reply["result"]["values"]) == 1
    reply, _ = handle(bench, json.dumps({"id": 9, "op": "place_reference", "name": "overhead"}))
    assert not reply["ok"] and "no reference 'overhead'" in reply["error"]["message"]
    reply, _ = handle(_twin(design), json.dumps({"id": 10, "op": "place_reference", "name": "square-x"}))
    assert not reply["ok"] and reply["error"]["name"] == "NotSupported"
    # the client side is a set-up machine: the procedure can drive a driver
    from calib.acquisition.hardware import SetupMachine

    assert issubclass(JsonMachine, SetupMachine)


def test_a_dropped_connection_is_reported_and_keeps_the_rows(design, small_design, tmp_path):
    class Dropping(KinematicTwin):
        moves = 0

        def move_legs(self, path, feed_rate=100.0):
            Dropping.moves += 1
            if Dropping.moves > 25:
                raise OSError("the controller's link went down")  # the server drops the client
            return super().move_legs(path, feed_rate)

    server = Dropping(draw_true_machine(design, 5), HardwareOptions(), rng=5)
    port, _ = _serve_in_thread(server)
    data = tmp_path / "m.csv"
    with pytest.raises(ConnectionLost, match="ConnectionLost"):
        with JsonMachine.connect("127.0.0.1", port, timeout=20) as machine, MeasurementWriter(data, 3) as writer:
            run_procedure(machine, small_design, writer)
    kept = read_measurements(data)
    assert 1 <= len(kept) < 12


def test_move_refused_travels_as_move_refused(design):
    lines = io.StringIO(
        json.dumps({"id": 1, "op": "hello", "version": 1})
        + "\n"
        + json.dumps({"id": 2, "op": "move_legs", "path": [[0, 0, 200.0, 0, 0, 0]]})
        + "\n"
    )
    out = io.StringIO()
    serve_stream(_twin(design), lines, out)
    replies = [json.loads(r) for r in out.getvalue().splitlines()]
    assert replies[0]["result"]["version"] == 1
    assert replies[1]["error"]["name"] == "MoveRefused"
    client = JsonMachine(io.StringIO(out.getvalue()), io.StringIO())
    with pytest.raises(MoveRefused):
        client.move_legs(np.zeros((1, 6)))
    with pytest.raises(ProtocolError, match="MalformedReply"):
        JsonMachine(io.StringIO("garbage\n"), io.StringIO())


@pytest.mark.slow
def test_manual_driver_in_a_terminal_with_a_typo_and_an_out_of_band_reading(design, tmp_path):
    """A person at a terminal: confirms moves, types readings (one typo, one out of band), quits, resumes."""
    pexpect = pytest.importorskip("pexpect")
    plan = design_configurations(design, __import__("calib").C1, [ConstraintPlane(0.0)], 4, rng=1)
    folder = save_design(plan, tmp_path / "design")
    out = tmp_path / "manual"
    twin = _twin(design, seed=8)  # the machine the person operates
    twin.mount_indicators("probe")
    mistakes = {"typo": False, "band": False, "lag": []}

    def session(stop_after_rows):
        child = pexpect.spawn(
            HEXCAL,
            [
                "commission",
                "--driver",
                "manual",
                "--design",
                str(folder),
                "--out",
                str(out),
                "--no-validation",
                *(["--resume"] if stop_after_rows is None else []),
            ],
            encoding="utf-8",
            timeout=120,
        )
        targets = []
        while True:
            index = child.expect(
                [
                    r"TARGET dq = \[([^\]]*)\]",
                    r"confirm the move.*: ",
                    r"READ indicator .*: ",
                    r"press Enter.*: ",
                    r"READ encoders dq1\.\.dq6 \(mm\) \[Enter = ([^\]]*)\]: ",
                    pexpect.EOF,
                ]
            )
            if index == 0:
                targets.append([float(v) for v in child.match.group(1).split(",")])
            elif index == 1:
                twin.move_legs(np.array(targets))
                targets = []
                child.sendline("")
            elif index == 2:
                value = twin.read_indicators().values[0]
                if not mistakes["typo"]:
                    mistakes["typo"] = True
                    child.sendline("12.5o3")
                    child.expect("could not read")
                    child.expect(r"READ indicator .*: ")
                if not mistakes["band"] and len(read_measurements_safe(out)) >= 1:
                    mistakes["band"] = True  # a reading 10 µm off: the generator must correct
                    child.sendline(f"{value + 0.010:.3f}")
                    child.expect(r"deviate by")
                    continue
                child.sendline(f"{value:.3f}")
                if stop_after_rows is not None and len(read_measurements_safe(out)) >= stop_after_rows:
                    child.expect([r"TARGET", r"READ", r"press"])
                    child.sendline("q")
                    child.expect(pexpect.EOF)
                    break
            elif index == 3:
                child.sendline("")
            elif index == 4:
                shown = [float(v) for v in child.match.group(1).split(",")]
                assert all(len(v.strip().split(".")[1]) == 4 for v in child.match.group(1).split(","))  # 0.1 µm
                np.testing.assert_allclose(shown, twin.read_encoders(), atol=0.6e-4)
                rows = read_measurements_safe(out)
                typed_row = any(
                    np.allclose(row, lag, atol=1e-9) for row in getattr(rows, "dq", []) for lag in mistakes["lag"]
                )
                if len(rows) >= 1 and not typed_row:
                    # the controller shows a following error on leg 1: the file must record what it shows
                    mistakes["lag"].append([shown[0] + 0.0012, *shown[1:]])
                    child.sendline(" ".join(f"{v:.4f}" for v in mistakes["lag"][-1]))
                else:
                    child.sendline("")
            else:
                break
        child.close()
        return child.exitstatus

    session(stop_after_rows=2)
    first = read_measurements(out / "measurements.csv")
    assert len(first) >= 2 and mistakes["typo"] and mistakes["band"]
    readme = " ".join((Path(__file__).parents[1] / "README.md").read_text().split())
    assert "Enter takes the last target" in readme and "What is recorded is what you typed" in readme
    session(stop_after_rows=None)
    final = read_measurements(out / "measurements.csv")
    assert len(final) >= len(first)
    np.testing.assert_array_equal(final.dq[: len(first)], first.dq)  # resumed: nothing lost or rewritten
    # a typed encoder reading is what the file holds, not the commanded target
    assert mistakes["lag"] and any(np.allclose(row, lag, atol=1e-9) for row in final.dq for lag in mistakes["lag"])
    assert sorted(zip(final.plane, final.config, strict=True)) == sorted(
        set(zip(final.plane, final.config, strict=True))
    )


def read_measurements_safe(out):
    try:
        return read_measurements(out / "measurements.csv")
    except Exception:
        return []


def test_validate_cli_on_a_measured_line_and_on_the_testbed(tmp_path, capsys):
    line = tmp_path / "line.csv"
    positions = np.linspace(0, 200, 21)
    line.write_text("position,reading\n" + "".join(f"{p},{12.5 + 0.001 * np.sin(p / 30):.6f}\n" for p in positions))
    assert main(["validate", "--machine", "pmc-design", "--data", str(line), "--out", str(tmp_path / "v.png")]) == 0
    out = capsys.readouterr().out
    assert "P-V" in out and (tmp_path / "v.png").exists()
    assert main(["validate", "--machine", "pmc-design", "--virtual", "--twin", "--seed", "3"]) == 0
    assert "height error P-V" in capsys.readouterr().out
    bad = tmp_path / "bad.csv"
    bad.write_text("y,r\n1,2\n")
    assert main(["validate", "--machine", "pmc-design", "--data", str(bad)]) == EXIT_USER_ERROR
    assert "expected the header position,reading" in capsys.readouterr().err


def test_linuxcnc_round_trip_and_inverse_kinematics(design, tmp_path):
    machine = design.perturbed(12)
    hal, ini = export_hal(machine, source="calibrated.toml", run="runs/x")
    (tmp_path / "a.hal").write_text(hal)
    (tmp_path / "a.ini").write_text(ini)
    assert "calibrated.toml" in hal and "runs/x" in hal
    first = import_hal(tmp_path / "a.hal", tmp_path / "a.ini", probe=tuple(machine.probe_ball))
    hal2, ini2 = export_hal(first)
    (tmp_path / "b.hal").write_text(hal2)
    (tmp_path / "b.ini").write_text(ini2)
    second = import_hal(tmp_path / "b.hal", tmp_path / "b.ini", probe=tuple(machine.probe_ball))
    np.testing.assert_allclose(second.parameters(), first.parameters(), rtol=0, atol=1e-9)
    np.testing.assert_allclose(first.parameters(), machine.parameters(), rtol=0, atol=1e-9)
    # genhexkins' inverse kinematics on the exported numbers equals ours
    base = np.array(
        [[float(v) for v in re.findall(rf"setp genhexkins\.base\.{n}\.[xyz] (\S+)", hal)] for n in range(6)]
    )
    platform = np.array(
        [[float(v) for v in re.findall(rf"setp genhexkins\.platform\.{n}\.[xyz] (\S+)", hal)] for n in range(6)]
    )
    poses = sample_poses(machine, 200, rng=4)
    struts = genhexkins_inverse(base, platform, hexcal_pose_to_linuxcnc(poses))
    np.testing.assert_allclose(struts - machine.leg_offsets, inverse_kinematics(machine, poses), rtol=0, atol=1e-9)


def test_linuxcnc_cli_and_errors(tmp_path, capsys):
    assert main(["export", "linuxcnc", "pmc-paper-table2", "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    out = tmp_path / "imported.toml"
    assert (
        main(
            [
                "import",
                "linuxcnc",
                str(tmp_path / "genhexkins.hal"),
                "--ini",
                str(tmp_path / "genhexkins-joints.ini"),
                "--probe",
                "128.18,53.49,-551.11",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    captured = capsys.readouterr()
    assert "base joints shifted" in captured.out and "warning" not in captured.err
    without = tmp_path / "no-probe.toml"
    hal, ini = str(tmp_path / "genhexkins.hal"), str(tmp_path / "genhexkins-joints.ini")
    assert main(["import", "linuxcnc", hal, "--ini", ini, "--out", str(without)]) == 0
    assert "no --probe given: the probe ball" in capsys.readouterr().err  # said, not silently at P1
    np.testing.assert_array_equal(Geometry.load(without).probe_ball, 0.0)
    np.testing.assert_allclose(
        Geometry.load(out).parameters(), Geometry.load("pmc-paper-table2").parameters(), atol=1e-9
    )
    broken = tmp_path / "broken.hal"
    broken.write_text((tmp_path / "genhexkins.hal").read_text().replace("setp genhexkins.base.3.y", "# gone"))
    assert (
        main(["import", "linuxcnc", str(broken), "--ini", str(tmp_path / "genhexkins-joints.ini")]) == EXIT_USER_ERROR
    )
    assert "genhexkins.base.3.y is missing" in capsys.readouterr().err


def test_serve_virtual_announces_its_port_only_once_listening(spawn):
    """hexcal serve-virtual over TCP as a user starts it: the line it prints is a promise a client can keep."""
    server = spawn(
        [HEXCAL, "serve-virtual", "--twin", "--port", "0", "--sessions", "1"], stderr=subprocess.PIPE, text=True
    )
    line = read_line(server.stderr, timeout=180)
    match = re.search(r"serving .* on tcp://127\.0\.0\.1:(\d+)", line)
    assert match, line
    port = int(match.group(1))
    assert port != 0  # the bound port, not the one asked for
    with JsonMachine.connect("127.0.0.1", port) as machine:  # no retry: it must be listening already
        assert machine.server.startswith("virtual PMC")
        assert machine.read_encoders().tolist() == [0.0] * 6
    assert server.wait(60) == 0


def test_serve_virtual_refuses_a_taken_or_impossible_port(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        busy = subprocess.run(
            [HEXCAL, "serve-virtual", "--twin", "--port", str(port)], capture_output=True, text=True, timeout=300
        )
    assert busy.returncode == EXIT_USER_ERROR
    assert f"cannot listen on tcp://127.0.0.1:{port}" in busy.stderr and "in use" in busy.stderr
    assert "serving" not in busy.stderr and "Traceback" not in busy.stderr
    impossible = subprocess.run([HEXCAL, "serve-virtual", "--port", "99999"], capture_output=True, text=True)
    assert impossible.returncode == 2 and "expected a TCP port from 0 to 65535" in impossible.stderr
    assert "internal error" not in impossible.stderr


def test_an_unreachable_driver_is_a_clear_error(small_design, tmp_path, capsys):
    folder = save_design(small_design, tmp_path / "design")
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]  # nothing listens here once the probe is closed
    code = main(
        ["commission", "--driver", f"tcp://127.0.0.1:{port}", "--design", str(folder), "--out", str(tmp_path / "run")]
    )
    err = capsys.readouterr().err
    assert code == EXIT_USER_ERROR and "ConnectionLost: cannot connect" in err and "Traceback" not in err


def test_linuxcnc_units_limits_and_unmodelled_parameters(tmp_path):
    """As LinuxCNC's INI conventions have it: [TRAJ] LINEAR_UNITS, each [JOINT_n]'s HOME_OFFSET and limits."""
    machine = Geometry.load("pmc-paper-table2")
    hal, ini = export_hal(machine)
    (tmp_path / "mm.hal").write_text(hal)
    (tmp_path / "mm.ini").write_text(ini)
    reference = import_hal(tmp_path / "mm.hal", tmp_path / "mm.ini")
    assert tuple(reference.stroke) == pytest.approx(tuple(machine.stroke))  # the limits are the stroke
    # the same machine in inches: every length of the HAL and the INI divided by 25.4
    inch_hal = re.sub(
        r"(setp genhexkins\.\w+\.\d\.[xyz]) (\S+)", lambda m: f"{m.group(1)} {float(m.group(2)) / 25.4!r}", hal
    )
    assert "LINEAR_UNITS = mm" in ini
    inch_ini = re.sub(
        r"^(HOME_OFFSET|HOME|MIN_LIMIT|MAX_LIMIT) = (.+)$",  # [TRAJ] HOME: X Y Z in inches, A B C in degrees
        lambda m: (
            f"{m.group(1)} = "
            + " ".join(repr(float(v) / 25.4 if k < 3 else float(v)) for k, v in enumerate(m.group(2).split()))
        ),
        ini.replace("LINEAR_UNITS = mm", "LINEAR_UNITS = inch"),
        flags=re.M,
    )
    (tmp_path / "in.hal").write_text(inch_hal)
    (tmp_path / "in.ini").write_text(inch_ini)
    inches = import_hal(tmp_path / "in.hal", tmp_path / "in.ini")
    np.testing.assert_allclose(inches.parameters(), reference.parameters(), atol=1e-9)
    assert any("LINEAR_UNITS inch" in note for note in inches.notes)
    # exported back in inches: the numbers the inch configuration holds, and an import gives the machine again
    hal_in, ini_in = export_hal(inches, units="inch")
    assert "LINEAR_UNITS = inch" in ini_in and "Units: inch" in hal_in
    (tmp_path / "back.hal").write_text(hal_in)
    (tmp_path / "back.ini").write_text(ini_in)
    np.testing.assert_allclose(
        import_hal(tmp_path / "back.hal", tmp_path / "back.ini").parameters(), reference.parameters(), atol=1e-9
    )
    # limits that differ: the stroke every joint allows, said
    uneven = ini.replace(
        f"MAX_LIMIT = {float(machine.leg_offsets[2] + machine.stroke[1])!r}",
        f"MAX_LIMIT = {float(machine.leg_offsets[2] + 100.0)!r}",
    )
    (tmp_path / "uneven.ini").write_text(uneven)
    narrowed = import_hal(tmp_path / "mm.hal", tmp_path / "uneven.ini")
    assert narrowed.stroke[1] == pytest.approx(100.0) and any("limits differ" in n for n in narrowed.notes)
    (tmp_path / "inverted.ini").write_text(
        ini.replace("MIN_LIMIT", "MAX_LIMIT_X")
        .replace("MAX_LIMIT =", "MIN_LIMIT =")
        .replace("MAX_LIMIT_X", "MAX_LIMIT")
    )
    with pytest.raises(MachineFileError, match="MIN_LIMIT < HOME_OFFSET < MAX_LIMIT"):
        import_hal(tmp_path / "mm.hal", tmp_path / "inverted.ini")
    (tmp_path / "nolimits.ini").write_text(re.sub(r"^(MIN|MAX)_LIMIT.*$", "", ini, flags=re.M))
    assumed = import_hal(tmp_path / "mm.hal", tmp_path / "nolimits.ini")
    assert any("stroke assumed" in note for note in assumed.notes)
    # what genhexkins can carry but hexcal's model does not: refused by name, never dropped
    (tmp_path / "lead.hal").write_text(hal + "setp genhexkins.screw-lead 5.0\n")
    with pytest.raises(MachineFileError, match=re.escape("genhexkins.screw-lead = 5.0")):
        import_hal(tmp_path / "lead.hal", tmp_path / "mm.ini")
    (tmp_path / "zero.hal").write_text(hal + "setp genhexkins.tool-offset 0\n")
    assert import_hal(tmp_path / "zero.hal", tmp_path / "mm.ini").parameters() == pytest.approx(reference.parameters())
