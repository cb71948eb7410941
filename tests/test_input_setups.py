"""Set-ups a machine cannot carry, options a set-up design cannot use, and user errors said as such (issue 24).

Written at the command line (``calib.cli.main``) where they can be, so that they hold whatever pipeline
runs behind it: an impossible set-up is refused before any design, measurement or fit; ``--planes`` and
``--per-plane`` with ``--setup`` are refused by name; a set-up fit that cannot see a face says
``rank-deficient`` and names what is missing; a bad number from an option or a file is a user error
(exit 1) naming it, never an internal error.
"""

from __future__ import annotations

import json
import re
import time

import numpy as np
import pytest

from calib import Geometry, inverse_kinematics
from calib.acquisition.measurements import MeasurementWriter, read_measurements
from calib.acquisition.setup_measurements import SetupData, save_setup_measurements
from calib.cli import EXIT_OK, EXIT_USER_ERROR, main
from calib.errors import HexcalError
from calib.estimation.identification import identify
from calib.estimation.reference_equations import touching_poses
from calib.machine.linuxcnc import import_hal
from calib.run.layout import IDENTIFICATION_FILE
from calib.run.record import identification_to_dict, load_identification
from calib.setup.budget import ErrorBudget
from calib.setup.references import SETUPS, ReferenceSetup

#: A face ⊥X touched by a side stylus, as plate+square has it; ``{ball}`` is the stylus ball in {P}.
FACE = """
name = "face"
description = "one face of a square touched by a side stylus"
[[reference]]
name = "face"
normal = [-1, 0, 0]
flatness = 0.002
side = 300
[[mounting]]
name = "stylus"
axis = [1, 0, 0]
ball = {ball}
[[touch]]
reference = "face"
mounting = "stylus"
levels = [0]
per_level = 12
"""
#: The plate touched by a stylus of its own (not the machine's probe).
PLATE_STYLUS = """
name = "plate-stylus"
[[reference]]
name = "plate"
normal = [0, 0, 1]
[[mounting]]
name = "stylus"
axis = [0, 0, 1]
ball = {ball}
[[touch]]
reference = "plate"
mounting = "stylus"
levels = [0, 50]
per_level = 12
"""
#: pmc-design's probe ball and plate+square's side stylus, in {P} (mm): the platform hangs, its tool side is −Z_P.
PROBE = [128.18, 53.49, -551.11]
STYLUS = [278.18, 53.49, -551.11]


def _setup_file(tmp_path, template: str, ball, name: str = "setup.toml"):
    path = tmp_path / name
    path.write_text(template.format(ball=json.dumps(ball)))
    return path


def _refused(capsys, argv: list[str]) -> str:
    """Run ``argv``; it must be refused as bad input (exit 1, no traceback, no internal error), fast."""
    started = time.perf_counter()
    code = main(argv)
    err = capsys.readouterr().err
    assert code == EXIT_USER_ERROR, err
    assert "internal error" not in err and "Traceback" not in err
    assert time.perf_counter() - started < 10.0  # refused before any design or fit
    return err


# ---------------------------------------------------------------------- impossible set-ups
@pytest.mark.parametrize("command", ["observe", "design"])
def test_a_stylus_ball_five_metres_off_the_platform_is_refused_before_the_design(tmp_path, capsys, command):
    setup = _setup_file(tmp_path, FACE, [5000.0, 53.49, -551.11])
    argv = [command, "--setup", str(setup)] + (["--out", str(tmp_path / "design")] if command == "design" else [])
    err = _refused(capsys, argv)
    assert "stylus" in err and "from the platform" in err and "at most" in err
    assert not (tmp_path / "design").exists()


