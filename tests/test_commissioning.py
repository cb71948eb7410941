"""Virtual commissioning end to end: procedure, measurement files, identification, validation, report."""

from __future__ import annotations

import csv
import dataclasses
import json
import re
import subprocess

import numpy as np
import pytest

pytest.importorskip("mujoco")

from conftest import STORED_RUNS, assert_same_results
from rerun.chunk import RrdReader
from scipy.spatial.transform import Rotation

from calib import C3, Geometry, forward_kinematics, inverse_kinematics, point_positions
from calib.acquisition.measurements import MeasurementError, MeasurementWriter, read_measurements
from calib.cli import EXIT_REFUSED, EXIT_USER_ERROR, main
from calib.design import cached_design
from calib.design.folder import save_design
from calib.estimation.identification import identify
from calib.run.procedure import ProcedureSettings, run_procedure
from calib.setup.budget import ErrorBudget
from testbed import HardwareOptions, KinematicTwin, draw_true_machine
from testbed.lab.commission import CommissionSettings, recording_id, run_commissioning
from testbed.lab.evaluation import express_in_gauge, frame_map, tool_point_errors, with_extending_lag
from testbed.lab.replay import entity_rows, static_rows, viewer

#: Today's virtual machine before profiles: point joints, exact screws, 5 µm of backlash (the ideal profile + it).
#: The paper's machine as e1cae5a's runs declared it: its sensing's P3 screws and ±0.5 K/h shop (a virtual run now
#: declares its profile's class: the ideal one's exact screws, no heat).
TODAY = {"profile": "ideal", "backlash": 5e-3, "lead_ppm": 40.0, "lead_periodic": 6e-3, "thermal_drift": 5e-3}


def _commission(tmp_path_factory, name, **settings):
    folder = tmp_path_factory.mktemp(name)
    return run_commissioning(CommissionSettings(**settings), folder)


def _truth_errors(result):
    ident = result.identification
    truth = express_in_gauge(result.truth, result.design.machine, ident.gauge)
    return ident.values - truth.parameters(ident.parameters)


@pytest.mark.slow
@pytest.mark.parametrize("constraint", ["C1", "C3"])
def test_ideal_twin_recovers_the_truth_to_0_01_um(tmp_path_factory, constraint):
    result = _commission(
        tmp_path_factory,
        f"ideal-twin-{constraint}",
        constraint=constraint,
        physics=False,
        ideal=True,
        recording=False,
        seed=3,
    )
    assert result.identification.success, result.identification.message
    assert np.abs(_truth_errors(result)).max() <= 1e-5  # mm = 0.01 µm
    assert result.summary["max_param_error_um"] <= 0.01
    assert set(result.identification.gauge) == {"W_B1x", "W_B1y", "W_B1z", "B2y"}


@pytest.mark.slow
def test_ideal_physics_within_2_um_and_3_sigma(tmp_path_factory):
    result = _commission(
        tmp_path_factory, "ideal-physics", constraint="C1", ideal=True, per_plane=30, recording=False, seed=4
    )
    ident = result.identification
    assert ident.success, ident.message
    errors = _truth_errors(result)
    assert np.abs(errors).max() <= 2e-3
    assert np.all(np.abs(errors) <= 3 * ident.standard_errors)  # σ from the testbed's model floor


STRUCTURAL_GAUGE = ("W_B1x", "W_B1y", "W_B1z", "B2y")


def test_the_volume_check_sees_the_truth_exact_and_the_design_off(design):
    truth = draw_true_machine(design, 9)
    in_gauge = express_in_gauge(truth, design, STRUCTURAL_GAUGE)
    R, t = frame_map(truth, in_gauge)
    np.testing.assert_allclose(R @ truth.base_joints_world.T + t[:, None], in_gauge.base_joints_world.T, atol=1e-9)
    assert abs(np.degrees(np.arctan2(R[1, 0], R[0, 0]))) > 1e-4  # a real turn about Z_W to undo
    exact = HardwareOptions.ideal()
    # the truth seen in the gauge's frame commands the true machine exactly: nothing left but rounding
    same = tool_point_errors(KinematicTwin(truth, exact, rng=0), truth, in_gauge, in_gauge)
    assert len(same.poses) > 50 and np.abs(same.errors).max() < 1e-8
    summary = tool_point_errors(KinematicTwin(truth, exact, rng=0), truth, in_gauge, design).summary()
    assert summary.norm_um > 1000.0 and summary.poses > 50  # the design is mm off
    assert set(summary.to_dict()) == {"x", "y", "z", "norm", "rms", "poses"}  # summary.json's keys


