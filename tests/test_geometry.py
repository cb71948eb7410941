"""Machine files, canonical frames and the parameter vector."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from calib import (
    KINEMATIC_PARAMETERS,
    PARAMETER_NAMES,
    Geometry,
    MachineFileError,
    available_machines,
    forward_kinematics,
    inverse_kinematics,
    probe_position,
    rotation_matrix,
)
from calib.machine.parameters import parameter_index

TABLE_1_BASE = [
    [0, 0, 0],
    [1088.94, 0, 0],
    [1288.23, -345.18, 0],
    [743.76, -1288.23, 0],
    [345.18, -1288.23, 0],
    [-199.29, -345.18, 0],
]
TABLE_1_PLATFORM = [
    [0, 0, 0],
    [134.58, 0, 0],
    [318.43, -318.43, 0],
    [251.14, -434.98, 0],
    [-116.55, -434.98, 0],
    [-183.84, -318.43, 0],
]


def test_embedded_machines_are_listed_and_load():
    assert {"pmc-design", "pmc-paper-table2"} <= set(available_machines())
    design = Geometry.load("pmc-design")
    np.testing.assert_array_equal(design.base_joints, TABLE_1_BASE)
    np.testing.assert_array_equal(design.platform_joints, TABLE_1_PLATFORM)
    np.testing.assert_array_equal(design.leg_offsets, np.full(6, 850.0))
    table2 = Geometry.load("pmc-paper-table2")
    np.testing.assert_array_equal(table2.leg_offsets, [848.42, 847.14, 851.03, 848.24, 851.12, 850.85])
    np.testing.assert_array_equal(table2.base_origin, design.base_origin)
    assert design.notes == () and table2.notes == ()


def test_design_probe_reaches_the_table_mid_stroke(design):
    """base_origin is chosen so that at encoder zero the probe ball is on the table at {W}'s origin."""
    probe = probe_position(design, design.home_pose)
    np.testing.assert_allclose(probe, 0.0, atol=0.01)
    np.testing.assert_allclose(inverse_kinematics(design, design.home_pose), 0.0, atol=1e-9)


