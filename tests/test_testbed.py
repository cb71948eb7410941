"""The virtual PMC: MuJoCo model, emulated hardware, kinematic twin, recording."""

from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from rerun.chunk import RrdReader  # noqa: E402

from calib import (  # noqa: E402
    C1,
    angles_from_matrix,
    follow_path,
    forward_kinematics,
    inverse_kinematics,
    point_positions,
    rotation_matrix,
)
from calib.acquisition.hardware import Machine, MoveRefused  # noqa: E402
from calib.acquisition.measurements import MeasurementWriter  # noqa: E402
from calib.design import cached_design  # noqa: E402
from calib.machine.workspace import sample_poses  # noqa: E402
from calib.run.procedure import run_procedure  # noqa: E402
from testbed import (  # noqa: E402
    HardwareOptions,
    IndicatorModel,
    KinematicTwin,
    LegDrive,
    PhysicsMachine,
    Recorder,
    TableSurface,
    draw_true_machine,
    physics,
)
from testbed.imperfections import Compliance, Imperfections  # noqa: E402
from testbed.lab.replay import entity_rows  # noqa: E402
from testbed.machine import PathSamples  # noqa: E402
from testbed.model import build_model, mjcf_dir  # noqa: E402
from testbed.physics import SimulationUnstable, check_stable_settings, mujoco_warnings  # noqa: E402
from testbed.profiles import Profile  # noqa: E402

EXACT = HardwareOptions.ideal()  # exact sensing


@pytest.fixture(scope="module")
def truth(design):
    return draw_true_machine(design, 2024)


@pytest.mark.parametrize("scene", sorted(p.name for p in mjcf_dir().glob("*.xml")))
def test_every_scene_loads_steps_and_raises_no_warning(scene):
    model = mujoco.MjModel.from_xml_path(str(mjcf_dir() / scene))
    data = mujoco.MjData(model)
    if model.nkey:
        mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    for _ in range(500):
        mujoco.mj_step(model, data)
    assert mujoco_warnings(data) == {}
    assert np.all(np.isfinite(data.qpos))


def test_true_machine_model_closes_its_loops_and_raises_no_warning(truth):
    machine = PhysicsMachine(truth, EXACT, rng=0)
    assert machine.loop_error() < 1e-6  # mm: a nanometre
    machine.move_legs(np.full((1, 6), 20.0))
    assert mujoco_warnings(machine.data) == {}
    assert machine.loop_error() < 1e-5
    assert isinstance(machine, Machine) and isinstance(KinematicTwin(truth), Machine)


def test_at_rest_physics_matches_forward_kinematics_of_the_truth(truth, design):
    """20 seeded poses across the workspace, gravity on: ≤ 0.01 µm and ≤ 0.01 µrad."""
    machine = PhysicsMachine(truth, EXACT, rng=0)
    targets = inverse_kinematics(design, sample_poses(design, 20, rng=8, margin=5.0))
    worst_position, worst_angle = 0.0, 0.0
    for target in targets:
        result = machine.move_legs(target[None])
        assert result.settled
        expected = forward_kinematics(truth, machine.read_encoders()).poses
        error = np.abs(machine.pose() - expected)
        worst_position = max(worst_position, error[3:].max())
        worst_angle = max(worst_angle, error[:3].max())
    assert worst_position <= 1e-5  # mm
    assert worst_angle <= 1e-8  # rad
    assert model_gravity_is_on(machine)


def model_gravity_is_on(machine: PhysicsMachine) -> bool:
    return bool(machine.model.opt.gravity[2] < -9.0)