@pytest.fixture(scope="module")
def default_runs(tmp_path_factory):
    """Runs of the paper's machine (physics, its sensing, point joints, exact screws, 5 µm backlash), C1 and C3.

    Both on the same true machine.
    """
    # C3 on the paper's design (3 planes × 20; its default is 5 × 12): its honest statement over the tilted
    # working volume is ~150 µm (conventions §11);
    # C1's, at use with the paper's sensing declared (P3 screws, 5 µm of play either way, an hour), ≈ 64 µm: here
    # each calibration is held to the paper's own checks, so their tolerances are relaxed
    tolerance = {"C1": 100e-3, "C3": 1.0}
    return {
        constraint: _commission(
            tmp_path_factory,
            f"default-{constraint}",
            constraint=constraint,
            seed=21,
            tolerance=tolerance[constraint],
            **({"planes": 3, "per_plane": 20} if constraint == "C3" else {}),
            **TODAY,
        )
        for constraint in ("C1", "C3")
    }


@pytest.mark.parametrize("constraint", ["C1", "C3"])
def test_default_run_meets_the_paper_and_its_own_predictions(default_runs, constraint):
    result = default_runs[constraint]
    s = result.summary
    assert s["converged"], s["message"]
    assert s["validation_calibrated_pv_um"] <= 20.0
    assert s["validation_design_pv_um"] >= 300.0  # the design model is off by a large fraction of a mm
    assert s["validation_design_pv_um"] >= 50 * s["validation_calibrated_pv_um"]
    assert s["displacement_improvement"] >= 10.0
    assert s["displacement_true_over_predicted"] <= 3.0  # within 3 predicted σ
    assert s["max_param_error_sigma"] <= 3.0
    assert s["configurations_accepted"] >= 0.9 * s["configurations_planned"]
    for name in (
        "report.md",
        "summary.json",
        "measurements.csv",
        "calibrated.toml",
        "truth.toml",
        "settings.json",
        "run.rrd",
        "validation.png",
        "convergence.png",
        "accuracy-map.png",
        "parameter-errors.png",
        "design/design.toml",
    ):
        assert (result.folder / name).exists(), name
    summary = json.loads((result.folder / "summary.json").read_text())
    for key in (
        "converged",
        "rank",
        "q_off_error_um",
        "max_param_error_um",
        "max_param_error_sigma",
        "displacement_error_um",
        "validation_design_pv_um",
        "validation_calibrated_pv_um",
        "configurations_accepted",
        "wall_s",
    ):
        assert key in summary
    assert len(summary["q_off_error_um"]) == 6


def test_the_physics_run_measures_what_e1cae5a_measured(default_runs):
    """The default physics run, made faster since (issue 25), against the same run stored from e1cae5a: the same
    measuring within 1e-9. Its fit follows the error model, whose table field is Matérn's since (conventions §17)."""
    stored, folder = STORED_RUNS / "e1cae5a-physics-c1-seed21-today", default_runs["C1"].folder
    assert_same_results(stored, folder, 1e-9)


@pytest.mark.slow
def test_the_plate_set_up_is_the_c1_run(tmp_path, capsys):
    """``--setup plate`` is ``--constraint C1``: the README's first run (stored from e1cae5a), its measuring cell for
    cell (its fit and statement follow the declaration, changed by issue 27)."""
    out = tmp_path / "plate"
    run = ["commission", "--twin", "--no-recording", "--setup", "plate", "--tolerance-um", "80", "--out", str(out)]
    assert main(run) == 0
    assert_same_results(STORED_RUNS / "e1cae5a-twin-c1-seed0", out)
    assert json.loads((out / "settings.json").read_text())["setup"] is None  # said one way: the plate's run
    # the three-indicator plate is C3's run; a set-up name and a constraint that disagree are refused, naming both
    assert CommissionSettings(setup="plate-3", physics=False) == CommissionSettings(constraint="C3", physics=False)
    code = main(["commission", "--twin", "--setup", "plate", "--constraint", "C3", "--out", str(tmp_path / "x")])
    assert code == EXIT_USER_ERROR
    assert "--setup plate is --constraint C1, not --constraint C3" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    assert main(["setup", "plate-3"]) == EXIT_USER_ERROR  # not a set-up of references: C3's run, said so
    assert "hexcal observe --constraint C3" in capsys.readouterr().err


