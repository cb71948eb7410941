"""LinuxCNC configurations as users have them: the stock hexapod simulator (standing, base joints shared in pairs).

The configuration below is written from LinuxCNC's documentation of genhexkins and of its
INI files, with the numbers of LinuxCNC's ``configs/sim/axis/vismach/hexapod-sim``
(``kinematics.hal`` and ``hexapod.ini``): base joints in pairs, the platform standing 20 inch
above the base at ``[TRAJ] HOME``, lengths in inch, joint limits of ±1000 inch.
"""

from __future__ import annotations

import io
import json
import re

import numpy as np
import pytest

from calib import Geometry, inverse_kinematics
from calib.cli import EXIT_OK, main
from calib.errors import HexcalError
from calib.machine.geometry import shared_joints
from calib.machine.linuxcnc import export_hal, genhexkins_inverse, import_hal, linuxcnc_pose, user_point
from calib.machine.machine_file import MachineFileError
from calib.machine.screws import ScrewCompensation
from calib.machine.workspace import sample_poses

INCH = 25.4
BASE = [[-22.95, 13.25, 0.0], [22.95, 13.25, 0.0], [22.95, 13.25, 0.0], [0.0, -26.5, 0.0], [0.0, -26.5, 0.0]]
BASE.append([-22.95, 13.25, 0.0])
PLATFORM = [[-1.0, 11.5, 0.0], [1.0, 11.5, 0.0], [10.459, -4.884, 0.0], [9.459, -6.616, 0.0]]
PLATFORM += [[-9.459, -6.616, 0.0], [-10.459, -4.884, 0.0]]
OVERHEAD = """
name = "overhead"
description = "a granite plate above the standing platform, touched by the probe pointing up"
[[reference]]
name = "ceiling"
normal = [0, 0, -1]
[[mounting]]
name = "probe"
axis = [0, 0, -1]
[[touch]]
reference = "ceiling"
mounting = "probe"
levels = [0, 50, -50]
per_level = 40
"""


def stock_config(units: str = "inch") -> tuple[str, str]:
    """The simulator's kinematics.hal and hexapod.ini (their settings for the kinematics), in ``units``."""
    scale = 1.0 if units == "inch" else INCH
    lines = ["# Base joints positions in base (world) coordinates"]
    for part, joints in (("base", BASE), ("platform", PLATFORM)):
        for n, joint in enumerate(joints):
            lines += [
                f"setp genhexkins.{part}.{n}.{axis} {value * scale:.6f}"
                for axis, value in zip("xyz", joint, strict=True)
            ]
    lines += ["net tool-offset genhexkins.tool-offset motion.tooloffset.z", "# setp genhexkins.max-error 100.0"]
    joints = "".join(
        f"[JOINT_{n}]\nTYPE = LINEAR\nMIN_LIMIT = {-1000.0 * scale}\nMAX_LIMIT = {1000.0 * scale}\n"
        f"HOME_OFFSET= {29.7466 * scale:.6f}\nHOME = {29.7466 * scale:.6f}\nHOME_SEQUENCE = 0\n"
        for n in range(6)
    )
    ini = (
        "[EMC]\nMACHINE = hexapod (switchkins)\n[TRAJ]\n# Note: the HOME Z coordinate should not be zero for this "
        f"config\nHOME = 0 0 {20 * scale:g} 0 0 0\nCOORDINATES = X Y Z A B C\nLINEAR_UNITS = {units}\n"
        f"ANGULAR_UNITS = degree\n[KINS]\nKINEMATICS = genhexkins\nJOINTS = 6\n{joints}"
    )
    return "\n".join(lines) + "\n", ini