@pytest.mark.parametrize("kind", [KinematicTwin, PhysicsMachine], ids=["twin", "physics"])
@pytest.mark.parametrize("lost_motion", [5e-3, 0.0])
def test_backlash_shows_on_reversal(truth, kind, lost_motion):
    machine = kind(truth, EXACT, rng=0, imperfections=Imperfections.with_backlash(lost_motion))
    target = np.array([10.0, -5.0, 3.0, 8.0, -2.0, 6.0])
    machine.move_legs(np.array([target - 2.0, target]))  # approach from below
    from_below = (machine.read_encoders(), machine.leg_extensions(), machine.pose())
    machine.move_legs(np.array([target + 2.0, target]))  # approach from above
    from_above = (machine.read_encoders(), machine.leg_extensions(), machine.pose())
    np.testing.assert_array_equal(from_below[0], target)
    np.testing.assert_array_equal(from_above[0], target)
    np.testing.assert_allclose(from_above[1] - from_below[1], lost_motion, atol=1e-12)
    expected_shift = (
        forward_kinematics(truth, target + lost_motion / 2).poses
        - forward_kinematics(truth, target - lost_motion / 2).poses
    )
    np.testing.assert_allclose(from_above[2] - from_below[2], expected_shift, atol=2e-5)
    if lost_motion == 0.0:
        np.testing.assert_allclose(from_above[2], from_below[2], atol=2e-5)


def test_leg_drive_play_operator():
    drive = LegDrive(lost_motion=0.01, resolution=0.001)
    legs = drive.follow(np.linspace(0, 1, 11)[:, None] * np.ones(6))
    np.testing.assert_allclose(legs[-1], 0.995)
    legs = drive.follow(np.linspace(1, 0.998, 3)[:, None] * np.ones(6))  # inside the play: no motion
    np.testing.assert_allclose(legs, 0.995)
    legs = drive.follow(np.linspace(0.998, 0.5, 5)[:, None] * np.ones(6))
    np.testing.assert_allclose(legs[-1], 0.505)
    drive.motor = np.full(6, 0.12345678)
    np.testing.assert_allclose(drive.encoders(), 0.123)


def test_table_flatness_and_placement():
    table = TableSurface((500.0, 500.0), 5e-3, rng=4)
    _, _, deviation = table.grid(201)
    assert np.ptp(deviation) == pytest.approx(5e-3, rel=1e-9)
    table.place(100.0, np.array([10.0, -20.0]))
    heights = table.surface(np.array([[10.0, -20.0], [300.0, 0.0]]))
    assert abs(heights[0] - 100.0) <= 5e-3 and np.isnan(heights[1])
    slope = np.abs(np.diff(deviation, axis=0)).max() / 2.5  # mm per mm
    assert slope < 3e-4  # smooth: under 0.3 µm per mm, no roughness at the ball's scale
    flat = TableSurface((500.0, 500.0), 0.0, rng=4)
    assert np.all(flat.grid(11)[2] == 0.0)
    np.testing.assert_array_equal(TableSurface((500.0, 500.0), 5e-3, rng=4).grid(11)[2], table.grid(11)[2])


def test_indicator_quantises_saturates_flags_and_is_seeded():
    options = HardwareOptions()
    table = TableSurface((500.0, 500.0), 0.0, rng=0)
    up = np.array([0.0, 0.0, 1.0])
    heights = np.array([[0.0, 0.0, -0.0034], [0.0, 0.0, 20.0], [0.0, 0.0, -20.0], [400.0, 0.0, 0.0]])
    first = IndicatorModel(options, rng=5).read(heights, up, table)
    second = IndicatorModel(options, rng=5).read(heights, up, table)
    np.testing.assert_array_equal(first[0], second[0])
    values, in_travel = first
    assert in_travel.tolist() == [True, False, False, False]
    np.testing.assert_allclose(values[0] / 1e-3, np.round(values[0] / 1e-3), atol=1e-9)  # 1 µm steps
    assert abs(values[0] - 12.5034) <= 2e-3
    assert values[1] == 0.0 and values[2] == 25.0 and values[3] == 0.0
    noisy = IndicatorModel(HardwareOptions(indicator_resolution=0.0), rng=1)
    samples = np.array([noisy.read(heights[:1], up, table)[0][0] for _ in range(4000)])
    assert np.std(samples) == pytest.approx(0.3e-3, rel=0.05)
    other = IndicatorModel(HardwareOptions(indicator_resolution=0.0), rng=2).read(heights[:1], up, table)[0]
    assert other[0] != samples[0]