def test_parameter_names_are_stable(reference_dir):
    header = (reference_dir / "probe-height-jacobian.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == PARAMETER_NAMES
    assert len(PARAMETER_NAMES) == 39 and len(KINEMATIC_PARAMETERS) == 36
    assert PARAMETER_NAMES[:7] == ("q_off1", "q_off2", "q_off3", "q_off4", "q_off5", "q_off6", "B2x")
    assert PARAMETER_NAMES[-6:] == ("W_B1x", "W_B1y", "W_B1z", "PEx", "PEy", "PEz")
    with pytest.raises(ValueError, match="unknown parameter"):
        parameter_index(["B1x"])


def test_parameter_vector_maps_to_and_from_the_geometry(design, rng):
    rho = design.parameters()
    assert rho[PARAMETER_NAMES.index("B3y")] == -345.18
    assert rho[PARAMETER_NAMES.index("P6y")] == -318.43
    assert rho[PARAMETER_NAMES.index("PEz")] == -551.11
    new = rho + rng.normal(size=rho.size)
    rebuilt = Geometry.from_parameters(new, design)
    np.testing.assert_array_equal(rebuilt.parameters(), new)
    # a subset by name leaves the others alone
    subset = Geometry.from_parameters([1.5, 852.5], design, ["B4z", "q_off2"])
    assert subset.base_joints[3, 2] == 1.5 and subset.leg_offsets[1] == 852.5
    np.testing.assert_array_equal(
        np.delete(subset.parameters(), parameter_index(["B4z", "q_off2"])),
        np.delete(rho, parameter_index(["B4z", "q_off2"])),
    )


def test_geometry_is_immutable(design):
    with pytest.raises(dataclasses.FrozenInstanceError):
        design.name = "other"  # type: ignore[misc]
    with pytest.raises(ValueError):
        design.base_joints[1, 0] = 0.0


def test_save_load_round_trip_is_exact(tmp_path, design, rng):
    for machine in (design, Geometry.load("pmc-paper-table2"), design.perturbed(rng)):
        path = machine.save(tmp_path / f"{machine.name}.toml")
        loaded = Geometry.load(path)
        assert loaded == machine
        assert loaded.notes == ()
        np.testing.assert_array_equal(loaded.parameters(), machine.parameters())
        np.testing.assert_array_equal(loaded.indicator_balls, machine.indicator_balls)
        assert path.read_text() == loaded.to_toml()  # saving twice writes the same text
    assert not list(tmp_path.glob(".*.tmp"))


def test_perturbed_machine_draws_the_paper_errors(design):
    machines = [design.perturbed(seed) for seed in range(50)]
    errors = np.array([m.parameters() - design.parameters() for m in machines])
    offsets = errors[:, :6]
    others = errors[:, 6:]
    assert np.abs(offsets).max() <= 5.0 and np.abs(offsets).max() > 4.5
    assert np.abs(others).max() <= 3.0 and np.abs(others).max() > 2.9
    np.testing.assert_array_equal(design.perturbed(7).parameters(), design.perturbed(7).parameters())
    assert not np.array_equal(design.perturbed(7).parameters(), design.perturbed(8).parameters())


def test_platform_joints_in_another_frame_are_re_expressed(design, rng):
    """A rigid motion of the platform joints (and balls) gives back the canonical {P}."""
    R = rotation_matrix([0.3, -0.2, 1.1])
    t = np.array([12.0, -40.0, 7.5])
    moved = design.platform_joints @ R.T + t
    base_shift = np.array([100.0, -20.0, 5.0])
    geometry = Geometry.from_joints(
        "moved",
        design.base_joints + base_shift,
        moved,
        design.leg_offsets,
        design.stroke,
        design.base_origin - base_shift,
        R @ design.probe_ball + t,
        design.indicator_balls @ R.T + t,
    )
    np.testing.assert_allclose(geometry.platform_joints, design.platform_joints, atol=1e-10)
    np.testing.assert_allclose(geometry.probe_ball, design.probe_ball, atol=1e-10)
    np.testing.assert_allclose(geometry.indicator_balls, design.indicator_balls, atol=1e-10)
    np.testing.assert_allclose(geometry.base_joints, design.base_joints, atol=1e-12)
    np.testing.assert_allclose(geometry.base_origin, design.base_origin, atol=1e-12)
    assert len(geometry.notes) == 2
    assert "base joints shifted" in geometry.notes[0]
    assert "re-expressed in the canonical {P}" in geometry.notes[1]
    # the machine is the same machine: same readings for the same platform motion
    x = design.home_pose + np.array([0.01, -0.02, 0.03, 10.0, 20.0, -30.0])
    fk = forward_kinematics(geometry, inverse_kinematics(design, x))
    np.testing.assert_allclose(fk.poses, x, atol=1e-9)


def test_loader_reports_what_it_changed(tmp_path, caplog):
    text = _machine_text(base_first=[10.0, 0.0, 0.0])
    path = tmp_path / "shifted.toml"
    path.write_text(text)
    with caplog.at_level("INFO", logger="calib.machine.geometry"):
        geometry = Geometry.load(path)
    assert geometry.base_origin.tolist() == [10.0, 0.0, 1190.0]
    assert any("B1 is the origin" in record.getMessage() for record in caplog.records)


def _machine_text(**overrides: object) -> str:
    base = [row[:] for row in TABLE_1_BASE]
    if "base_first" in overrides:
        base = [[b + s for b, s in zip(row, overrides["base_first"], strict=True)] for row in base]
    tables = {
        "base": f"joints = {overrides.get('base', base)}",
        "platform": f"joints = {overrides.get('platform', TABLE_1_PLATFORM)}",
        "legs": f"offset = {overrides.get('offset', [850.0] * 6)}\nstroke = {overrides.get('stroke', [-150.0, 150.0])}",
        "world": "base_origin = [0.0, 0.0, 1190.0]",
        "probe": f"ball = {overrides.get('ball', [128.18, 53.49, -551.11])}",
    }
    for missing in overrides.get("missing", []):
        tables.pop(missing)
    body = "\n".join(f"[{name}]\n{content}" for name, content in tables.items())
    return 'name = "test"\n' + body + "\n" + overrides.get("extra", "")


@pytest.mark.parametrize(
    ("overrides", "field", "expected"),
    [
        ({"missing": ["legs"]}, "[legs]", "missing"),
        ({"missing": ["probe"]}, "[probe]", "missing"),
        ({"base": TABLE_1_BASE[:5]}, "base.joints", "expected 6 rows of 3 numbers"),
        ({"platform": [*TABLE_1_PLATFORM, [1.0, 2.0, 3.0]]}, "platform.joints", "got 7 rows"),
        ({"platform": [[0, 0], *TABLE_1_PLATFORM[1:]]}, "platform.joints[0]", "list of 3 numbers"),
        ({"offset": [850.0] * 5}, "legs.offset", "list of 6 numbers"),
        ({"ball": "[128.18, nan, -551.11]"}, "probe.ball[1]", "finite number"),
        ({"ball": '[128.18, "x", -551.11]'}, "probe.ball[1]", "expected a number"),
        ({"stroke": [150.0, -150.0]}, "legs.stroke", "lower < upper"),
        ({"offset": [850.0, 850.0, -1.0, 850.0, 850.0, 850.0]}, "legs.offset[2]", "positive"),
        (
            {
                "base": [TABLE_1_BASE[0], TABLE_1_BASE[1], TABLE_1_BASE[1], *TABLE_1_BASE[3:]],
                "platform": [TABLE_1_PLATFORM[0], TABLE_1_PLATFORM[1], TABLE_1_PLATFORM[1], *TABLE_1_PLATFORM[3:]],
            },
            "legs 2 and 3",
            "one leg twice",
        ),
        (
            {"platform": [[0.0, 0.0, 0.0], [100.0, 0, 0], [269.16, 0, 0], [50.0, 0, 0], [-50.0, 0, 0], [-100.0, 0, 0]]},
            "platform.joints",
            "every joint lies on one line",
        ),
        ({"extra": "[plattform]\njoints = []\n"}, "unknown table", "plattform"),
    ],
)
def test_bad_machine_files_name_the_field(tmp_path, overrides, field, expected):
    path = tmp_path / "bad.toml"
    path.write_text(_machine_text(**overrides))
    with pytest.raises(MachineFileError) as raised:
        Geometry.load(path)
    message = str(raised.value)
    assert str(path) in message
    assert field in message, message
    assert re.search(re.escape(expected), message), message


def test_not_toml_and_missing_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("name = \n[base")
    with pytest.raises(MachineFileError, match="not a valid TOML file"):
        Geometry.load(path)
    with pytest.raises(MachineFileError, match="no such machine file"):
        Geometry.load(tmp_path / "absent.toml")


def test_legs_that_cannot_close_at_encoder_zero_are_reported(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(_machine_text(offset=[100.0] * 6, stroke=[-50.0, 50.0]))
    geometry = Geometry.load(path)
    with pytest.raises(ValueError, match="do not close"):
        _ = geometry.home_pose


def test_default_indicator_balls_follow_spec(design):
    balls = design.indicator_balls
    centre = design.platform_joints.mean(axis=0)
    np.testing.assert_allclose(np.linalg.norm(balls[:, :2] - centre[:2], axis=1), 150.0)
    np.testing.assert_allclose(balls[:, 2], design.probe_ball[2])
    angles = np.degrees(np.arctan2(balls[:, 1] - centre[1], balls[:, 0] - centre[0]))
    np.testing.assert_allclose(np.sort(np.mod(angles, 360.0)), [0.0, 120.0, 240.0], atol=1e-9)