def test_c1_and_c3_agree(default_runs):
    """The paper's Fig. 9b made statistical: same true machine, two sensing set-ups."""
    c1, c3 = default_runs["C1"].identification, default_runs["C3"].identification
    common = [n for n in c3.parameters if n in c1.parameters]
    assert len(common) == 32
    a = np.array([c1.values[c1.parameters.index(n)] for n in common])
    b = np.array([c3.values[c3.parameters.index(n)] for n in common])
    sa = np.array([c1.standard_errors[c1.parameters.index(n)] for n in common])
    sb = np.array([c3.standard_errors[c3.parameters.index(n)] for n in common])
    assert np.all(np.abs(a - b) <= 3 * np.hypot(sa, sb))
    # predicted heights of one platform point over the table, relative to home, for the same commands,
    # where both set-ups measured: the fixture's three balls, 150 mm from the platform centre, keep the
    # platform within about ±80 mm of home on a 500 mm table
    design = default_runs["C1"].design.machine
    point = design.probe_ball
    grid = np.array([[x, y, 0.0] for x in np.linspace(-80, 80, 5) for y in np.linspace(-80, 80, 5)])
    poses = np.column_stack([np.zeros((len(grid), 3)), grid - point])
    commands = inverse_kinematics(design, np.vstack([design.home_pose, poses]))

    def heights(model):
        reached = forward_kinematics(model, commands, check_stroke=False).poses
        z = point_positions(reached, point)[:, 2]
        return z[1:] - z[0]

    assert np.abs(heights(c1.geometry) - heights(c3.geometry)).max() <= 5e-3


def test_identify_cli_recovers_the_machine_and_refuses_deficient_data(tmp_path, capsys):
    design = Geometry.load("pmc-design")
    truth = draw_true_machine(design, 9)
    machine = KinematicTwin(truth, HardwareOptions.ideal(), rng=9)
    plan = cached_design(design, "C3", 3, 12)
    data = tmp_path / "measurements.csv"
    with MeasurementWriter(data, 3) as writer:
        run_procedure(machine, plan, writer)
    out = tmp_path / "calibrated.toml"
    code = main(
        [
            "identify",
            "--machine",
            "pmc-design",
            "--data",
            str(data),
            "--out",
            str(out),
            "--json",
            "--indicator-noise",
            "0",
            "--indicator-resolution",
            "0",
            "--flatness",
            "0",
            "--lost-motion",
            "0",
            "--lead-ppm",
            "0",
            "--lead-periodic-um",
            "0",
        ]
    )
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["converged"] and report["rank"] == 32
    for key in ("gauge", "residual_rms_um", "values", "standard_errors_um"):
        assert key in report
    calibrated = Geometry.load(out)
    in_gauge = express_in_gauge(truth, design, report["gauge"])
    names = [n for n in C3.parameter_names if n not in report["gauge"]]
    np.testing.assert_allclose(calibrated.parameters(names), in_gauge.parameters(names), atol=1e-6)

    # a single plane of a few configurations: not every parameter outside the gauge is identifiable
    rows = list(csv.reader(data.open()))
    deficient = tmp_path / "deficient.csv"
    with deficient.open("w", newline="") as stream:
        csv.writer(stream).writerows([rows[0], *[r for r in rows[1:] if r[0] == "0"][:5]])
    refused = tmp_path / "refused.toml"
    assert (
        main(["identify", "--machine", "pmc-design", "--data", str(deficient), "--out", str(refused)]) == EXIT_REFUSED
    )
    captured = capsys.readouterr()
    assert "rank-deficient" in captured.out and "cannot identify every parameter" in captured.err
    assert not refused.exists()


HEADER = "plane,config,dq1,dq2,dq3,dq4,dq5,dq6,ind1"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("plane,config,dq1,dq2,dq3,dq4,dq5,ind1\n0,0,0,0,0,0,0,12\n", "expected the columns"),
        (f"{HEADER}\n0,0,0,0,0,0,0,0,twelve\n0,1,0,0,0,0,0,0,12\n", "expected a number, got 'twelve'"),
        (f"{HEADER}\n0,0,0,0,0,0,0,0,nan\n0,1,0,0,0,0,0,0,12\n", "expected a finite number"),
        (f"{HEADER}\n0,0,0,0,0,0,0,0,12\n1,0,0,0,0,0,0,0,12\n", "single row"),
        (f"{HEADER}\n0,0,0,0,0,0,0,0,12\n0,1,0,0,0,0,0,0,26\n", "outside the indicator travel"),
        (f"{HEADER}\n0,0,0,0,0,0,0,0,12\n0,1,0,0,0,0,0,170,12\n", "outside the stroke"),
        ("", "empty file"),
    ],
)
def test_bad_measurement_files_write_nothing(tmp_path, capsys, text, message):
    data = tmp_path / "bad.csv"
    data.write_text(text)
    out = tmp_path / "calibrated.toml"
    assert main(["identify", "--machine", "pmc-design", "--data", str(data), "--out", str(out)]) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()
    with pytest.raises(MeasurementError, match=message):
        identify(Geometry.load("pmc-design"), read_measurements(data))