def config_text(base, platform, height: float, offset_hal: str = "") -> tuple[str, str]:
    """A genhexkins HAL and INI in mm, as a user writes them from the documentation: joints in world and platform
    coordinates, each HOME_OFFSET the strut length at the home switch (the platform level at ``height`` mm),
    limits 150 mm about it, [TRAJ] HOME that pose."""
    lengths = np.linalg.norm(np.array([0.0, 0.0, height]) + np.array(platform) - np.array(base), axis=1)
    lines = [
        f"setp genhexkins.{part}.{n}.{axis} {value:.6f}"
        for part, joints in (("base", base), ("platform", platform))
        for n, joint in enumerate(joints)
        for axis, value in zip("xyz", joint, strict=True)
    ]
    joints = "".join(
        f"[JOINT_{n}]\nTYPE = LINEAR\nHOME_OFFSET = {length:.9f}\nHOME = {length:.9f}\n"
        f"MIN_LIMIT = {length - 150.0:.9f}\nMAX_LIMIT = {length + 150.0:.9f}\n"
        for n, length in enumerate(lengths)
    )
    ini = f"[TRAJ]\nHOME = 0 0 {height:g} 0 0 0\nLINEAR_UNITS = mm\nANGULAR_UNITS = degree\n"
    return "\n".join(lines) + "\n" + offset_hal, ini + f"[KINS]\nKINEMATICS = genhexkins\n{joints}"


def _ring(radius: float, degrees) -> list[np.ndarray]:
    return [radius * np.array([np.cos(np.radians(a)), np.sin(np.radians(a)), 0.0]) for a in degrees]


def hanging_config(offset_hal: str = "") -> tuple[str, str]:
    """A 6-6 machine hanging 700 mm below its base, every joint its own."""
    return config_text(
        _ring(500.0, (-10, 10, 110, 130, 230, 250)), _ring(200.0, (-50, 50, 70, 170, 190, 290)), -700.0, offset_hal
    )