@pytest.mark.parametrize(
    "template, ball, said",
    [
        # a side stylus 551 mm above a hanging platform: the tool side is below it, where the probe is
        (FACE, [278.18, 53.49, 551.11], "tool side"),
        # a stylus over the plate, above the platform: the platform would be inside the plate
        (PLATE_STYLUS, [128.18, 53.49, 551.11], "side of the platform"),
    ],
    ids=["face, ball above", "plate, ball above"],
)
def test_a_stylus_ball_on_the_wrong_side_of_a_hanging_platform_is_refused(tmp_path, capsys, template, ball, said):
    setup = _setup_file(tmp_path, template, ball)
    err = _refused(capsys, ["observe", "--setup", str(setup)])
    assert "stylus" in err and said in err
    # the same set-up with the ball where the machine's probe is, below the platform, is a set-up like any other
    below = ReferenceSetup.load(str(_setup_file(tmp_path, template, [ball[0], ball[1], -ball[2]], "below.toml")))
    below.check_on(Geometry.load("pmc-design"))


def test_impossible_set_ups_are_refused_by_the_set_up_command_the_fit_and_a_virtual_run(tmp_path, capsys):
    setup = _setup_file(tmp_path, FACE, [278.18, 53.49, 551.11])
    data = tmp_path / "m.csv"
    data.write_text("plane,config,dq1,dq2,dq3,dq4,dq5,dq6,ind1,reference,mounting\n0,0,0,0,0,0,0,0,5,face,stylus\n")
    err = _refused(capsys, ["setup", str(setup)])
    assert "tool side" in err
    argv = ["identify", "--setup", str(setup), "--machine", "pmc-design", "--data", str(data)]
    err = _refused(capsys, [*argv, "--out", str(tmp_path / "c.toml")])
    assert "tool side" in err and not (tmp_path / "c.toml").exists()
    err = _refused(capsys, ["commission", "--twin", "--setup", str(setup), "--out", str(tmp_path / "run")])
    assert "tool side" in err and not (tmp_path / "run").exists()  # nothing measured, no run folder


def _standing_machine(tmp_path) -> Geometry:
    """A standing 6-6 machine (its platform 600 mm above the base), probe ball 60 mm above the platform."""
    ring = lambda radius, degrees: [  # noqa: E731
        [radius * np.cos(np.radians(a)), radius * np.sin(np.radians(a)), 0.0] for a in degrees
    ]
    base, platform = ring(500.0, (-10, 10, 110, 130, 230, 250)), ring(200.0, (-50, 50, 70, 170, 190, 290))
    lengths = np.linalg.norm(np.array([0.0, 0.0, 600.0]) + np.array(platform) - np.array(base), axis=1)
    hal = "".join(
        f"setp genhexkins.{part}.{n}.{axis} {value:.6f}\n"
        for part, joints in (("base", base), ("platform", platform))
        for n, joint in enumerate(joints)
        for axis, value in zip("xyz", joint, strict=True)
    )
    joints = "".join(
        f"[JOINT_{n}]\nTYPE = LINEAR\nHOME_OFFSET = {q:.9f}\nHOME = {q:.9f}\nMIN_LIMIT = {q - 150:.9f}\n"
        f"MAX_LIMIT = {q + 150:.9f}\n"
        for n, q in enumerate(lengths)
    )
    ini = "[TRAJ]\nHOME = 0 0 600 0 0 0\nLINEAR_UNITS = mm\nANGULAR_UNITS = degree\n[KINS]\nKINEMATICS = genhexkins\n"
    (tmp_path / "standing.hal").write_text(hal)
    (tmp_path / "standing.ini").write_text(ini + joints)
    machine = import_hal(tmp_path / "standing.hal", tmp_path / "standing.ini", probe=(0.0, 0.0, 60.0))
    assert machine.assembly == "standing"
    return machine