class _Interrupting(KinematicTwin):
    def __init__(self, *args, after: int, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.after = after

    def move_legs(self, path, feed_rate=100.0):
        self.after -= 1
        if self.after < 0:
            raise KeyboardInterrupt
        return super().move_legs(path, feed_rate)


def test_interrupted_run_keeps_every_accepted_row(tmp_path):
    design = Geometry.load("pmc-design")
    machine = _Interrupting(draw_true_machine(design, 1), HardwareOptions(), rng=1, after=40)
    data = tmp_path / "measurements.csv"
    with pytest.raises(KeyboardInterrupt), MeasurementWriter(data, 3) as writer:
        run_procedure(machine, cached_design(design, "C3", 3, 12), writer)
    kept = read_measurements(data)
    assert 3 <= len(kept) < 36
    assert kept.directions is not None and np.all(np.abs(kept.directions) == 1)


def test_unreachable_configurations_are_skipped_not_fatal(tmp_path):
    design = Geometry.load("pmc-design")
    plan = cached_design(design, "C3", 3, 12)
    poses = plan.poses.copy()
    poses[3, 5] -= 400.0  # far below the workspace
    broken = type(plan)(**{**plan.__dict__, "poses": poses, "dq": inverse_kinematics(design, poses)})
    machine = KinematicTwin(draw_true_machine(design, 2), HardwareOptions(), rng=2)
    with MeasurementWriter(tmp_path / "m.csv", 3) as writer:
        result = run_procedure(machine, broken, writer, ProcedureSettings())
    assert len(result.skipped) >= 1 and "refused" in result.skipped[0].reason
    assert result.accepted == len(read_measurements(tmp_path / "m.csv"))


def test_generator_rounds_are_reported(default_runs):
    result = default_runs["C3"]
    rounds = result.procedure.rounds()
    assert rounds.size > 0 and rounds.max() <= ProcedureSettings().max_rounds
    histogram = result.summary["correction_rounds"]
    # one entry per accepted configuration beyond the touch-offs, each with its number of rounds
    assert sum(histogram.values()) == result.summary["configurations_accepted"] - len(result.design.planes)
    assert histogram == {str(k): int(np.sum(rounds == k)) for k in np.unique(rounds)}
    assert min(int(k) for k in histogram) >= 1  # a reading never lands in ±2 µm without a correction


def test_replay_without_a_display_prints_the_summary(default_runs, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["replay", str(default_runs["C1"].folder)]) == 0
    out = capsys.readouterr().out
    assert "no display" in out and "/world/legs" in out and "time span" in out
    assert main(["replay", str(default_runs["C1"].folder / "nothing")]) == EXIT_USER_ERROR


def test_the_recording_is_small_optimised_and_replays_truthfully(default_runs):
    path = default_runs["C1"].folder / "run.rrd"
    assert path.stat().st_size <= 12e6
    stats = subprocess.run([viewer(), "rrd", "stats", str(path)], capture_output=True, text=True, timeout=120)
    assert stats.returncode == 0 and "theoretical lower bound" in stats.stdout + stats.stderr
    assert "unoptimized" not in stats.stdout + stats.stderr
    # every logged path sample: the legs drawn from the base joints meet the platform joints at every time
    legs = entity_rows(path, "world/legs", "Arrows3D:vectors")
    extensions = entity_rows(path, "world/legs", "Scalars:scalars")
    assert len(legs.times) == len(extensions.times) > 40_000
    platform = entity_rows(path, "world/platform", "Transform3D:translation")
    turn = entity_rows(path, "world/platform", "Transform3D:quaternion")
    at = np.searchsorted(platform.times, legs.times)
    np.testing.assert_array_equal(platform.times[at], legs.times)
    joints = static_rows(path, "world/platform/joints", "Points3D:positions")
    rotations = Rotation.from_quat(turn.values[at].reshape(-1, 4)).as_matrix()
    platform_joints = np.einsum("nij,kj->nki", rotations, joints) + platform.values[at].reshape(-1, 1, 3)
    tips = static_rows(path, "world/legs", "Arrows3D:origins") + legs.values
    assert np.abs(tips - platform_joints).max() <= 0.01  # mm
    # reading for reading: each measurement row is an encoder reading of the recording, on its configuration
    measured = read_measurements(default_runs["C1"].folder / "measurements.csv")
    encoders = entity_rows(path, "encoders", "Scalars:scalars")
    row = np.searchsorted(encoders.times, measured.time - 1e-6)  # recorded times are whole nanoseconds
    np.testing.assert_allclose(encoders.times[row], measured.time, rtol=0, atol=1e-9)
    np.testing.assert_allclose(encoders.values[row], measured.dq, rtol=1e-12, atol=0)  # the CSV's 12 digits
    np.testing.assert_array_equal(encoders.configurations[row], np.arange(len(measured.time)))
    indicators = entity_rows(path, "indicators/probe", "Scalars:scalars")
    for k, reading in enumerate(measured.readings):  # the accepted reading is one of its configuration's
        logged = indicators.values[indicators.configurations == k]
        assert np.any(np.all(np.isclose(logged, reading, rtol=1e-12, atol=0), axis=1)), k


def test_recording_ids_are_unique_per_run(tmp_path):
    runs = {
        "twin": CommissionSettings(constraint="C3", planes=2, per_plane=6, physics=False, seed=2),
        "C1": CommissionSettings(constraint="C1", planes=2, per_plane=6, physics=False, seed=2),
    }
    ids = {}
    for name, settings in runs.items():
        result = run_commissioning(settings, tmp_path / name, report=False)
        (entry,) = RrdReader(result.folder / "run.rrd").recordings()
        ids[name] = entry.recording_id
    physics = dataclasses.replace(runs["twin"], physics=True)
    assert len({*ids.values(), recording_id(physics, tmp_path / "run.rrd")}) == 3
    assert ids["twin"] == recording_id(runs["twin"], tmp_path / "twin" / "run.rrd")


def test_the_error_model_keeps_systematic_errors_correlated():
    budget = ErrorBudget()
    parts = budget.components()
    assert parts["acceptance band (not in the equations)"] == 0.0
    # the independent height σ is the root sum of squares of its listed parts (µm)
    height_parts = ("indicator noise", "indicator resolution (res/√12)", "model floor")
    assert budget.height_sigma() * 1e3 == pytest.approx(np.sqrt(sum(parts[k] ** 2 for k in height_parts)), rel=1e-12)
    assert budget.table_sigma == pytest.approx(budget.flatness / 4.6)  # conventions §17
    # a leg's backlash, encoder and periodic lead enter through the height's sensitivity to that leg
    sensitivity = np.zeros((1, 1, 6))
    sensitivity[0, 0, 2] = 0.8
    expected = np.hypot(budget.height_sigma(), 0.8 * budget.leg_sigma())
    assert budget.independent_sigmas(sensitivity)[0, 0] == pytest.approx(expected, rel=1e-12)
    # the table's field adds to every reading (its correlation is in the covariance, below)
    marginal = np.sqrt(expected**2 + budget.table_sigma**2)
    assert budget.sigmas(sensitivity)[0, 0] == pytest.approx(marginal, rel=1e-12)
    assert budget.lead_sigma == pytest.approx(budget.lead_ppm / 2 * 1e-6)  # the statement's lead at use
    # the table is the same under every reading: readings at one point share it, far ones do not
    n = 50
    same = budget.covariance(np.repeat(sensitivity, n, axis=0), np.zeros((n, 1, 2)))
    mean_variance = same.sum() / n**2  # of the mean of n readings at one point
    assert mean_variance == pytest.approx(budget.table_sigma**2 + expected**2 / n, rel=1e-9)  # the table never averages
    apart = budget.covariance(np.repeat(sensitivity, 2, axis=0), np.array([[[0.0, 0.0]], [[2000.0, 0.0]]]))
    assert abs(apart[0, 1]) < 1e-4 * apart[0, 0]  # 8 long correlation lengths: Matérn's (1 + √3·8)·e^(−√3·8)


@pytest.mark.slow
@pytest.mark.parametrize("lost_um", [5.0, 20.0])
def test_each_lost_motion_is_estimated_within_3_sigma_on_the_twin(tmp_path, lost_um):
    result = run_commissioning(
        CommissionSettings(physics=False, profile="ideal", backlash=lost_um * 1e-3, recording=False, seed=6),
        tmp_path,
        report=False,
    )
    backlash = result.identification.backlash
    assert set(backlash) == {f"leg{i}" for i in range(1, 7)}
    for leg, (value, sigma) in backlash.items():
        assert abs(value - lost_um * 1e-3) <= 3 * sigma, f"{leg}: {value * 1e3:.2f} ± {sigma * 1e3:.2f} µm"


@pytest.mark.slow
def test_the_unidirectional_approach_turns_backlash_into_an_offset(tmp_path):
    """Every leg's last move extends: one side of the play everywhere, which the leg offsets absorb."""
    lost = 40e-3
    exact_sensing = {"indicator_noise": 0.0, "indicator_resolution": 0.0, "flatness": 0.0, "lead_ppm": 0.0}
    exact_sensing["lead_periodic"] = 0.0
    result = run_commissioning(
        CommissionSettings(
            physics=False,
            profile="ideal",
            backlash=lost,
            approach="unidirectional",
            recording=False,
            seed=6,
            tolerance=1.0,  # the 40 µm of play met at use from either direction is stated: the offsets are the test
            **exact_sensing,
        ),
        tmp_path,
        report=False,
    )
    data = read_measurements(result.folder / "measurements.csv")
    assert np.all(data.directions == 1)  # recorded: every leg last moved extending
    ident = result.identification
    assert ident.success and ident.backlash == {}  # nothing to estimate: the lag is the same everywhere
    names = ident.parameters
    lagged = express_in_gauge(with_extending_lag(result.truth, lost), result.design.machine, ident.gauge)
    plain = express_in_gauge(result.truth, result.design.machine, ident.gauge)
    offsets = [names.index(f"q_off{i}") for i in range(1, 7)]
    # with exact sensing only the encoders' 0.1 µm remains: the offsets are the truth's, short by lost / 2
    sigma = ident.standard_errors[offsets]
    assert sigma.max() < lost / 8  # the test can tell a 10 µm lag from none
    assert np.all(np.abs(ident.values[offsets] - lagged.parameters(names)[offsets]) <= 3 * sigma)
    assert np.all(np.abs(ident.values[offsets] - plain.parameters(names)[offsets]) > 3 * sigma)


# ---------------------------------------------------------------------- resume, provenance
SMALL_RUN = [
    "commission",
    "--twin",
    "--constraint",
    "C3",
    "--planes",
    "3",
    "--per-plane",
    "6",
    "--no-recording",
    "--seed",
    "5",
]


def _keys(data):
    return list(zip(data.plane.tolist(), data.config.tolist(), strict=True))


def test_a_virtual_run_resumes_where_it_stopped(tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    moves = {"left": 30}
    original = KinematicTwin.move_legs

    def interrupted(self, path, feed_rate=100.0):
        moves["left"] -= 1
        if moves["left"] < 0:
            raise KeyboardInterrupt
        return original(self, path, feed_rate)

    monkeypatch.setattr(KinematicTwin, "move_legs", interrupted)
    assert main([*SMALL_RUN, "--out", str(run)]) == 130
    assert f"--out {run} --resume" in capsys.readouterr().err  # how to go on
    first = read_measurements(run / "measurements.csv")
    assert 3 <= len(first) < 18
    truth = (run / "truth.toml").read_text()
    # a power cut while a row was written, and a configuration the first session skipped
    with open(run / "measurements.csv", "a") as stream:
        stream.write("2,4,0.12,3.4")
    done = set(_keys(first))
    skipped = next((p, c) for p in range(3) for c in range(1, 6) if (p, c) not in done)
    with open(run / "outcomes.csv", "a") as stream:
        stream.write(f"{skipped[0]},{skipped[1]},0,0,move refused: a test\r\n")

    monkeypatch.setattr(KinematicTwin, "move_legs", original)
    events: list[str] = []
    original_log = KinematicTwin.log_event

    def logged(self, text, level="INFO"):
        events.append(text)
        return original_log(self, text, level)

    monkeypatch.setattr(KinematicTwin, "log_event", logged)
    assert main(["commission", "--resume", "--out", str(run)]) in (0, EXIT_REFUSED)
    err = capsys.readouterr().err
    assert "cut short" in err and "resuming: " in err
    final = read_measurements(run / "measurements.csv")
    assert _keys(final)[: len(first)] == _keys(first)  # kept, in order, nothing rewritten
    np.testing.assert_array_equal(final.dq[: len(first)], first.dq)
    assert len(set(_keys(final))) == len(final) and skipped not in _keys(final)
    assert (run / "truth.toml").read_text() == truth  # same seed, same truth
    assert json.loads((run / "summary.json").read_text())["configurations_accepted"] == len(final)
    # planes the first session finished get no operator step (table, touch-off) when it resumes
    finished = [p for p in range(3) if all((p, c) in done for c in range(6))]
    procedure = events[: next(k for k, text in enumerate(events) if text.startswith("validation line"))]
    visited = {int(m.group(1)) for m in (re.match(r"plane (\d+): table at", t) for t in procedure) if m}
    assert finished and visited and not visited & set(finished)


def test_resuming_with_other_settings_is_an_error_naming_both(tmp_path, capsys):
    run = tmp_path / "run"
    assert main([*SMALL_RUN, "--out", str(run), "--json"]) in (0, EXIT_REFUSED)
    printed = json.loads(capsys.readouterr().out)  # --json: the run's summary.json, and nothing else on stdout
    assert printed == json.loads((run / "summary.json").read_text())
    before = (run / "measurements.csv").read_bytes()
    assert main(["commission", "--resume", "--out", str(run), "--seed", "6"]) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert "--seed 6 against 5" in err and "settings.json" in err
    assert (run / "measurements.csv").read_bytes() == before


def test_a_design_fixes_its_settings_and_the_run_records_what_ran(tmp_path, capsys):
    plan = cached_design(Geometry.load("pmc-design"), "C3", 2, 6)
    folder = save_design(plan, tmp_path / "design")
    out = tmp_path / "run"
    code = main(
        ["commission", "--twin", "--design", str(folder), "--planes", "1", "--per-plane", "7", "--out", str(out)]
    )
    err = capsys.readouterr().err
    assert code == EXIT_USER_ERROR and "--planes 1 against 2" in err and "--per-plane 7 against 6" in err
    assert not out.exists()
    code = main(["commission", "--twin", "--design", str(folder), "--no-recording", "--out", str(out)])
    assert code in (0, EXIT_REFUSED)
    settings = json.loads((out / "settings.json").read_text())
    assert (settings["constraint"], settings["planes"], settings["per_plane"]) == ("C3", 2, 6)
    recorded = out / "design"
    for name in ("design.toml", "configurations.csv", "machine.toml", "history.csv"):
        assert (recorded / name).read_bytes() == (folder / name).read_bytes(), name


def test_a_run_s_design_is_the_same_from_the_cache_or_computed(tmp_path, monkeypatch):
    monkeypatch.setenv("HEXCAL_CACHE", str(tmp_path / "fresh-cache"))
    settings = CommissionSettings(constraint="C3", planes=2, per_plane=6, physics=False, recording=False, seed=2)
    computed = run_commissioning(settings, tmp_path / "computed", report=False).folder / "design"
    cached = run_commissioning(settings, tmp_path / "cached", report=False).folder / "design"
    names = sorted(p.name for p in computed.iterdir())
    assert names == sorted(p.name for p in cached.iterdir()) and "history.csv" in names
    for name in names:
        assert (computed / name).read_bytes() == (cached / name).read_bytes(), name
    assert "fixed by the user" not in (cached / "design.toml").read_text()


# ---------------------------------------------------------------------- quiet acceptances
def test_duplicated_rows_are_an_error_naming_them(tmp_path):
    data = tmp_path / "dup.csv"
    data.write_text(f"{HEADER}\n0,0,0,0,0,0,0,0,12\n0,1,0,0,0,0,0,1,12\n0,1,0,0,0,0,0,2,12\n")
    with pytest.raises(MeasurementError, match=r"rows 2 and 3 \(plane 0, config 1\)"):
        read_measurements(data)


@pytest.fixture(scope="module")
def twin_measurements(tmp_path_factory):
    """A C3 file of the paper's sensing, measured on the twin (3 planes × 12)."""
    design = Geometry.load("pmc-design")
    machine = KinematicTwin(draw_true_machine(design, 9), HardwareOptions(), rng=9)
    path = tmp_path_factory.mktemp("twin-data") / "measurements.csv"
    with MeasurementWriter(path, 3) as writer:
        run_procedure(machine, cached_design(design, "C3", 3, 12), writer)
    return path


def test_one_bad_reading_is_named_when_the_fit_is_refused(twin_measurements, tmp_path):
    rows = twin_measurements.read_text().splitlines()
    fields = rows[17].split(",")
    fields[8] = repr(float(fields[8]) + 0.2)  # ind1 of data row 17: a 200 µm typo
    rows[17] = ",".join(fields)
    bad = tmp_path / "one-bad.csv"
    bad.write_text("\n".join(rows) + "\n")
    result = identify(Geometry.load("pmc-design"), read_measurements(bad))
    assert result.status.label == "model-inadequate"
    assert "largest normalised residuals: row 17 (plane" in result.message


def test_a_file_without_directions_says_backlash_is_not_modelled(twin_measurements, tmp_path, capsys):
    rows = [",".join(row.split(",")[:11]) for row in twin_measurements.read_text().splitlines()]
    plain = tmp_path / "plain.csv"
    plain.write_text("\n".join(rows) + "\n")
    out = tmp_path / "calibrated.toml"
    main(["identify", "--machine", "pmc-design", "--data", str(plain), "--out", str(out)])
    err = capsys.readouterr().err
    assert "hexcal: warning:" in err and "no dir1..dir6 columns" in err and "backlash is not modelled" in err
    result = identify(Geometry.load("pmc-design"), read_measurements(plain))
    assert any("backlash is not modelled" in w for w in result.warnings)


def test_a_report_is_rebuilt_from_its_run_folder_alone(default_runs, tmp_path, capsys):
    """Delete report.md and the plots; `hexcal report` makes them again from the files the run kept."""
    import shutil

    from calib.run.layout import PLOTS

    original = default_runs["C1"].folder
    copy = tmp_path / "run"
    shutil.copytree(original, copy)
    for name in ("report.md", *PLOTS):
        (copy / name).unlink(missing_ok=True)
    assert main(["report", str(copy)]) == 0
    assert "report written" in capsys.readouterr().out

    def lines(folder):
        text = (folder / "report.md").read_text().replace(str(folder), "RUN")  # next steps name the folder
        return [line for line in text.splitlines() if not re.search(r"\d \s?s\.|\d s\b", line)]

    assert lines(copy) == lines(original)
    for name in PLOTS:
        if (original / name).exists():
            assert (copy / name).read_bytes() == (original / name).read_bytes(), name
    assert (copy / "accuracy-map.png").exists() and (copy / "parameter-errors.png").exists()
    # the summary the report read is the run's record, with today's keys
    summary = json.loads((copy / "summary.json").read_text())
    assert {"residual_rms_um", "budget_rms_um", "displacement_error_um", "q_off_error_um", "wall_split_s"} <= set(
        summary
    )


@pytest.mark.slow
def test_hexcal_design_reads_the_design_a_run_searched_and_searches_what_differs(tmp_path, monkeypatch, design):
    """`hexcal design` computes through the user's cache: the inputs of a run's design give its folder, read back
    (no search); another plane, free vector, set-up or seed is another key, searched."""
    import calib.design.cache as cache

    monkeypatch.setenv("HEXCAL_CACHE", str(tmp_path / "cache"))
    searches = []
    search = cache.design_configurations
    monkeypatch.setattr(cache, "design_configurations", lambda *a, **k: searches.append(k) or search(*a, **k))
    run_design = cached_design(design, "C3", 1, 6)  # what a run asks for
    argv = ["design", "--constraint", "C3", "--planes", "1", "--per-plane", "6", "--out"]
    assert main([*argv, str(tmp_path / "same")]) == 0
    assert len(searches) == 1  # the run's search alone
    for name in ("configurations.csv", "history.csv", "design.toml"):
        assert (tmp_path / "same" / name).read_bytes() == (run_design.folder / name).read_bytes(), name
    for other in (["--heights", "10"], ["--free", "px,py"], ["--table-size", "400"], ["--seed", "1"]):
        assert main([*argv, str(tmp_path / other[1].replace(",", "")), *other]) == 0
    assert len(searches) == 5  # each difference searched
    assert searches[2]["free"] == ["px", "py"] and searches[3]["setup"].table_size == (400.0, 400.0)
    keys = {path.name for path in cache.cache_dir().iterdir() if path.is_dir()}
    assert len(keys) == 5 and cache.design_key(design, "C3", 1, 6, 0) in keys  # the run's key is as it was


def test_two_runs_asking_for_one_design_at_once_search_it_once(tmp_path, monkeypatch, design):
    """The second waits on the first's search (the cache's lock) and reads what it saved."""
    import threading

    import calib.design.cache as cache

    monkeypatch.setenv("HEXCAL_CACHE", str(tmp_path / "cache"))
    settings = (design, "C3", 1, 6)
    searched = cache.design_configurations(design, C3, cache.default_planes(C3, 1), 6, rng=0)
    folder = cache.cache_dir() / cache.design_key(*settings, 0)
    searches, checked = [], threading.Event()
    found_nothing = cache._cached

    def first_check(path):
        found = found_nothing(path)
        checked.set()  # the second run has looked and found nothing: it now waits on the lock
        return found

    monkeypatch.setattr(cache, "_cached", first_check)
    monkeypatch.setattr(cache, "design_configurations", lambda *a, **k: searches.append(a) or searched)
    result = {}
    with cache.searching(folder):  # the first run, searching
        second = threading.Thread(target=lambda: result.setdefault("design", cache.cached_design(*settings)))
        second.start()
        assert checked.wait(60)
        save_design(searched, folder, plot=False)  # the first run's search done and saved, the lock still held
    second.join(60)
    assert not second.is_alive() and not searches, "the waiting run searched the design again"
    np.testing.assert_array_equal(result["design"].dq, searched.dq)
