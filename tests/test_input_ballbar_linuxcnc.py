"""Unit and scale mistakes in ballbar traces and LinuxCNC configurations are refused by name (issue 24, items 5, 10
and 11): a trace in inches or with deviations scaled far beyond the bar's range, a NaN or blank cell, a trace whose
model is gone once its run folder is copied; a pin set twice, an INI without LINEAR_UNITS, an inch INI over a mm
HAL; an inch configuration that came back in mm, the export's tool-offset advice, machine show's text."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

from calib import Geometry, inverse_kinematics, point_positions
from calib.checks.ballbar import BallbarTrace, circle_angles, evaluate_trace, read_trace
from calib.cli import EXIT_OK, EXIT_USER_ERROR, main
from calib.errors import HexcalError
from calib.machine.linuxcnc import genhexkins_inverse, import_hal, linuxcnc_pose
from calib.machine.workspace import sample_poses
from testbed import HardwareOptions, KinematicTwin, draw_true_machine
from testbed.imperfections import Imperfections
from testbed.lab.ballbar import ballbar_check

INCH = 25.4


# ---------------------------------------------------------------------------------------------------- ballbar
def _trace_text(radius: float = 100.0, deviations_um=None, extra_header: str = "") -> str:
    """A trace file as a ballbar program writes it: 12 points of a 5 µm ellipse (µm), in ``radius`` (mm)."""
    angles = np.arange(0.0, 360.0, 30.0)
    values = 5.0 * np.cos(2 * np.radians(angles)) if deviations_um is None else deviations_um
    header = (
        f"# plane: xy\n# radius_mm: {radius}\n# centre_mm: 0 0 0\n# direction: ccw\n# feed_mm_per_min: 1000\n"
        f"# model: pmc-design\n{extra_header}angle_deg,deviation_um\n"
    )
    return header + "".join(f"{a:.1f},{v}\n" for a, v in zip(angles, values, strict=True))


def test_a_trace_in_inches_is_refused_with_the_radii_a_ballbar_has_and_the_conversion(tmp_path, capsys):
    path = tmp_path / "inch.csv"
    path.write_text(_trace_text(radius=3.937))
    with pytest.raises(HexcalError, match=r"inch\.csv:2: radius_mm 3\.937") as error:
        read_trace(path)
    message = str(error.value)
    assert "25.4" in message and "100 mm" in message and "inch" in message  # 3.937 in is the usual 100 mm bar
    assert re.search(r"\d+[–-]\d+ mm", message)  # the plausible range is said
    code = main(["validate", "--machine", "pmc-design", "--ballbar", str(path)])
    err = capsys.readouterr().err
    assert code == EXIT_USER_ERROR and "radius_mm 3.937" in err and "Traceback" not in err
    # a radius no conversion explains: the range alone
    path.write_text(_trace_text(radius=5000.0))
    with pytest.raises(HexcalError, match="radius_mm 5000") as error:
        read_trace(path)
    assert "25.4" not in str(error.value)
    # programmatic traces are held to it too
    with pytest.raises(HexcalError, match="radius"):
        BallbarTrace("xy", 3.937, np.zeros(3), "ccw", 1000.0, "pmc-design", circle_angles("ccw", 8), np.zeros(9))


def test_deviations_far_beyond_the_bar_s_range_are_a_scale_error_not_over_range(tmp_path, capsys):
    # 1000× too large (nm written as µm): 5 mm on a ±1 mm bar
    scaled = tmp_path / "scaled.csv"
    scaled.write_text(_trace_text(deviations_um=5000.0 * np.cos(2 * np.radians(np.arange(0.0, 360.0, 30.0)))))
    with pytest.raises(HexcalError, match=r"scaled\.csv:8: deviation_um 5000") as error:
        read_trace(scaled)
    message = str(error.value)
    assert "±1 mm" in message and "scale" in message and "over range" not in message.replace("'over-range'", "")
    code = main(["validate", "--machine", "pmc-design", "--ballbar", str(scaled)])
    assert code == EXIT_USER_ERROR and "scaled.csv:8" in capsys.readouterr().err
    # a reading just beyond the range: the bar would have read over range there; its range can be stated
    beyond = np.full(12, 10.0)
    beyond[3] = 1500.0
    path = tmp_path / "beyond.csv"
    path.write_text(_trace_text(deviations_um=beyond))
    with pytest.raises(HexcalError, match=r"beyond\.csv:11: deviation_um 1500.*range_mm"):
        read_trace(path)
    path.write_text(_trace_text(deviations_um=beyond, extra_header="# range_mm: 2\n"))
    assert read_trace(path).measuring_range == 2.0 and evaluate_trace(read_trace(path)) is not None
    # a trace file of before (no range_mm) reads, with the default ±1 mm bar, and a written one states its range
    old = tmp_path / "old.csv"
    old.write_text(_trace_text())
    trace = read_trace(old)
    assert trace.measuring_range == 1.0 and "# range_mm: 1\n" in trace.to_csv()


def test_a_nan_or_blank_deviation_is_a_malformed_cell_named_by_line_and_over_range_still_reads(tmp_path):
    for cell in ("nan", "NaN", "", "inf"):
        values = [str(v) for v in np.full(12, 3.0)]
        values[4] = cell
        path = tmp_path / "cell.csv"
        path.write_text(_trace_text(deviations_um=values))
        with pytest.raises(HexcalError, match=r"cell\.csv:12: .*deviation_um") as error:
            read_trace(path)
        assert "over-range" in str(error.value)  # how a reading the bar could not take is written instead
    values = [str(v) for v in np.full(12, 3.0)]
    values[4] = "over-range"
    path = tmp_path / "over.csv"
    path.write_text(_trace_text(deviations_um=values))
    trace = read_trace(path)
    assert trace.over_range.sum() == 1 and evaluate_trace(trace) is None
    angles = [f"{a:.1f}" for a in np.arange(0.0, 360.0, 30.0)]
    angles[2] = "nan"
    path.write_text(_trace_text().replace("60.0,", "nan,"))
    with pytest.raises(HexcalError, match=r"over\.csv:10: .*angle_deg"):
        read_trace(path)


def _virtual_run(folder):
    """A run folder's ballbar traces, from the functions a commissioning uses: a twin commanded with the design and
    with its own truth (a model that is no file of the folder), 8 points a circle."""
    design = Geometry.load("pmc-design")
    truth = draw_true_machine(design, 3)
    twin = lambda: KinematicTwin(truth, HardwareOptions(), rng=0, imperfections=Imperfections())  # noqa: E731
    ballbar_check(truth, {"design": design, "calibrated": truth}, twin, folder, rng=0, points=8)
    return truth


def test_a_copied_run_folder_s_ballbar_traces_still_validate(tmp_path, capsys, monkeypatch):
    truth = _virtual_run(tmp_path / "run")
    truth_file = tmp_path / "truth.toml"
    truth.save(truth_file)
    copy = tmp_path / "elsewhere" / "copied-run"
    shutil.copytree(tmp_path / "run", copy)
    shutil.rmtree(tmp_path / "run")
    loose = tmp_path / "traces"  # the ballbar folder alone, copied out of its run
    shutil.copytree(copy / "ballbar", loose)
    monkeypatch.chdir(tmp_path / "elsewhere")
    for path in (copy / "ballbar" / "calibrated-xy-ccw.csv", loose / "calibrated-yz-cw.csv"):
        capsys.readouterr()
        code = main(["validate", "--machine", str(truth_file), "--ballbar", str(path), "--json"])
        assert code == EXIT_OK, capsys.readouterr().err
        printed = json.loads(capsys.readouterr().out)
        # commanded with the truth and predicted by it: the prediction is ~nothing, the measurement the bar's own
        assert printed["predicted"]["circular_deviation_um"] < 1e-3
        assert printed["measured"]["circular_deviation_um"] == pytest.approx(
            evaluate_trace(read_trace(path)).circular_deviation_um
        )
    code = main(["validate", "--machine", str(truth_file), "--ballbar", str(loose / "design-yz-ccw.csv"), "--json"])
    assert code == EXIT_OK and json.loads(capsys.readouterr().out)["commanded"] == "pmc-design"


def test_a_trace_s_model_file_is_found_beside_the_trace_never_in_the_working_directory(tmp_path, capsys, monkeypatch):
    """A header naming ``../calibrated.toml`` that is not there: refused naming where it was looked for, even when
    the working directory happens to have such a file (another run's machine would predict silently wrong)."""
    (tmp_path / "run" / "ballbar").mkdir(parents=True)
    trace = tmp_path / "run" / "ballbar" / "calibrated-xy-ccw.csv"
    trace.write_text(_trace_text().replace("# model: pmc-design", "# model: ../calibrated.toml"))
    (tmp_path / "other" / "cwd").mkdir(parents=True)
    Geometry.load("pmc-design").save(tmp_path / "other" / "calibrated.toml")  # ../calibrated.toml from the cwd
    monkeypatch.chdir(tmp_path / "other" / "cwd")
    code = main(["validate", "--machine", "pmc-design", "--ballbar", str(trace)])
    err = capsys.readouterr().err
    assert code == EXIT_USER_ERROR and str(tmp_path / "run" / "calibrated.toml") in err and "--commanded" in err
    # --commanded is the user's own: relative to the working directory as every option
    code = main(["validate", "--machine", "pmc-design", "--ballbar", str(trace), "--commanded", "../calibrated.toml"])
    assert code == EXIT_OK, capsys.readouterr().err


# ---------------------------------------------------------------------------------------------------- LinuxCNC
def _ring(radius: float, degrees) -> list[np.ndarray]:
    return [radius * np.array([np.cos(np.radians(a)), np.sin(np.radians(a)), 0.0]) for a in degrees]


def hanging(
    units: str = "mm", linear_units: bool = True, base_degrees=(-10, 10, 110, 130, 230, 250)
) -> tuple[str, str]:
    """A 6-6 machine hanging 700 mm below its base: HAL and INI in ``units``, with or without [TRAJ] LINEAR_UNITS
    (``base_degrees``: where the base joints are on their 500 mm circle)."""
    base, platform, height = _ring(500.0, base_degrees), _ring(200.0, (-50, 50, 70, 170, 190, 290)), -700.0
    scale = 1.0 / (INCH if units == "inch" else 1.0)
    lengths = np.linalg.norm(np.array([0.0, 0.0, height]) + np.array(platform) - np.array(base), axis=1)
    hal = "".join(
        f"setp genhexkins.{part}.{n}.{axis} {value * scale:.9f}\n"
        for part, joints in (("base", base), ("platform", platform))
        for n, joint in enumerate(joints)
        for axis, value in zip("xyz", joint, strict=True)
    )
    joints = "".join(
        f"[JOINT_{n}]\nHOME_OFFSET = {length * scale:.9f}\nHOME = {length * scale:.9f}\n"
        f"MIN_LIMIT = {(length - 150.0) * scale:.9f}\nMAX_LIMIT = {(length + 150.0) * scale:.9f}\n"
        for n, length in enumerate(lengths)
    )
    traj = f"[TRAJ]\nHOME = 0 0 {height * scale:.9g} 0 0 0\n" + (f"LINEAR_UNITS = {units}\n" if linear_units else "")
    return hal, traj + "ANGULAR_UNITS = degree\n[KINS]\nKINEMATICS = genhexkins\n" + joints


def _files(tmp_path, hal: str, ini: str, stem: str = "hexapod"):
    (tmp_path / f"{stem}.hal").write_text(hal)
    (tmp_path / f"{stem}.ini").write_text(ini)
    return tmp_path / f"{stem}.hal", tmp_path / f"{stem}.ini"


def _import(hal, ini, *options: str) -> list[str]:
    return ["import", "linuxcnc", str(hal), "--ini", str(ini), "--probe", "0,0,50", *options]


def test_a_pin_set_twice_is_refused_naming_both_lines_and_the_same_value_twice_is_a_warning(tmp_path, capsys):
    hal, ini = hanging()
    lines = hal.splitlines()
    first = next(k for k, line in enumerate(lines, start=1) if line.startswith("setp genhexkins.platform.2.y"))
    value = lines[first - 1].split()[2]
    changed = "\n".join([*lines, "# a later edit", f"setp genhexkins.platform.2.y {float(value) + 3.0:.9f}"]) + "\n"
    paths = _files(tmp_path, changed, ini)
    code = main(_import(*paths, "--out", str(tmp_path / "m.toml")))
    err = capsys.readouterr().err
    assert code == EXIT_USER_ERROR and not (tmp_path / "m.toml").exists()
    assert "genhexkins.platform.2.y" in err and f"line {first}" in err and f"hexapod.hal:{len(lines) + 2}" in err
    with pytest.raises(HexcalError, match=f"line {first}"):
        import_hal(*paths)
    # the same value twice changes nothing: imported, with a warning naming both lines
    again = "\n".join([*lines, f"setp genhexkins.platform.2.y {value}"]) + "\n"
    paths = _files(tmp_path, again, ini, "twice")
    assert main(_import(*paths, "--out", str(tmp_path / "twice.toml"))) == EXIT_OK
    err = capsys.readouterr().err
    assert "warning" in err and "genhexkins.platform.2.y" in err and f"line {first}" in err
    assert f"twice.hal:{len(lines) + 1}" in err


def test_an_ini_without_linear_units_needs_units_and_units_that_disagree_are_refused(tmp_path, capsys):
    paths = _files(tmp_path, *hanging(linear_units=False))
    code = main(_import(*paths, "--out", str(tmp_path / "m.toml")))
    err = capsys.readouterr().err
    assert code == EXIT_USER_ERROR and "LINEAR_UNITS" in err and "--units" in err and "hexapod.ini" in err
    assert not (tmp_path / "m.toml").exists()
    assert main(_import(*paths, "--units", "mm", "--out", str(tmp_path / "m.toml"))) == EXIT_OK
    assert Geometry.load(tmp_path / "m.toml").leg_offsets.mean() > 500.0  # mm, as said
    capsys.readouterr()
    paths = _files(tmp_path, *hanging(), "stated")  # LINEAR_UNITS = mm, and --units inch: which one?
    code = main(_import(*paths, "--units", "inch", "--out", str(tmp_path / "x.toml")))
    err = capsys.readouterr().err
    assert code == EXIT_USER_ERROR and "LINEAR_UNITS = mm" in err and "--units inch" in err


def test_an_inch_ini_over_a_mm_hal_is_refused_naming_both_files_and_the_units(tmp_path, capsys):
    hal, ini = hanging()  # everything in mm but the INI says inch: a 30 m machine
    paths = _files(tmp_path, hal, ini.replace("LINEAR_UNITS = mm", "LINEAR_UNITS = inch"))
    code = main(_import(*paths, "--out", str(tmp_path / "m.toml")))
    err = capsys.readouterr().err
    assert code == EXIT_USER_ERROR and not (tmp_path / "m.toml").exists()
    assert "hexapod.hal" in err and "hexapod.ini" in err and "inch" in err and "mm" in err and " m" in err
    assert "12.7 m" in err  # the base circle it would have written: 500 mm read as inch
    # the same configuration in inch throughout imports, the machine the mm one is
    inch = import_hal(*_files(tmp_path, *hanging("inch"), "inch"))
    metric = import_hal(*_files(tmp_path, *hanging("mm"), "metric"))
    np.testing.assert_allclose(inch.parameters(), metric.parameters(), rtol=0, atol=1e-6)


def test_an_inch_configuration_is_exported_in_inch_without_units(tmp_path, capsys):
    """The machine file remembers the configuration's units, through a calibration, and the export uses them."""
    hal, ini = hanging("inch")
    paths = _files(tmp_path, hal, ini)
    machine_file = tmp_path / "m.toml"
    assert main(_import(*paths, "--out", str(machine_file))) == EXIT_OK
    machine = Geometry.load(machine_file)
    calibrated = Geometry.from_parameters(machine.parameters(["q_off1"]) + 0.2, machine, ["q_off1"])
    calibrated_file = tmp_path / "calibrated.toml"
    calibrated.save(calibrated_file)
    capsys.readouterr()
    assert main(["export", "linuxcnc", str(calibrated_file), "--out", str(tmp_path / "out"), "--json"]) == EXIT_OK
    assert json.loads(capsys.readouterr().out)["units"] == "inch"
    exported_ini = (tmp_path / "out" / "genhexkins-joints.ini").read_text()
    assert "LINEAR_UNITS = inch" in exported_ini
    exported = (tmp_path / "out" / "genhexkins.hal").read_text()
    for pin, value in re.findall(r"^setp (genhexkins\.base\.\d\.[xyz]) (\S+)$", hal, re.M):
        assert float(re.search(rf"^setp {re.escape(pin)} (\S+)$", exported, re.M).group(1)) == pytest.approx(
            float(value), abs=1e-9
        )  # the configuration's own inch numbers
    offset = float(re.search(r"^\[JOINT_0\]\nHOME_OFFSET = (\S+)", exported_ini, re.M).group(1))
    assert offset * INCH == pytest.approx(calibrated.leg_offsets[0], abs=1e-9)
    # --units still chooses, and says it differs from the configuration's
    assert main(["export", "linuxcnc", str(calibrated_file), "--out", str(tmp_path / "mm"), "--units", "mm"]) == 0
    assert (
        "inch" in capsys.readouterr().err
        and "LINEAR_UNITS = mm" in (tmp_path / "mm" / "genhexkins-joints.ini").read_text()
    )


def test_the_export_s_advice_for_a_tool_point_off_the_platform_z_axis_says_what_works(tmp_path, capsys):
    """genhexkins' tool-offset moves the controlled point along the platform's Z only: for a tool point off that
    axis the export says so, and --controlled-point probe writes the platform joints relative to the tool point
    (genhexkins then runs it: its X Y Z are the tool point's)."""
    paths = _files(tmp_path, *hanging())
    machine_file = tmp_path / "m.toml"
    probe = ["--probe", "12,-5,60", "--out", str(machine_file)]
    assert main(["import", "linuxcnc", str(paths[0]), "--ini", str(paths[1]), *probe]) == EXIT_OK
    capsys.readouterr()
    assert main(["export", "linuxcnc", str(machine_file), "--out", str(tmp_path / "out")]) == EXIT_OK
    assert "--controlled-point probe" in capsys.readouterr().out
    hal = _comments((tmp_path / "out" / "genhexkins.hal").read_text())
    assert "use a tool offset" not in hal
    assert "tool-offset" in hal and "along the platform's Z only" in hal and "--controlled-point probe" in hal
    out = tmp_path / "probe"
    assert main(["export", "linuxcnc", str(machine_file), "--out", str(out), "--controlled-point", "probe"]) == 0
    moved = (out / "genhexkins.hal").read_text()
    base, platform = (
        np.array(
            [[float(v) for v in re.findall(rf"setp genhexkins\.{part}\.{n}\.[xyz] (\S+)", moved)] for n in range(6)]
        )
        for part in ("base", "platform")
    )
    machine = Geometry.load(machine_file)
    # genhexkins on the exported numbers, commanded with the tool point's X Y Z (and the frame's A B C), gives
    # hexcal's legs
    poses = sample_poses(machine, 20, rng=2)
    commanded = np.column_stack([point_positions(poses, machine.probe_ball), linuxcnc_pose(machine, poses)[:, 3:]])
    struts = genhexkins_inverse(base, platform, commanded)
    np.testing.assert_allclose(struts - machine.leg_offsets, inverse_kinematics(machine, poses), rtol=0, atol=1e-9)
    ini = (out / "genhexkins-joints.ini").read_text()
    traj_home = np.array([float(v) for v in re.search(r"^HOME = (.*)$", ini, re.M).group(1).split()])
    home = machine.home_pose[None]
    expected = np.r_[point_positions(home, machine.probe_ball)[0], linuxcnc_pose(machine, home)[0, 3:]]
    np.testing.assert_allclose(traj_home, expected, rtol=0, atol=1e-9)
    assert "Z only" not in _comments(moved) and "is the controlled point" in _comments(moved)
    # a tool point on the platform's Z axis: a tool offset along Z is the advice
    on_axis = ["--probe", "0,0,60", "--out", str(tmp_path / "z.toml")]
    assert main(["import", "linuxcnc", str(paths[0]), "--ini", str(paths[1]), *on_axis]) == EXIT_OK
    assert main(["export", "linuxcnc", str(tmp_path / "z.toml"), "--out", str(tmp_path / "z")]) == EXIT_OK
    text = _comments((tmp_path / "z" / "genhexkins.hal").read_text())
    assert "Z only" not in text and "a tool offset of -60 mm along the platform's Z" in text


def _comments(hal: str) -> str:
    """A HAL file's comment lines as one line of text (however they are wrapped)."""
    return " ".join(line.removeprefix("#").strip() for line in hal.splitlines() if line.startswith("#"))


def test_machine_show_prints_the_assembly_mode_and_the_shared_joints_in_text(tmp_path, capsys):
    paths = _files(tmp_path, *hanging(base_degrees=(-10, -10, 110, 130, 230, 250)))  # legs 1 and 2: one base joint
    machine_file = tmp_path / "m.toml"
    assert main(_import(*paths, "--out", str(machine_file))) == EXIT_OK
    capsys.readouterr()
    assert main(["machine", "show", str(machine_file)]) == EXIT_OK
    text = capsys.readouterr().out
    assert re.search(r"assembly\s+hanging", text)
    assert re.search(r"shared joints\s+base: legs 1-2; platform: none", text)
    assert re.search(r"controller units\s+mm", text)
    assert main(["machine", "show", "pmc-design"]) == EXIT_OK
    text = capsys.readouterr().out
    assert re.search(r"shared joints\s+none", text) and re.search(r"assembly\s+hanging", text)
    assert "controller units" not in text