def test_reading_convention_increases_toward_the_table(truth):
    machine = KinematicTwin(truth, EXACT, rng=0)
    machine.set_table(0.0)
    start = machine.read_indicators().values[0]
    lower = inverse_kinematics(truth, machine.pose() - np.array([0, 0, 0, 0, 0, 0.01]))
    machine.move_legs(lower[None])
    along_plunger = rotation_matrix(machine.pose()[:3])[2, 2]  # Z_P's vertical component
    assert machine.read_indicators().values[0] == pytest.approx(start + 0.01 / along_plunger, abs=1e-9)


def test_twin_and_physics_read_the_same(truth, design):
    twin, physics = KinematicTwin(truth, EXACT, rng=0), PhysicsMachine(truth, EXACT, rng=0)
    for machine in (twin, physics):
        machine.set_table(-5.0, (0.0, 0.0))
        machine.mount_indicators("fixture")
    targets = inverse_kinematics(design, sample_poses(design, 4, rng=3, half_widths=(0.02, 0.02, 0.1, 40, 40, 5)))
    for target in targets:
        twin.move_legs(target[None])
        physics.move_legs(target[None])
        np.testing.assert_allclose(physics.read_indicators().values, twin.read_indicators().values, atol=2e-5)


def test_moves_beyond_the_stroke_are_refused(truth):
    machine = KinematicTwin(truth, rng=0)
    with pytest.raises(MoveRefused, match="leg 3 target 151"):
        machine.move_legs(np.array([[0, 0, 151.0, 0, 0, 0]]))
    np.testing.assert_array_equal(machine.read_encoders(), 0.0)


def _gravity_wrench(machine):
    """The weight the servos carry (uncompensated bodies on the platform): moment about {P}'s origin, N·m; force, N."""
    model, data = machine.model, machine.data
    platform = model.body("platform").id
    origin = data.xpos[platform]
    moment, force = np.zeros(3), np.zeros(3)
    for body in range(1, model.nbody):
        root = body
        while root not in (0, platform):
            root = model.body_parentid[root]
        if root == platform and model.body_gravcomp[body] == 0.0:
            weight = model.body_mass[body] * model.opt.gravity
            force += weight
            moment += np.cross(data.xipos[body] - origin, weight)
    return np.r_[moment, force]


def _twist(before, after):
    """The small motion (rotation vector, rad; translation, m) from pose ``before`` to ``after``."""
    from scipy.spatial.transform import Rotation

    rotation = Rotation.from_matrix(rotation_matrix(after[:3]) @ rotation_matrix(before[:3]).T).as_rotvec()
    return np.r_[rotation, (after[3:] - before[3:]) * 1e-3]


def test_compliant_legs_deflect_by_load_over_stiffness(truth):
    k = 20.0  # N/µm: soft, so that the loops' own give (nm) is far below the legs' (tens of µm)
    compliance = Compliance(gravity=True, leg_stiffness_n_per_um=k, platform_mass_kg=100.0, spindle_mass_kg=40.0)
    machine = PhysicsMachine(truth, EXACT, rng=0, imperfections=Imperfections(compliance=compliance))
    machine.move_legs(np.full((1, 6), 5.0))
    np.testing.assert_array_equal(machine.read_encoders(), 5.0)  # integral action: no error at the encoders
    rigid = forward_kinematics(truth, machine.read_encoders()).poses
    actual = _twist(rigid, machine.pose())

    # the analytic statics: legs of stiffness K, leg rates J·twist, the payload's weight w: Jᵀ K J δ = w
    def legs(twist):
        from scipy.spatial.transform import Rotation

        R = Rotation.from_rotvec(twist[:3]).as_matrix() @ rotation_matrix(rigid[:3])
        return inverse_kinematics(truth, np.r_[angles_from_matrix(R), rigid[3:] + twist[3:] * 1e3]) * 1e-3

    h = 1e-7
    J = np.column_stack([(legs(h * e) - legs(-h * e)) / (2 * h) for e in np.eye(6)])
    expected = np.linalg.solve(J.T @ (k * 1e6 * np.eye(6)) @ J, _gravity_wrench(machine))
    assert expected[5] < -10e-6  # tens of µm of sag: a real test of the ratio
    np.testing.assert_allclose(actual, expected, rtol=0.05, atol=0.02 * np.abs(expected).max())
    assert np.linalg.norm(actual - expected) <= 0.05 * np.linalg.norm(expected)