def three_three_config() -> tuple[str, str]:
    """A standing 3-3 machine: legs 1-2, 3-4 and 5-6 share a base joint, legs 2-3, 4-5 and 6-1 a platform
    joint (P1 shares P6's joint, so {P} is defined by other joints than P2 and P6), the platform 600 mm up."""
    base_points, platform_points = _ring(450.0, (0, 120, 240)), _ring(200.0, (60, 180, 300))
    base = [base_points[i // 2] for i in range(6)]
    platform = [platform_points[((i + 1) // 2) % 3 - 1] for i in range(6)]
    return config_text(base, platform, 600.0)


CONFIGURATIONS = {
    "standing 3-3, mm": (three_three_config, "mm", "standing"),
    "simulator, inch": (lambda: stock_config("inch"), "inch", "standing"),
    "simulator, mm": (lambda: stock_config("mm"), "mm", "standing"),
    "hanging 6-6, mm": (hanging_config, "mm", "hanging"),
    "hanging 6-6 with a spindle offset": (
        lambda: hanging_config("setp genhexkins.spindle-offset 120.0\n"),
        "mm",
        "hanging",
    ),
}


def _write(tmp_path, hal: str, ini: str, stem: str = "hexapod"):
    (tmp_path / f"{stem}.hal").write_text(hal)
    (tmp_path / f"{stem}.ini").write_text(ini)
    return tmp_path / f"{stem}.hal", tmp_path / f"{stem}.ini"


def _joints(hal: str, part: str) -> np.ndarray:
    return np.array(
        [[float(v) for v in re.findall(rf"setp genhexkins\.{part}\.{n}\.[xyz] (\S+)", hal)] for n in range(6)]
    )


@pytest.mark.parametrize("units", ["inch", "mm"])
def test_the_stock_hexapod_simulator_imports_standing_with_its_shared_joints(tmp_path, units):
    """As shipped: base joints in pairs, the platform standing, inch or (converted) mm."""
    hal, ini = _write(tmp_path, *stock_config(units))
    machine = import_hal(hal, ini, probe=(0.0, 0.0, 2.0 * (INCH if units == "inch" else 1.0)))
    assert machine.assembly == "standing"
    # the platform 20 inch above the base at the encoders' zero (the joints' HOME_OFFSET)
    home = machine.home_pose
    assert home[5] == pytest.approx(20 * INCH, abs=1e-2) and np.abs(home[:3]).max() < 1e-4
    assert home[5] > machine.base_joints_world[:, 2].max()
    assert shared_joints(machine) == {"base": [(1, 6), (2, 3), (4, 5)], "platform": []}
    assert machine.leg_offsets == pytest.approx(np.full(6, 29.7466 * INCH))
    assert machine.stroke[1] == pytest.approx(0.5 * 29.7466 * INCH)  # ±1000 inch limits clamped, with a note
    assert any("clamped" in note for note in machine.notes) and any("standing" in note for note in machine.notes)
    assert Geometry.from_toml(machine.to_toml()) == machine  # the machine file keeps the assembly mode


@pytest.mark.parametrize("case", list(CONFIGURATIONS))
def test_export_and_import_again_is_the_identity_and_genhexkins_agrees(tmp_path, case):
    make, units, assembly = CONFIGURATIONS[case]
    given, given_ini = make()
    first = import_hal(*_write(tmp_path, given, given_ini), probe=(0.0, 0.0, 50.0))
    assert first.assembly == assembly
    hal, ini = export_hal(first, units=units)
    assert re.search(r"^HOME = ", ini, re.MULTILINE) and f"LINEAR_UNITS = {units}" in ini
    second = import_hal(*_write(tmp_path, hal, ini, "again"), probe=tuple(user_point(first, first.probe_ball)))
    np.testing.assert_allclose(second.parameters(), first.parameters(), rtol=0, atol=1e-9)
    np.testing.assert_allclose(second.stroke, first.stroke, rtol=0, atol=1e-9)
    np.testing.assert_allclose(second.home_pose, first.home_pose, rtol=0, atol=1e-9)
    assert second.assembly == assembly and dict(second.controller) == pytest.approx(dict(first.controller))
    # at home every joint is at its HOME and the world at [TRAJ] HOME: genhexkins' inverse of the one is the other
    scale = INCH if units == "inch" else 1.0
    z_offset = sum(value for _, value in first.controller) / scale
    traj_home = np.array([float(v) for v in re.search(r"^HOME = (.*)$", ini, re.MULTILINE).group(1).split()])
    joint_home = np.array([float(v) for v in re.findall(r"^\[JOINT_\d\]\nHOME_OFFSET = \S+\nHOME = (\S+)", ini, re.M)])
    assert joint_home.shape == (6,)
    np.testing.assert_allclose(
        genhexkins_inverse(_joints(hal, "base"), _joints(hal, "platform"), traj_home, z_offset),
        joint_home,
        rtol=0,
        atol=1e-9,
    )
    # the user's frames kept: the configuration's own numbers again, and the controlled point (its platform
    # frame's origin) where the configuration's [TRAJ] HOME put it (to the rounding of its HOME_OFFSETs)
    for part in ("base", "platform"):
        np.testing.assert_allclose(_joints(hal, part), _joints(given, part), rtol=0, atol=1e-9)
    given_home = np.array([float(v) for v in re.search(r"^HOME = (.*)$", given_ini, re.MULTILINE).group(1).split()])
    np.testing.assert_allclose(traj_home[:3], given_home[:3], rtol=0, atol=0.03 / scale)
    np.testing.assert_allclose(traj_home[3:], given_home[3:], rtol=0, atol=0.01)
    # genhexkins' inverse kinematics on the exported numbers, poses in the user's frame, gives hexcal's legs
    poses = sample_poses(first, 100, rng=3)
    struts = genhexkins_inverse(
        _joints(hal, "base"), _joints(hal, "platform"), linuxcnc_pose(first, poses, units), z_offset
    )
    np.testing.assert_allclose(struts * scale - first.leg_offsets, inverse_kinematics(first, poses), rtol=0, atol=1e-9)


def test_legs_sharing_both_joints_and_a_level_reference_pose_are_refused(tmp_path):
    hal, ini = stock_config("mm")
    # legs 2 and 3 share their base joint already: ending on one platform joint too, they are one leg twice
    doubled = re.sub(r"platform\.2\.x \S+", "platform.2.x 25.400000", hal)
    doubled = re.sub(r"platform\.2\.y \S+", "platform.2.y 292.100000", doubled)
    with pytest.raises(MachineFileError, match="legs 2 and 3: join the same base joint and the same platform joint"):
        import_hal(*_write(tmp_path, doubled, ini))
    level = re.sub(r"^HOME = .*$", "HOME = 0 0 0 0 0 0", ini, flags=re.MULTILINE)
    with pytest.raises(MachineFileError, match="level there"):
        import_hal(*_write(tmp_path, hal, level))


@pytest.mark.slow
@pytest.mark.parametrize("case", ["simulator, inch", "standing 3-3, mm"])
def test_a_standing_machine_with_a_plate_above_is_observed_and_commissioned(tmp_path, capsys, case):
    """observe --setup gives the full rank; a twin commissioning converges with its statement honest."""
    hal, ini = _write(tmp_path, *CONFIGURATIONS[case][0]())
    machine = tmp_path / "stock.toml"
    assert main(["import", "linuxcnc", str(hal), "--ini", str(ini), "--probe", "0,0,60", "--out", str(machine)]) == 0
    setup = tmp_path / "overhead.toml"
    setup.write_text(OVERHEAD)
    capsys.readouterr()
    # the plate of --constraint lies under a hanging platform: for a standing one the refusal says what to use
    assert main(["observe", "--machine", str(machine)]) == 1
    assert "is standing" in capsys.readouterr().err
    assert main(["observe", "--setup", str(setup), "--machine", str(machine), "--json"]) == EXIT_OK
    observed = json.loads(capsys.readouterr().out)
    # 36 kinematic parameters and the probe ball, less the structural gauge (4), three held values and the six legs'
    # lost motions (approached both ways)
    assert observed["rank"] == observed["unknowns"] == 36 + 3 - 4 + 3 + 6
    run = tmp_path / "run"
    argv = ["commission", "--setup", str(setup), "--machine", str(machine), "--twin", "--seed", "1"]
    argv += ["--tolerance-um", "1000"]  # the statement against the truth, whatever the machine supports
    main([*argv, "--out", str(run), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert summary["converged"] and summary["configurations_accepted"] >= 0.9 * summary["configurations_planned"]
    predicted, true = summary["accuracy"]["predicted"]["max_um"], summary["accuracy"]["true"]["max_um"]
    assert 0.0 < true <= 1.5 * predicted


def test_the_user_s_platform_frame_is_kept_in_the_machine_file_and_checked(tmp_path):
    machine = import_hal(*_write(tmp_path, *stock_config("mm")))
    text = machine.to_toml()
    assert "user_frame_origin" in text and Geometry.from_toml(text).user_frame.tolist() == machine.user_frame.tolist()
    skewed = re.sub(r"user_frame_axes = \[\n\s*\[1\.0,", "user_frame_axes = [\n    [1.5,", text)
    assert skewed != text
    with pytest.raises(MachineFileError, match="orthonormal"):
        Geometry.from_toml(skewed)
    with pytest.raises(MachineFileError, match="go together"):
        Geometry.from_toml(re.sub(r"user_frame_origin = .*\n", "", text))


def test_what_genhexkins_holds_beyond_the_joints_is_read_past_or_refused_by_name(tmp_path):
    """Forward-kinematics controls and joint axes without a screw lead change nothing; offsets and the lead do."""
    hal, ini = stock_config("mm")
    axes = "".join(f"setp genhexkins.base-n.{n}.z 1.0\nsetp genhexkins.platform-n.{n}.z 1.0\n" for n in range(6))
    harmless = hal + "setp genhexkins.max-error 100.0\nsetp genhexkins.limit-iterations 120\n" + axes
    assert import_hal(*_write(tmp_path, harmless, ini), name="x") == import_hal(
        *_write(tmp_path, hal, ini, "plain"), name="x"
    )
    with pytest.raises(MachineFileError, match=re.escape("the joint axes it uses (12 genhexkins.base-n/platform-n")):
        import_hal(*_write(tmp_path, hal + "setp genhexkins.screw-lead 5.0\n" + axes, ini, "lead"))


@pytest.mark.parametrize("units", ["inch", "mm"])
def test_a_spindle_and_a_tool_offset_are_in_the_model_and_written_back(tmp_path, units):
    """genhexkins adds spindle-offset and tool-offset to the Z of every joint: the controlled point moves to the
    tool's tip; hexcal folds them into its joints and the export separates them again."""
    hal, ini = stock_config(units)
    offset_hal = hal + "setp genhexkins.spindle-offset 2.5\nsetp genhexkins.tool-offset 1.25\n"
    machine = import_hal(*_write(tmp_path, offset_hal, ini), probe=(0.0, 0.0, 0.0))
    scale = INCH if units == "inch" else 1.0
    assert dict(machine.controller) == pytest.approx({"spindle-offset": 2.5 * scale, "tool-offset": 1.25 * scale})
    assert Geometry.from_toml(machine.to_toml()) == machine
    exported, exported_ini = export_hal(machine, units=units)
    for part in ("base", "platform"):
        np.testing.assert_allclose(_joints(exported, part), _joints(offset_hal, part), rtol=0, atol=1e-9)
    assert "setp genhexkins.spindle-offset" in exported and "setp genhexkins.tool-offset" in exported
    again = import_hal(*_write(tmp_path, exported, exported_ini, "again"), probe=(0.0, 0.0, 0.0))
    np.testing.assert_allclose(again.parameters(), machine.parameters(), rtol=0, atol=1e-9)
    # genhexkins' inverse with the offsets, in the user's frame, gives hexcal's legs
    poses = sample_poses(machine, 50, rng=5)
    struts = genhexkins_inverse(
        _joints(exported, "base"), _joints(exported, "platform"), linuxcnc_pose(machine, poses, units), 3.75
    )
    np.testing.assert_allclose(struts * scale - machine.leg_offsets, inverse_kinematics(machine, poses), atol=1e-9)
    # the controlled point is the tool's tip, 3.75 (machine units) below the platform frame's origin along its Z,
    # and the world's origin moved down with it: level, LinuxCNC reads the same home; the joints sit 3.75 higher
    plain = import_hal(*_write(tmp_path, hal, ini, "plain"), probe=(0.0, 0.0, 0.0))
    np.testing.assert_allclose(  # (the simulator's home is tilted by 1e-5 rad: its rounded HOME_OFFSET)
        linuxcnc_pose(machine, machine.home_pose, units), linuxcnc_pose(plain, plain.home_pose, units), atol=1e-4
    )
    np.testing.assert_allclose(machine.home_pose[5] - plain.home_pose[5], 3.75 * scale, atol=1e-9)


def test_a_3_3_machine_takes_other_frame_joints_and_names_its_parameters_for_them(tmp_path):
    machine = import_hal(*_write(tmp_path, *three_three_config()), probe=(0.0, 0.0, 60.0))
    assert shared_joints(machine) == {"base": [(1, 2), (3, 4), (5, 6)], "platform": [(1, 6), (2, 3), (4, 5)]}
    assert machine.frame_joints != (1, 5) and any("defined by P1" in note for note in machine.notes)
    toward, plane = machine.frame_joints
    names = machine.parameter_names
    assert len(names) == 39 and f"P{toward + 1}y" not in names and f"P{plane + 1}z" not in names
    assert "P6z" in names  # P6 shares P1's joint: no longer a frame joint, its coordinates all parameters
    again = Geometry.from_toml(machine.to_toml())
    assert again == machine and again.frame_joints == machine.frame_joints
    with pytest.raises(HexcalError, match=f"P{toward + 1}y: a zero of machine"):
        Geometry.from_parameters([1.0], machine, [f"P{toward + 1}y"])


@pytest.mark.slow
def test_shared_joints_tied_are_one_point_with_fewer_parameters_and_observe_says_what_that_changes(tmp_path, capsys):
    """The option to tie: followers sit on their leaders, their columns add to the leaders' (checked against
    finite differences of the forward kinematics), and observe --setup sets the two side by side."""
    from calib.estimation.equations import pose_parameter_jacobian
    from calib.machine.kinematics import forward_kinematics

    machine = import_hal(*_write(tmp_path, *three_three_config()), probe=(0.0, 0.0, 60.0))
    tied = machine.with_shared_joints_tied()
    assert len(tied.parameter_names) < len(machine.parameter_names) == 39
    assert Geometry.from_toml(tied.to_toml()) == tied and 'shared_joints = "tied"' in tied.to_toml()
    pose = tied.home_pose + np.array([0.03, -0.02, 0.01, 10.0, -5.0, 3.0])
    dq = inverse_kinematics(tied, pose)
    exact = pose_parameter_jacobian(tied, pose[None])[0]
    rho, step = tied.parameters(), 1e-4
    numeric = np.empty_like(exact)
    for j in range(rho.size):
        moved = [rho + step * np.eye(rho.size)[j], rho - step * np.eye(rho.size)[j]]
        poses = [forward_kinematics(Geometry.from_parameters(r, tied), dq[None], pose[None]).poses[0] for r in moved]
        numeric[:, j] = (poses[0] - poses[1]) / (2.0 * step)
    np.testing.assert_allclose(exact, numeric, rtol=0, atol=1e-7)
    follower, leader = next((f, a) for f, a in tied.tied_platform.items() if f"P{a + 1}x" in tied.parameter_names)
    moved = Geometry.from_parameters([1.0], tied, [f"P{leader + 1}x"])
    assert moved.platform_joints[follower, 0] == moved.platform_joints[leader, 0] == 1.0
    # the CLI: a tied machine file, a refusal where nothing is shared, and observe's comparison
    machine_file, tied_file = tmp_path / "m.toml", tmp_path / "tied.toml"
    machine.save(machine_file)
    assert main(["machine", "tie", str(machine_file), "--out", str(tied_file)]) == EXIT_OK
    assert Geometry.load(tied_file) == tied
    assert main(["machine", "tie", "pmc-design", "--out", str(tmp_path / "none.toml")]) == 1
    assert "nothing to tie" in capsys.readouterr().err
    setup = tmp_path / "overhead.toml"
    setup.write_text(OVERHEAD)
    assert main(["observe", "--setup", str(setup), "--machine", str(machine_file), "--json"]) == EXIT_OK
    observed = json.loads(capsys.readouterr().out)
    comparison = observed["shared_joints_tied"]
    assert comparison["rank"] == comparison["unknowns"] < observed["unknowns"]
    assert comparison["predicted"]["max_um"] < observed["predicted"]["max_um"]
    # a twin commissioning of the tied machine (its truth tied too: one joint per pair) within its statement
    run = tmp_path / "run"
    argv = ["commission", "--setup", str(setup), "--machine", str(tied_file), "--twin", "--seed", "1"]
    main([*argv, "--tolerance-um", "1000", "--out", str(run), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert summary["converged"] and 0.0 < summary["accuracy"]["true"]["max_um"] <= (
        1.5 * summary["accuracy"]["predicted"]["max_um"]
    )


def test_an_export_of_a_changed_machine_says_that_traj_home_moved(tmp_path, capsys):
    """A calibration changes the joints: the pose with every joint at HOME is another, and the export says by
    how much it moved from the configuration's [TRAJ] HOME."""
    machine = import_hal(*_write(tmp_path, *hanging_config()), probe=(0.0, 0.0, 50.0))
    _, unchanged = export_hal(machine)  # its HOME_OFFSETs are the strut lengths at its [TRAJ] HOME
    assert "NOTE" not in unchanged
    calibrated = Geometry.from_parameters(machine.parameters(["q_off1"]) + 0.2, machine, ["q_off1"])
    path = tmp_path / "calibrated.toml"
    calibrated.save(path)
    assert main(["export", "linuxcnc", str(path), "--out", str(tmp_path / "out")]) == EXIT_OK
    assert "[TRAJ] HOME moved from the configuration's" in capsys.readouterr().out
    assert "# NOTE: [TRAJ] HOME moved" in (tmp_path / "out" / "genhexkins-joints.ini").read_text()


def test_the_calibrated_play_reaches_each_joint_s_backlash_and_reads_back(tmp_path, design):
    """A calibration that compensates the play writes each leg's lost motion in ``[controller] backlash1…6``: the
    machine file reads it back, and the export gives every ``[JOINT_n]`` its ``BACKLASH`` in the configuration's
    units (LinuxCNC's INI, read as an INI file is), with the homing it assumes; half a compensation is refused."""
    import configparser

    play = np.array([5.1, 6.3, 5.0, 4.9, 7.1, 5.0]) * 1e-3
    machine = design.with_play_compensation(play)
    path = tmp_path / "calibrated.toml"
    machine.save(path)
    np.testing.assert_array_equal(Geometry.load(path).play_compensation, play)
    assert Geometry.load(path) == machine and design.play_compensation is None
    for units, scale in (("mm", 1.0), ("inch", INCH)):
        _, ini = export_hal(machine, units=units)
        parser = configparser.ConfigParser(inline_comment_prefixes=("#",))
        parser.read_string(ini)
        backlash = [float(parser[f"JOINT_{n}"]["BACKLASH"]) for n in range(6)]
        np.testing.assert_allclose(backlash, play / scale, rtol=1e-12)
        assert "HOME_LATCH_VEL > 0" in ini and "COMP_FILE ignores BACKLASH" in ini
    assert "BACKLASH" not in export_hal(design)[1]
    text = path.read_text(encoding="utf-8")
    path.write_text(re.sub(r'"backlash6" = .*\n', "", text), encoding="utf-8")
    with pytest.raises(HexcalError, match="backlash6 missing"):
        Geometry.load(path)


def _linuxcnc_motor(table: str, home_offset: float, joints: np.ndarray) -> np.ndarray:
    """Motor travel (k,) from the home switch for joint targets (k,) through a ``COMP_FILE_TYPE = 1`` table by
    LinuxCNC's rules: usrmotintf.cc reads nominal, forward trim, reverse trim; control.c's compute_screw_comp
    adds the trim, interpolated linearly (held beyond the ends), forward while the joint moves positive, reverse
    while negative, the last while still; homing.c sets the joint to ``home_offset`` at the switch's first trip
    (its coarse position, so that the table applies where the joint is), backs off and latches moving positive:
    the datum is the switch with the forward trim at ``home_offset``."""
    nominal, forward_trim, reverse_trim = np.loadtxt(io.StringIO(table), ndmin=2).T

    def trim(joint: float, forward: bool) -> float:
        return float(np.interp(joint, nominal, forward_trim if forward else reverse_trim))

    latched = home_offset + trim(home_offset, True)  # the motor at the latch, less the motor offset
    motor, last, forward = np.empty(len(joints)), home_offset, True
    for k, joint in enumerate(joints):
        if joint != last:
            forward = joint > last
        motor[k], last = joint + trim(joint, forward) - latched, joint
    return motor


def test_estimated_leads_reach_each_joint_s_compensation_table_and_command_as_the_statement_takes(
    tmp_path, design, capsys
):
    """A calibration that estimated each leg's lead and periodic screw error writes them in ``[controller]``
    (``lead1…6`` ppm, ``lead_sin1…6``, ``lead_cos1…6`` µm, ``lead_pitch`` mm): the machine file reads them back, and
    the export writes every joint a ``COMP_FILE`` (type 1, the play in its trims, no BACKLASH) in the
    configuration's units. Applied by LinuxCNC's rules to a contour's joint targets, homed as LinuxCNC homes, the
    tables command each motor where the virtual controller the statement is checked with does (the same tables,
    then the play) within nanometres (the virtual one takes the play before the screw: the play times the trim's
    slope, 3 nm here)."""
    import configparser

    from calib.machine.linuxcnc import compensation_files
    from testbed import HardwareOptions, KinematicTwin
    from testbed.lab.ballbar import PlayCompensated
    from testbed.lab.references import ScrewCompensated

    leads, play = np.array([40.0, -25.0, 12.5, 0.0, -60.0, 33.0]) * 1e-6, np.full(6, 5e-3)
    phase = np.linspace(0.0, 5.0, 6)  # each screw's periodic error: 1 µm at its own phase
    screws = ScrewCompensation(leads, 1e-3 * np.cos(phase), 1e-3 * np.sin(phase), 10.0)
    machine = design.with_play_compensation(play).with_screw_compensation(screws)
    path = tmp_path / "calibrated.toml"
    machine.save(path)
    loaded = Geometry.load(path).screw_compensation
    for field in ("scales", "sine", "cosine"):
        np.testing.assert_allclose(getattr(loaded, field), getattr(screws, field), rtol=1e-9, atol=1e-12)
    assert Geometry.load(path) == machine and design.screw_compensation is None and compensation_files(design) == {}
    # the tables' linear interpolation leaves a small part of the periodic error, and the INI snippet says how much
    left = screws.tabled(design.stroke).table_residual()
    assert 0.0 < left < 0.1 * 1e-3  # 256 entries over 300 mm: 8.4 per screw lead
    # a contour's leg extensions, reversing: what LinuxCNC's joints (strut lengths) are told
    poses = sample_poses(design, 40, rng=3, margin=10.0)
    extensions = inverse_kinematics(design, poses)
    twin = KinematicTwin(design, HardwareOptions.ideal(), rng=0)
    virtual = PlayCompensated(ScrewCompensated(twin, machine.screw_table), play)  # as the virtual truth commands
    commanded = []
    for target in extensions:
        virtual.move_legs(target[None])
        commanded.append(twin.read_encoders())  # the motor's extension from encoder zero
    commanded = np.array(commanded)
    for units, scale in (("mm", 1.0), ("inch", INCH)):
        tables = compensation_files(machine, units)
        _, ini = export_hal(machine, units=units)
        parser = configparser.ConfigParser(inline_comment_prefixes=("#",))
        parser.read_string(ini)
        assert "COMP_FILE ignores BACKLASH" in ini and "HOME_LATCH_VEL > 0" in ini
        assert f"leaves at most {left * 1e3:.3g} µm" in ini
        for n, offset in enumerate(machine.leg_offsets):
            joint = parser[f"JOINT_{n}"]
            assert "BACKLASH" not in joint and joint["COMP_FILE_TYPE"] == "1"
            table = tables[joint["COMP_FILE"]]
            assert 100 < len(table.splitlines()) <= 256  # the periodic error's entries, within LinuxCNC's size
            strut = (offset + extensions[:, n]) / scale
            linuxcnc = _linuxcnc_motor(table, offset / scale, strut) * scale
            # the virtual controller takes the play before the screw: play × the trim's slope (2πA/p), 3 nm here
            np.testing.assert_allclose(linuxcnc, commanded[:, n], rtol=0, atol=4e-6)
            assert np.ptp(linuxcnc - extensions[:, n]) > 1e-3  # the table moves the motor: over a µm here
    assert len(re.findall(r"(?m)^BACKLASH = ", export_hal(machine.with_screw_compensation(None))[1])) == 6
    assert main(["machine", "show", str(path)]) == EXIT_OK
    shown = capsys.readouterr().out
    assert "lead1 40 ppm, lead2 -25 ppm" in shown and "lead_sin1 1 µm" in shown and "lead_pitch 10 mm" in shown
    out = tmp_path / "export"
    assert main(["export", "linuxcnc", str(path), "--out", str(out)]) == EXIT_OK
    for name, text in compensation_files(machine).items():
        assert (out / name).read_text(encoding="utf-8") == text  # beside the INI snippet that names it
    assert main(["export", "linuxcnc", str(path), "--out", str(out)]) != EXIT_OK  # never overwritten unasked
    text = path.read_text(encoding="utf-8")
    path.write_text(re.sub(r'"lead3" = .*\n', "", text), encoding="utf-8")
    with pytest.raises(HexcalError, match="lead3 missing"):
        Geometry.load(path)
    path.write_text(re.sub(r'"lead_cos2" = .*\n', "", text), encoding="utf-8")
    with pytest.raises(HexcalError, match="lead_cos2 missing: the periodic error is compensated on every leg"):
        Geometry.load(path)


def test_a_fit_without_the_lead_model_hands_on_no_lead_compensation(design):
    """The calibrated machine's compensation is what its own fit estimated: a plate fit (no lead model) from a
    machine file that carried leads writes none, so the export writes no tables the statement never took."""
    from conftest import STORED_RUNS

    from calib.acquisition.measurements import read_measurements
    from calib.estimation.identification import identify

    carried = design.with_screw_compensation(ScrewCompensation(np.full(6, 30e-6), np.full(6, 1e-3), np.zeros(6)))
    data = read_measurements(STORED_RUNS / "e1cae5a-twin-c1-seed0" / "measurements.csv")
    fit = identify(carried, data)
    assert fit.converged and fit.geometry.screw_compensation is None
    assert "COMP_FILE = " not in export_hal(fit.geometry)[1]