def test_on_a_standing_platform_the_ball_belongs_between_the_platform_and_a_plate_above(tmp_path, capsys):
    """The side is the reference's, not a fixed sign: a plate above a standing platform is touched from below."""
    machine = _standing_machine(tmp_path)
    overhead = ReferenceSetup.from_toml(
        """
name = "overhead"
[[reference]]
name = "ceiling"
normal = [0, 0, -1]
[[mounting]]
name = "probe"
axis = [0, 0, -1]
[[mounting]]
name = "stylus"
axis = [1, 0, 0]
ball = [150, 0, 60]
[[reference]]
name = "face"
normal = [-1, 0, 0]
[[touch]]
reference = "ceiling"
mounting = "probe"
levels = [0, 50, -50]
[[touch]]
reference = "face"
mounting = "stylus"
"""
    )
    overhead.check_on(machine)  # the probe and the stylus 60 mm above, on the tool side
    with pytest.raises(HexcalError, match="side of the platform"):
        SETUPS["plate"].check_on(machine)  # the plate under a standing platform, its probe above: no touch
    path = machine.save(tmp_path / "standing.toml")
    err = _refused(capsys, ["observe", "--setup", "plate", "--machine", str(path)])  # the plate's run: C1's
    assert "not reachable" in err and "a plate above it" in err


# ---------------------------------------------------------------------- options a set-up design has no use for
@pytest.mark.parametrize(
    "command, options",
    [
        ("observe", ["--planes", "2"]),
        ("design", ["--per-plane", "7"]),
        ("design", ["--planes", "5", "--per-plane", "7"]),
        ("observe", ["--heights", "0,50"]),
    ],
)
def test_plate_design_options_with_a_setup_are_refused_by_name(tmp_path, capsys, command, options):
    argv = [command, "--setup", "plate+square", *options]
    argv += ["--out", str(tmp_path / "design")] if command == "design" else []
    err = _refused(capsys, argv)
    for option in options[::2]:
        assert option in err
    assert "levels" in err and "per_level" in err  # where a set-up says how many
    assert not (tmp_path / "design").exists()