def test_gravity_carried_by_rigid_legs_leaves_the_kinematics(truth):
    carried = Imperfections(compliance=Compliance(gravity=True, spindle_mass_kg=40.0))
    machine = PhysicsMachine(truth, EXACT, rng=0, imperfections=carried)
    for target in inverse_kinematics(truth, sample_poses(truth, 3, rng=5, half_widths=(0.05, 0.05, 0.1, 60, 60, 40))):
        machine.move_legs(target[None])
        np.testing.assert_array_equal(machine.read_encoders(), target)  # the servo's integral action
        kinematic = forward_kinematics(truth, target, guess=machine.pose()).poses
        np.testing.assert_allclose(machine.pose(), kinematic, rtol=0, atol=2e-5)  # the loops' give, nm
    assert 0.0 < machine.loop_error() < 2e-5


def test_a_path_simulated_in_strides_comes_to_rest_where_the_whole_path_does(truth, design, monkeypatch):
    """MuJoCo takes a path's samples a leg-millimetre apart and its last 100 ms each; the realistic machine (payload,
    compliance, joints, heat) settles where the sample-by-sample simulation of the same path settles, and it takes
    the same machine time (the settle checks, 10 ms apart, end alike)."""
    imperfections = Profile.load("precision").resolve(3)
    targets = inverse_kinematics(design, sample_poses(design, 4, rng=2, margin=5.0))
    path = np.vstack([targets[:2], targets[2:]])

    class Paths:  # what a recording is told of each move: its samples' poses
        def __init__(self):
            self.poses = []

        def log_path(self, samples, poses):
            self.poses.append(poses)

        def __getattr__(self, name):
            return lambda *args, **kwargs: None

    def rest(tail: int) -> tuple[np.ndarray, float, int, np.ndarray]:
        monkeypatch.setattr(physics, "PATH_TAIL", tail)
        machine = PhysicsMachine(truth, EXACT, rng=0, imperfections=imperfections, recorder=Paths())
        start = machine.steps
        for k in range(0, len(path), 2):
            machine.move_legs(path[k : k + 2], feed_rate=50.0)
        return machine.pose(), machine.time, machine.steps - start, np.vstack(machine.recorder.poses)

    strided, whole = rest(physics.PATH_TAIL), rest(10**9)
    np.testing.assert_allclose(strided[0][3:], whole[0][3:], rtol=0, atol=1e-7)  # mm: the settle's tolerance
    np.testing.assert_allclose(strided[0][:3], whole[0][:3], rtol=0, atol=1e-9)  # rad
    assert strided[1] == pytest.approx(whole[1], abs=1e-12)  # machine time, s
    assert strided[2] < whole[2] / 3  # the point of it
    # the recording shows where the platform was along the path: the servos' lag held, the load's sag not (mm)
    recorded = ~np.isnan(whole[3][:, 0])
    assert np.array_equal(recorded, ~np.isnan(strided[3][:, 0])) and recorded.sum() > 50
    np.testing.assert_allclose(strided[3][recorded, 3:], whole[3][recorded, 3:], rtol=0, atol=0.1)  # 42 µm here


def test_the_strides_keep_every_waypoint_and_the_path_s_end():
    legs = np.column_stack([np.linspace(0.0, 30.0, 300)] * 6)
    samples = PathSamples(np.arange(300) * 1e-3, legs, legs, np.array([99, 299]))
    simulated = physics.strided_samples(np.zeros(6), samples, stride=1.0, tail=20)
    assert {99, *range(280, 300)} <= set(simulated) and np.all(np.diff(simulated) > 0)
    assert np.max(np.diff(legs[np.r_[0, simulated], 0])) <= 1.0 + 0.1 + 1e-12  # a stride and one sample's step
    assert len(simulated) < 60


