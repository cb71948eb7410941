"""The imperfection catalogue: each source against an independent expectation, profiles, and their runs."""

from __future__ import annotations

import json
import math
import tomllib

import mujoco
import numpy as np
import pytest
import scipy.optimize

from calib import forward_kinematics, inverse_kinematics, point_positions, rotation_matrix
from calib.acquisition.measurements import MeasurementWriter, read_measurements
from calib.cli import EXIT_REFUSED, EXIT_USER_ERROR, main
from calib.design import cached_design
from calib.machine.workspace import sample_poses
from calib.run.procedure import run_procedure
from testbed import HardwareOptions, KinematicTwin, PhysicsMachine, draw_true_machine
from testbed.imperfections import (
    Imperfections,
    JointGeometry,
    LeadError,
    ThermalGrowth,
    Timing,
    one_pole,
)
from testbed.lab.commission import CommissionSettings, run_commissioning
from testbed.lab.study_factors import Study, parse_factor
from testbed.profiles import DEFAULT_PROFILE, Profile, ProfileError, available_profiles

EXACT = HardwareOptions.ideal()  # exact sensing


@pytest.fixture(scope="module")
def truth(design):
    return draw_true_machine(design, 31)


# ---------------------------------------------------------------------- lead
def test_lead_error_moves_the_leg_by_ppm_of_travel_plus_the_periodic_term(truth):
    scale = np.array([50.0, -30.0, 20.0, -50.0, 40.0, -10.0])
    lead = LeadError(scale_ppm=scale, periodic_um=1.5, period_mm=10.0, phase_rad=np.linspace(0, 2.5, 6))
    twin = KinematicTwin(truth, EXACT, rng=0, imperfections=Imperfections(lead=lead))
    target = inverse_kinematics(truth, truth.home_pose + np.array([0.03, -0.02, 0.05, 40.0, -30.0, 20.0]))
    twin.move_legs(target[None])
    phase = np.linspace(0, 2.5, 6)
    expected = target * (1 + scale * 1e-6) + 1.5e-3 * (np.sin(2 * np.pi * target / 10.0 + phase) - np.sin(phase))
    np.testing.assert_allclose(twin.leg_extensions(), expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(twin.read_encoders(), target)  # the encoders see the motor, not the nut
    assert np.abs(twin.leg_extensions() - target).max() > 1e-3  # µm of difference: the leg, not the encoder


# ---------------------------------------------------------------------- thermal
def test_a_plain_drift_grows_every_leg_by_its_rate(truth):
    drift = np.array([10.0, 0.0, -4.0, 0.0, 10.0, 2.0])
    twin = KinematicTwin(
        truth, EXACT, rng=0, imperfections=Imperfections(thermal=ThermalGrowth(drift_um_per_hour=drift))
    )
    twin.idle(1800.0)  # half an hour at rest
    np.testing.assert_allclose(twin.actuators() - twin.leg_extensions(), drift * 0.5e-3, rtol=0, atol=1e-15)
    # the platform stands on the grown legs
    grown = forward_kinematics(truth, twin.actuators(), guess=truth.home_pose, check_stroke=False).poses
    np.testing.assert_allclose(twin.pose(), grown, atol=1e-9)


def test_ambient_drift_grows_a_leg_by_cte_times_length_times_delta_t(truth):
    thermal = ThermalGrowth(ambient_k_per_hour=0.5, cte_ppm_per_k=11.5)
    twin = KinematicTwin(truth, EXACT, rng=0, imperfections=Imperfections(thermal=thermal))
    twin.move_legs(np.full((1, 6), 30.0))
    start = twin.time
    twin.idle(7200.0)
    lengths = truth.leg_offsets + 30.0  # steel of this length
    delta_t = 0.5 * (twin.time / 3600.0)  # K since the machine was switched on
    np.testing.assert_allclose(twin.actuators() - 30.0, 11.5e-6 * lengths * delta_t, rtol=1e-12)
    assert twin.time == pytest.approx(start + 7200.0)


def test_screw_heating_follows_the_leg_s_speed_with_its_time_constant(truth):
    thermal = ThermalGrowth(heating_um_per_mm_s=0.4, time_constant_s=60.0)
    twin = KinematicTwin(truth, EXACT, rng=0, imperfections=Imperfections(thermal=thermal))
    path = np.array([[20.0] * 6, [-20.0] * 6] * 15)  # 30 strokes of 40 mm at 100 mm/s: 12 s of moving
    twin.move_legs(path, feed_rate=100.0)
    moving = twin.time
    mean_speed = 40.0 * 30 / moving  # mm/s over the moves (cosine profile)
    # the one-pole lag of |v| at t ≪ τ: about g·v̄·(1 − e^{−t/τ})
    expected = 0.4 * mean_speed * (1.0 - math.exp(-moving / 60.0))
    assert twin.heating.mean() == pytest.approx(expected, rel=0.05)
    before = twin.heating.copy()
    twin.idle(60.0)  # one time constant at rest: it cools by e
    np.testing.assert_allclose(twin.heating, before * math.exp(-1.0), rtol=1e-9)


def test_the_heating_filter_is_scipy_s_one_pole_filter_to_the_bit():
    import scipy.signal

    rng = np.random.default_rng(3)
    for samples in (1, 2, 9, 400):
        drive, start = np.abs(rng.normal(size=(samples, 6))) * 1e-3, rng.uniform(0.0, 5.0, 6)
        decay = math.exp(-rng.uniform(1e-3, 1.0) / 1800.0)
        expected = scipy.signal.lfilter([1.0], [1.0, -decay], drive, axis=0, zi=(decay * start)[None, :])[0]
        assert np.array_equal(one_pole(drive, start, decay), expected)
    assert one_pole(np.zeros((0, 6)), np.ones(6), 0.5).shape == (0, 6)
    with pytest.raises(ValueError, match="one state per column"):
        one_pole(np.zeros((3, 6)), np.ones(3), 0.5)


# ---------------------------------------------------------------------- joints
def _chain_length(base, joint, first_axis, offset, eccentricity):
    """The offset universal joint solved as a chain of two revolute joints (independent of the formula).

    The spider turns by θ about the first axis a through the joint centre; its second
    axis, perpendicular to a, sits ``offset`` from a along the spider's arm r(θ) (a
    unit vector ⟂ a); the leg, perpendicular to the second axis, points from
    Q = P + offset·r(θ) to the ball. θ is found so that the ball lies on that line.
    """
    a = first_axis / np.linalg.norm(first_axis)
    reference = np.cross(a, [0.3, -0.2, 0.9])
    reference /= np.linalg.norm(reference)

    def arm(theta):  # r(θ): the reference arm turned about a (Rodrigues)
        return reference * np.cos(theta) + np.cross(a, reference) * np.sin(theta)

    def second_axis(theta):
        return np.cross(a, arm(theta))

    def miss(theta):  # the ball must lie in the plane ⟂ the second axis through Q
        q = joint + offset * arm(theta)
        return np.dot(base - q, second_axis(theta))

    to_base = base - joint
    guess = math.atan2(np.dot(to_base, np.cross(a, reference)), np.dot(to_base, reference))
    theta = scipy.optimize.brentq(miss, guess - 0.5, guess + 0.5, xtol=1e-15)
    q = joint + offset * arm(theta)
    along = np.linalg.norm(base - q)
    return math.sqrt(along**2 - eccentricity**2)


def test_joint_offsets_give_the_documented_leg_lengths(design):
    joints = JointGeometry(axis_offset_um=[30.0, -45.0, 10.0, 0.0, 60.0, -20.0], eccentricity_um=[5, 40, 0, 25, 10, 60])
    poses = sample_poses(design, 25, rng=17, margin=10.0)
    formula = joints.actuator_lengths(design, poses)
    axes = JointGeometry.first_axes(design)
    for pose, lengths in zip(poses, formula, strict=True):
        R = rotation_matrix(pose[:3])
        joints_world = point_positions(pose, design.platform_joints)
        for i in range(6):
            chain = _chain_length(
                design.base_joints_world[i],
                joints_world[i],
                R @ axes[i],
                joints.axis_offset_um[i] * 1e-3,
                joints.eccentricity_um[i] * 1e-3,
            )
            assert lengths[i] == pytest.approx(chain, abs=1e-10)
    # the documented first-order size: e·√(1 − (u·a)²) shorter than the point-joint leg
    point = np.linalg.norm(design.base_joints_world - joints_world, axis=1)
    legs = (design.base_joints_world - joints_world) / point[:, None]
    first_order = 30e-3 * np.sqrt(1 - (legs[0] @ (R @ axes[0])) ** 2)
    assert point[0] - formula[-1, 0] == pytest.approx(first_order, abs=1e-6)


@pytest.mark.parametrize("kind", [KinematicTwin, PhysicsMachine], ids=["twin", "physics"])
def test_a_machine_with_offset_joints_stands_where_its_actuators_put_it(truth, kind):
    """The twin solves the joint formula; the physics has two hinges and an eccentric ball in its MJCF.

    Two independent implementations of the same joints, checked against each other
    to 0.01 µm of leg length (measured: ~0.02 nm) over random poses with tilts.
    """
    joints = JointGeometry(
        axis_offset_um=[40.0, -30.0, 20.0, 50.0, -10.0, 25.0], eccentricity_um=[5, 40, 0, 25, 10, 60]
    )
    machine = kind(truth, EXACT, rng=0, imperfections=Imperfections(joints=joints))
    if kind is PhysicsMachine:  # the chain is MuJoCo's, not the formula's
        hinges = [machine.model.joint(f"leg{i}_hinge{k}").type for i in range(1, 7) for k in (1, 2)]
        assert hinges == [mujoco.mjtJoint.mjJNT_HINGE] * 12
    targets = inverse_kinematics(truth, sample_poses(truth, 8, rng=5, half_widths=(0.1, 0.1, 0.2, 100, 100, 60)))
    for target in targets:
        machine.move_legs(target[None])
        np.testing.assert_allclose(
            joints.actuator_lengths(truth, machine.pose()), truth.leg_offsets + target, rtol=0, atol=1e-5
        )
    point = forward_kinematics(truth, targets[-1], guess=machine.pose()).poses
    assert np.abs(point[3:] - machine.pose()[3:]).max() > 1e-3  # µm, not nothing: the joints moved the platform


# ---------------------------------------------------------------------- profiles
def test_the_embedded_profiles_read_and_resolve_seeded():
    assert {"ideal", "precision", "paper-hardware", "worn"} <= set(available_profiles())
    for name in available_profiles():
        profile = Profile.load(name)
        first, again, other = profile.resolve(4), profile.resolve(4), profile.resolve(5)
        assert json.dumps(first.to_dict()) == json.dumps(again.to_dict())  # bit-reproducible
        if name != "ideal":
            assert json.dumps(first.to_dict()) != json.dumps(other.to_dict())
    ideal = Profile.load("ideal").resolve(0)
    assert not (ideal.lead.active or ideal.thermal.active or ideal.joints.active or ideal.compliance.active)
    assert np.all(ideal.backlash.lost_motion == 0.0) and ideal.timing == Timing()
    for name in ("precision", "paper-hardware"):  # the payload carried by legs that give
        compliance = Profile.load(name).resolve(0).compliance
        assert compliance.gravity and compliance.compliant and compliance.spindle_mass_kg > 0.0


def test_a_spread_only_changes_its_own_source():
    base = Profile.load("precision")
    wider = base.with_overrides({"lead.scale_sd_ppm": 50.0})
    a, b = base.resolve(8), wider.resolve(8)
    np.testing.assert_allclose(b.lead.scale_ppm, a.lead.scale_ppm * 5.0)
    np.testing.assert_array_equal(b.joints.axis_offset_um, a.joints.axis_offset_um)


def test_bad_profiles_name_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[lead]\nscale_ppm = [1, 2]\nwobble = 3\n[sun]\nx = 1\n[backlash]\nlost_motion_um = -2\n")
    with pytest.raises(ProfileError) as error:
        Profile.load(bad)
    lines = str(error.value).splitlines()
    assert any("lead.scale_ppm: expected one number or a list of 6" in line for line in lines)
    assert any("unknown key 'wobble'" in line for line in lines) and any(
        "unknown table [sun]" in line for line in lines
    )
    assert any("backlash.lost_motion_um: expected a value ≥ 0" in line for line in lines)
    with pytest.raises(ProfileError, match="no such profile"):
        Profile.load("polished")
    bad.write_text("[compliance]\ngravity = 1\nplatform_com_mm = [1, 2]\n[lead]\nscale_ppm = inf\n")
    with pytest.raises(ProfileError) as error:
        Profile.load(bad)
    message = str(error.value)
    assert "compliance.gravity: expected true or false" in message
    assert "compliance.platform_com_mm: expected [x, y, z]" in message
    assert "lead.scale_ppm: expected finite numbers" in message  # only a stiffness may be infinite (rigid)
    bad.write_text("[compliance]\nleg_stiffness_n_per_um = [inf, 50, 50, 50, 50, 50]\n")
    np.testing.assert_array_equal(Profile.load(bad).resolve(0).compliance.leg_stiffness_n_per_um[:2], [math.inf, 50])


USER_PROFILE = """
name = "my-shop"
[lead]
scale_ppm = [12, -8, 5, -15, 9, 3]
scale_sd_ppm = 2
periodic_um = 0.7
period_mm = 5.0
[thermal]
drift_um_per_hour = [3, 0, 3, 0, 3, 0]
ambient_k_per_hour = 0.3
cte_ppm_per_k = 10.8
heating_um_per_mm_s = 0.1
time_constant_s = 900
[joints]
axis_offset_um = [15, -15, 15, -15, 15, -15]
eccentricity_sd_um = 8
[backlash]
lost_motion_um = [3, 4, 5, 6, 7, 8]
[timing]
dwell_s = 1.5
table_change_s = 300
mount_s = 60
"""


def test_a_user_profile_is_applied_and_recorded(tmp_path, capsys):
    path = tmp_path / "my-shop.toml"
    path.write_text(USER_PROFILE)
    out = tmp_path / "run"
    code = main(["commission", "--twin", "--constraint", "C3", "--planes", "3", "--per-plane", "6", "--no-recording",
                 "--profile", str(path), "--out", str(out)])  # fmt: skip
    assert code in (0, EXIT_REFUSED), capsys.readouterr().err
    recorded = tomllib.loads((out / "profile.toml").read_text())
    assert recorded["name"] == "my-shop"
    assert recorded["lead"]["period_mm"] == 5.0 and recorded["timing"]["dwell_s"] == 1.5
    np.testing.assert_array_equal(recorded["backlash"]["lost_motion_um"], [3, 4, 5, 6, 7, 8])
    np.testing.assert_array_equal(recorded["joints"]["axis_offset_um"], [15, -15, 15, -15, 15, -15])
    assert np.std(np.array(recorded["lead"]["scale_ppm"]) - [12, -8, 5, -15, 9, 3]) > 0  # drawn around the values
    summary = json.loads((out / "summary.json").read_text())
    assert summary["profile"] == "my-shop"
    assert json.loads((out / "settings.json").read_text())["profile"] == str(path)
    # applied: the same run on the ideal profile measures something else
    ideal = tmp_path / "ideal"
    main(["commission", "--twin", "--constraint", "C3", "--planes", "3", "--per-plane", "6", "--no-recording",
          "--profile", "ideal", "--out", str(ideal)])  # fmt: skip
    assert (ideal / "measurements.csv").read_text() != (out / "measurements.csv").read_text()
    # and the resolved file is the same machine again
    again = Profile.load(out / "profile.toml").resolve(12345)
    assert json.dumps(again.to_dict()["backlash"]) == json.dumps(recorded["backlash"])


def test_ideal_excludes_a_profile_and_precision_is_the_default(tmp_path, capsys):
    assert main(["commission", "--ideal", "--profile", "worn", "--out", str(tmp_path / "x")]) == EXIT_USER_ERROR
    assert "excludes --profile" in capsys.readouterr().err and not (tmp_path / "x").exists()
    assert CommissionSettings().imperfections().name == "precision"
    assert CommissionSettings(ideal=True).imperfections().name == "ideal"


def test_profiles_and_their_keys_are_study_factors():
    assert parse_factor("profile=ideal,worn") == ("profile", ["ideal", "worn"])
    assert parse_factor("lead.scale_sd_ppm=0,20,50") == ("lead.scale_sd_ppm", [0.0, 20.0, 50.0])
    with pytest.raises(ValueError, match=r"unknown factor 'lead\.wobble'"):
        parse_factor("lead.wobble=1")
    assert parse_factor("compliance.gravity=true,false") == ("compliance.gravity", [True, False])
    with pytest.raises(ValueError, match="expected true or false values"):
        parse_factor("compliance.gravity=1")
    with pytest.raises(ValueError, match="a vector, not a study factor"):
        parse_factor("compliance.spindle_com_mm=1")
    assert parse_factor("compliance.gravity=true,false") == ("compliance.gravity", [True, False])
    with pytest.raises(ValueError, match="expected true or false values"):
        parse_factor("compliance.gravity=1")
    with pytest.raises(ValueError, match="a vector, not a study factor"):
        parse_factor("compliance.spindle_com_mm=1")
    study = Study({"profile": ["worn"], "lead.scale_sd_ppm": [0.0, 20.0]}, runs=1)
    cells = study.cells()
    assert [c["lead.scale_sd_ppm"] for c in cells] == [0.0, 20.0] and {c["profile"] for c in cells} == {"worn"}
    other = Study({"profile": ["precision"], "lead.scale_sd_ppm": [0.0, 20.0]}, runs=1)
    assert study.digest != other.digest  # the profile is part of the study's identity


RIGID = {"compliance.gravity": False, "compliance.leg_stiffness_n_per_um": math.inf}


def test_the_physics_measures_its_compliance_and_nothing_else_than_the_twin(design, tmp_path):
    """One seed, the default profile: physics and twin differ by the compliance the twin cannot have."""
    seed = 5
    machine = draw_true_machine(design, seed)
    plan = cached_design(design, "C3", 3, 12)
    readings = {}
    for label, overrides in (("default", {}), ("rigid", RIGID)):
        imperfections = Profile.load(DEFAULT_PROFILE).with_overrides(overrides).resolve(seed)
        for kind in (KinematicTwin, PhysicsMachine):
            path = tmp_path / f"{label}-{kind.__name__}.csv"
            with MeasurementWriter(path, 3) as writer:
                run_procedure(kind(machine, HardwareOptions(), rng=seed, imperfections=imperfections), plan, writer)
            readings[label, kind is PhysicsMachine] = read_measurements(path).dq
    noise = HardwareOptions().encoder_resolution
    with_compliance = np.abs(readings["default", True] - readings["default", False]).max()
    without = np.abs(readings["rigid", True] - readings["rigid", False]).max()
    assert with_compliance > 10 * noise  # µm of sag and tilt: the physics' own
    assert without <= noise  # the joints, screws, heat and play are the same in both


def test_a_profiled_run_is_seeded_and_the_ideal_one_is_today_s(tmp_path):
    settings = CommissionSettings(constraint="C3", planes=3, per_plane=6, physics=False, recording=False, seed=3)
    first = run_commissioning(settings, tmp_path / "a", report=False)
    again = run_commissioning(settings, tmp_path / "b", report=False)
    assert (first.folder / "measurements.csv").read_bytes() == (again.folder / "measurements.csv").read_bytes()
    assert first.record.profile == "precision"
    # the ideal profile with 5 µm of backlash is the machine of the previous versions: backlash and nothing else
    today = CommissionSettings(profile="ideal", backlash=5e-3, seed=3).imperfections()
    assert not (today.lead.active or today.thermal.active or today.joints.active)
    np.testing.assert_array_equal(today.backlash.lost_motion_um, 5.0)
    assert today.timing == Timing()