# ---------------------------------------------------------------------- a face never touched
def test_a_set_up_fit_that_never_touched_a_face_is_rank_deficient_and_names_it(tmp_path, capsys):
    """plate+square's rows without one of square-y's: rank-deficient, the face and its stylus named."""
    machine, setup = Geometry.load("pmc-design"), SETUPS["plate+square"]
    touch, level, poses = [], [], []
    for t, lv, count in ((0, 0, 15), (0, 1, 15), (0, 2, 15), (1, 0, 20)):  # square-y (touch 2) never touched
        drawn = touching_poses(machine, setup, t, lv, count, rng=t * 3 + lv)
        touch += [t] * count
        level += [lv] * count
        poses.append(drawn)
    dq = inverse_kinematics(machine, np.vstack(poses))
    data = SetupData(np.array(touch), np.array(level), dq, np.zeros(len(dq)))
    path = save_setup_measurements(tmp_path / "measurements.csv", setup, data, travel=10.0)
    out = tmp_path / "calibrated.toml"
    argv = ["identify", "--setup", "plate+square", "--machine", "pmc-design", "--data", str(path), "--travel", "10"]
    started = time.perf_counter()
    code = main([*argv, "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert time.perf_counter() - started < 10.0
    assert code != EXIT_OK and not out.exists()
    report = json.loads(captured.out[: captured.out.rindex("}") + 1])
    assert report["status"] == "rank-deficient", report["message"]
    message = report["message"]
    assert "stylus-y on square-y" in message and "no rows" in message
    for unknown in ("stylus-y.x", "stylus-y.y", "stylus-y.z", "square-y@0"):
        assert unknown in message
    assert "rank-deficient" in captured.err and "internal error" not in captured.err


def test_a_set_up_file_without_rows_is_refused_and_a_cut_last_line_is_said(tmp_path, capsys):
    """The set-up's fit reads its file as the plate's does: no rows is an error naming it, a cut line a warning."""
    machine, setup = Geometry.load("pmc-design"), SETUPS["plate+square"]
    groups = ((0, 0), (0, 1), (1, 0))
    poses = np.vstack([touching_poses(machine, setup, t, lv, 12, rng=t * 3 + lv) for t, lv in groups])
    dq = inverse_kinematics(machine, poses)
    touch, level = (np.repeat([group[i] for group in groups], 12) for i in (0, 1))
    path = save_setup_measurements(
        tmp_path / "measurements.csv", setup, SetupData(touch, level, dq, np.zeros(len(dq))), travel=10.0
    )
    argv = ["identify", "--setup", "plate+square", "--machine", "pmc-design", "--travel", "10", "--json"]
    empty = tmp_path / "empty.csv"
    empty.write_text(path.read_text().splitlines()[0] + "\n")
    assert main([*argv, "--data", str(empty), "--out", str(tmp_path / "a.toml")]) == EXIT_USER_ERROR
    said = capsys.readouterr().err
    assert "no rows" in said and "internal error" not in said
    cut = tmp_path / "cut.csv"
    cut.write_text(path.read_text()[:-20])  # the last line cut short, as by a stopped run
    main([*argv, "--data", str(cut), "--out", str(tmp_path / "b.toml")])
    captured = capsys.readouterr()
    report = json.loads(captured.out[: captured.out.rindex("}") + 1])
    assert report["priors"] == 1  # the square's squareness, held to its certificate: χ² sums it, ν counts it
    assert report["dof"] == report["equations"] + report["priors"] - report["unknowns"]
    assert report["chi2_null"] is None or report["chi2_null"]["dof"] == report["dof"]  # the χ² test's ν is it
    assert any("cut short" in warning for warning in report["warnings"]), report["warnings"]
    assert "cut short" in captured.err and "internal error" not in captured.err


# ---------------------------------------------------------------------- user errors, not internal ones
@pytest.mark.parametrize(
    "options, name",
    [
        (["--lost-motion", "-5"], r"lost[-_]motion"),
        (["--flatness", "-1"], r"flatness"),
        (["--lead-ppm", "-40"], r"lead[-_]ppm"),
        (["--indicator-noise", "nan"], r"(indicator[-_])?noise"),
    ],
)
def test_bad_sensing_numbers_are_user_errors_naming_the_option(tmp_path, capsys, options, name):
    data = tmp_path / "m.csv"
    data.write_text("plane,config,dq1,dq2,dq3,dq4,dq5,dq6,ind1\n")
    argv = ["identify", "--machine", "pmc-design", "--data", str(data), "--out", str(tmp_path / "c.toml"), *options]
    assert re.search(name, _refused(capsys, argv))


@pytest.mark.parametrize("options, name", [(["--flatness", "-1"], "flatness"), (["--lead-ppm", "-40"], "lead")])
def test_a_design_refuses_a_bad_sensing_number_before_it_designs(tmp_path, capsys, options, name):
    out = tmp_path / "design"
    assert name in _refused(capsys, ["design", "--out", str(out), *options])
    assert not out.exists()


@pytest.mark.parametrize(
    "field, value, unit",
    [
        ("flatness", -1e-3, "mm"),
        ("lost_motion", -5e-3, "mm"),
        ("lead_ppm", -40.0, "ppm"),
        ("indicator_noise", np.nan, "mm"),
    ],
)
def test_the_error_budget_itself_raises_a_user_error_naming_the_field(field, value, unit):
    """What a file or a script gives the budget is checked there too, not only at the command line."""
    with pytest.raises(HexcalError, match=rf"ErrorBudget\.{field}: expected a finite value ≥ 0 {unit}"):
        ErrorBudget(**{field: value})


@pytest.mark.parametrize(
    "table, key, value",
    [
        ("lead", "period_mm", 0.0),
        ("thermal", "time_constant_s", 0.0),
        ("compliance", "leg_stiffness_n_per_um", 0.0),
    ],
)
def test_a_profile_value_the_machine_cannot_have_is_a_user_error_naming_the_file_and_key(
    tmp_path, capsys, table, key, value
):
    profile = tmp_path / "bad.toml"
    profile.write_text(f'name = "bad"\n[{table}]\n{key} = {value}\n')
    # the virtual machine behind the driver protocol: built from the profile before it serves (stdio: a regression
    # that served would read the test's closed stdin and end, not wait for a client)
    err = _refused(capsys, ["serve-virtual", "--twin", "--stdio", "--sessions", "1", "--profile", str(profile)])
    assert str(profile) in err and f"{table}.{key}" in err


def test_the_imperfections_raise_user_errors():
    from testbed.imperfections import Backlash, Compliance, LeadError, ThermalGrowth, Timing

    for build, name in (
        (lambda: LeadError(period_mm=-1.0), "lead.period_mm"),
        (lambda: LeadError(scale_ppm=np.nan), "lead.scale_ppm"),
        (lambda: Backlash(-5.0), "backlash.lost_motion_um"),
        (lambda: ThermalGrowth(time_constant_s=0.0), "thermal.time_constant_s"),
        (lambda: Compliance(leg_stiffness_n_per_um=0.0), "compliance.leg_stiffness_n_per_um"),
        (lambda: Timing(dwell_s=-1.0), "timing.dwell_s"),
    ):
        with pytest.raises(HexcalError, match=re.escape(name)):
            build()


def test_a_missing_tolerance_in_identification_json_names_the_file_and_key(tmp_path):
    """A run folder's identification.json without ``tolerance_mm`` (what its verdict was held to)."""
    machine = Geometry.load("pmc-design")
    poses = np.tile(machine.home_pose, (6, 1))
    poses[:, 3] += 5.0 * np.arange(6)
    dq = inverse_kinematics(machine, poses)
    with MeasurementWriter(tmp_path / "m.csv", 1, directions=False) as writer:
        for k in range(6):
            writer.append(k % 2, k // 2, dq[k], [5.0])
    result = identify(machine, read_measurements(tmp_path / "m.csv"))  # refused at once: too few rows
    data = json.loads(json.dumps(identification_to_dict(result), default=float))
    del data["tolerance_mm"]
    (tmp_path / IDENTIFICATION_FILE).write_text(json.dumps(data))
    with pytest.raises(HexcalError, match=rf"{IDENTIFICATION_FILE}.*'tolerance_mm'"):
        load_identification(tmp_path)
    del data["rank"]
    (tmp_path / IDENTIFICATION_FILE).write_text(json.dumps(data))
    with pytest.raises(HexcalError, match=rf"{IDENTIFICATION_FILE}.*'rank'"):
        load_identification(tmp_path)


@pytest.mark.parametrize(
    "change, said",
    [
        (("flatness = 0.002", "colour = 'grey'"), ["[[reference]] 'face'", "'colour'", "normal", "flatness"]),
        (("axis = [1, 0, 0]", "axis = [1, 0, 0]\nbal = [0, 0, 0]"), ["[[mounting]] 'stylus'", "'bal'", "ball"]),
        (("per_level = 12", "per_levels = 12"), ["[[touch]]", "'per_levels'", "per_level"]),
        (('name = "face"\ndescription', 'name = "face"\nlead-model = true\ndescription'), ["'lead-model'", "lead_"]),
        (("normal = [-1, 0, 0]\n", ""), ["[[reference]] 'face'", "missing", "'normal'"]),
    ],
    ids=["reference key", "mounting key", "touch key", "top-level key", "missing key"],
)
def test_an_unknown_key_in_a_setup_file_names_the_file_table_key_and_the_keys_expected(tmp_path, capsys, change, said):
    path = tmp_path / "setup.toml"
    path.write_text(FACE.format(ball=json.dumps(STYLUS)).replace(*change, 1))
    err = _refused(capsys, ["setup", str(path)])
    assert str(path) in err and "__init__" not in err and "keyword argument" not in err
    for text in said:
        assert text in err