def test_same_seed_gives_a_bit_identical_run(truth, design):
    def run(seed):
        machine = PhysicsMachine(truth, HardwareOptions(), rng=seed)
        machine.set_table(0.0, (0.0, 0.0))
        readings = []
        for target in inverse_kinematics(
            design, sample_poses(design, 3, rng=1, half_widths=(0.02, 0.02, 0.1, 40, 40, 3))
        ):
            machine.move_legs(target[None])
            readings.append(np.r_[machine.read_encoders(), machine.read_indicators().values, machine.pose()])
        return np.array(readings)

    np.testing.assert_array_equal(run(7), run(7))
    assert not np.array_equal(run(7)[:, 6], run(8)[:, 6])  # the indicator noise follows the seed


@pytest.mark.parametrize("kind", [KinematicTwin, PhysicsMachine], ids=["twin", "physics"])
def test_recording_reads_back(truth, design, tmp_path, kind):
    path = tmp_path / "run.rrd"
    readings = []
    with kind(truth, HardwareOptions(), rng=3, recorder=Recorder(path, recording_id="test")) as machine:
        machine.set_table(0.0, (0.0, 0.0))
        targets = inverse_kinematics(design, sample_poses(design, 3, rng=2, half_widths=(0.02, 0.02, 0.1, 40, 40, 3)))
        for target in targets:
            machine.move_legs(np.array([np.zeros(6), target]))
            readings.append(machine.read_indicators().values[0])
            machine.log_event("configuration reached")
        logged = machine.recorder.samples_logged
    reader = RrdReader(path)
    entities = set(reader.store().schema().entity_paths())
    expected = {
        "/world/base",
        "/world/platform",
        "/world/platform/joints",
        "/world/table/surface",
        "/world/legs",
        "/encoders",
        "/indicators/probe",
        "/events",
        "/pose/position",
        "/pose/orientation",
    }
    assert expected <= entities
    legs = entity_rows(path, "world/legs", "Scalars:scalars")
    assert len(legs.times) == logged > 0 and legs.values.shape == (logged, 12)
    assert entity_rows(path, "indicators/probe", "Scalars:scalars").values[:, 0].tolist() == readings


def test_true_machines_are_seeded_and_within_the_paper_errors(design):
    first, again, other = (
        draw_true_machine(design, 1),
        draw_true_machine(design, 1),
        draw_true_machine(design, 2),
    )
    assert first == again and first != other
    error = first.parameters() - design.parameters()
    assert np.abs(error[:6]).max() <= 5.0 and np.abs(error[6:]).max() <= 3.0
    np.testing.assert_array_equal(first.indicator_balls, design.indicator_balls)


def test_model_follows_the_true_geometry(truth):
    model = build_model(truth)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_forward(model, data)
    probe = data.site_xpos[model.site("probe_ball").id] * 1e3
    np.testing.assert_allclose(probe, point_positions(truth.home_pose, truth.probe_ball), atol=1e-9)
    assert C1.observables(truth, truth.home_pose)[0] == pytest.approx(probe[2], abs=1e-9)
    base = np.array([data.site_xpos[model.site(f"leg{i}_base").id] for i in range(1, 7)]) * 1e3
    np.testing.assert_allclose(base, truth.base_joints_world, atol=1e-9)


# ---------------------------------------------------------------------- truths that assemble, paths followed
SEED_THAT_CRASHED = 2314966641  # its first draw cannot reach design configuration 103 of C1 3 × 60


@pytest.fixture(scope="module")
def c1_design(design):
    return cached_design(design, "C1", 3, 60)


@pytest.mark.slow
def test_drawn_truths_assemble_over_the_design_and_keep_their_seed(design, c1_design):
    """120 draws: every truth reaches every design configuration; good first draws are kept."""
    seeds = [SEED_THAT_CRASHED, *np.random.default_rng(99).integers(0, 2**32, 119).tolist()]
    redrawn = []
    for seed in seeds:
        truth = draw_true_machine(design, seed, workspace=c1_design.poses)
        # independent of the drawing's own check: Newton from each commanded pose converges
        result = forward_kinematics(truth, c1_design.dq, guess=c1_design.poses, check_stroke=False)
        assert result.success, f"seed {seed}: {result.message}"
        first = design.perturbed(seed, 5.0, 3.0, name=truth.name)
        if truth != first:
            redrawn.append(seed)
            assert not forward_kinematics(first, c1_design.dq, guess=c1_design.poses, check_stroke=False).success
    assert SEED_THAT_CRASHED in redrawn and len(redrawn) < 10  # a truth that assembled stays the same


def test_the_twin_follows_the_path_it_is_moved_along(design):
    """Long moves: the twin's pose is the one reached by following the legs' path, step by step."""
    truth = design.perturbed(3, 5.0, 3.0, name="truth")
    twin = KinematicTwin(truth, EXACT, rng=0)
    poses = sample_poses(design, 6, rng=5, half_widths=(0.3, 0.3, 0.4, 200.0, 200.0, 150.0), margin=10.0)
    for target in inverse_kinematics(design, poses):
        start_pose, start_legs = twin.pose(), twin.read_encoders()
        twin.move_legs(target[None])
        fine = np.linspace(start_legs, target, 4001)[1:]
        np.testing.assert_allclose(twin.pose(), follow_path(truth, fine, start_pose).poses[-1], atol=1e-9)


def test_the_seed_that_crashed_the_twin_now_skips_what_its_machine_cannot_reach(design, c1_design, tmp_path):
    """Its first draw cannot reach one configuration of plane 1: the move is refused, the plane goes on."""
    truth = design.perturbed(SEED_THAT_CRASHED, 5.0, 3.0, name="edge")
    plane_1 = c1_design.plane_of == 1
    only = type(c1_design)(
        **{
            **c1_design.__dict__,
            "plane_of": c1_design.plane_of[plane_1],
            "poses": c1_design.poses[plane_1],
            "dq": c1_design.dq[plane_1],
        }
    )
    twin = KinematicTwin(truth, HardwareOptions(), rng=SEED_THAT_CRASHED)
    with MeasurementWriter(tmp_path / "m.csv", 1) as writer:
        result = run_procedure(twin, only, writer)
    assert len(result.outcomes) == 60 and result.accepted >= 50
    unreachable = [o for o in result.outcomes if "cannot assemble" in o.reason]
    assert unreachable and all(not o.accepted for o in unreachable)


@pytest.mark.parametrize("kind", [KinematicTwin, PhysicsMachine], ids=["twin", "physics"])
def test_legs_that_cannot_close_are_refused_and_nothing_moves(design, kind):
    machine = kind(design, EXACT, rng=0)
    with pytest.raises(MoveRefused, match="cannot assemble"):
        machine.move_legs(np.array([[140.0, -140.0, 140.0, -140.0, 140.0, -140.0]]))
    np.testing.assert_array_equal(machine.read_encoders(), 0.0)
    np.testing.assert_allclose(machine.pose(), design.home_pose, atol=1e-6)


def test_an_unstable_simulation_is_an_error_not_a_log_file(truth, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the working directory
    machine = PhysicsMachine(truth, EXACT, rng=0)
    machine.model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER  # diverges with the stiff servos
    with pytest.raises(SimulationUnstable, match="went unstable"):
        machine.move_legs(np.full((1, 6), 5.0))
    assert machine.warnings()  # counted over every rollout, not only the last chunk
    stable = PhysicsMachine(truth, EXACT, rng=0)
    stable.move_legs(np.full((1, 6), 5.0))
    assert stable.warnings() == {}
    model = build_model(truth)
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    with pytest.raises(ValueError, match="integrator='discrete'"):
        check_stable_settings(model)


def test_replay_finds_the_viewer_of_hexcals_own_environment(monkeypatch):
    import sys
    from pathlib import Path

    from testbed.lab.replay import viewer

    beside = Path(sys.executable).parent / "rerun"
    if not beside.is_file():
        pytest.skip("rerun's viewer is not installed beside this Python")
    monkeypatch.setenv("PATH", "")  # a venv that is not activated
    assert viewer() == str(beside)
