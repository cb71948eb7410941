"""The ballbar: ISO 230-4 evaluation, the virtual instrument, its traces as files, validate --ballbar."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from calib import Geometry, point_positions
from calib.checks.ballbar import (
    PLANES,
    BallbarTrace,
    circle_angles,
    circle_poses,
    evaluate_trace,
    predicted_trace,
    read_trace,
)
from calib.checks.ballbar_plan import (
    PLAN_FILE,
    BallbarPlan,
    BallbarStatus,
    Statement,
    check_traces,
    circle_statistics,
    plan_ballbar,
    predicted_traces,
)
from calib.cli import EXIT_OK, EXIT_REFUSED, EXIT_USER_ERROR, main
from calib.errors import HexcalError
from calib.estimation.use import UseConditions
from calib.machine.rotation import rotation_matrix
from calib.machine.workspace import Workspace
from calib.run.record import IDENTIFICATION_FILE, identification_from_dict, load_identification
from calib.setup.budget import ErrorBudget
from testbed import HardwareOptions, KinematicTwin, draw_true_machine
from testbed.imperfections import Imperfections, LeadError
from testbed.lab.ballbar import VirtualBallbar, run_circle, run_plan
from testbed.lab.commission import CommissionSettings, run_commissioning, virtual_machine
from testbed.lab.evaluation import commanding_model
from testbed.profiles import Profile


def _circle(deviations: np.ndarray, angles: np.ndarray, plane: str = "xy") -> BallbarTrace:
    return BallbarTrace(plane, 100.0, np.zeros(3), "ccw", 1000.0, "pmc-design", angles, deviations)


def test_the_evaluation_finds_centre_radius_scale_and_squareness_of_a_known_path():
    """An exact distorted circle: u' = (1+εa)u + αv, v' = (1+εb)v, about a centre off by (e1, e2)."""
    radius, (ea, eb, alpha), offset = 100.0, (30e-6, -10e-6, 25e-6), np.array([0.012, -0.007])
    angles = circle_angles("ccw", 720)
    u, v = radius * np.cos(angles), radius * np.sin(angles)
    path = np.column_stack([(1 + ea) * u + alpha * v, (1 + eb) * v])
    deviations = np.linalg.norm(path - offset, axis=1) - radius  # the bar's ball at the offset centre
    result = evaluate_trace(_circle(deviations, angles))
    assert result.scale_mismatch_ppm == pytest.approx((ea - eb) * 1e6, rel=0.01)
    assert result.squareness_urad == pytest.approx(alpha * 1e6, rel=0.01)
    assert np.allclose(result.centre_offset_um, -offset * 1e3, rtol=0.01)
    assert result.radius_error_um == pytest.approx(radius * (ea + eb) / 2 * 1e3, abs=0.01)
    # G of an ellipse is its radial span: R·sqrt(((εa−εb)/2)² + (α/2)²)·2
    expected = 2 * radius * np.hypot((ea - eb) / 2, alpha / 2) * 1e3
    assert result.circular_deviation_um == pytest.approx(expected, rel=0.02)
    assert result.local_um < 0.01
    # a reversal spike is local: it shows there and not in the ellipse
    spiked = deviations.copy()
    spiked[180:184] += 2e-3
    assert evaluate_trace(_circle(spiked, angles)).local_um > 1.5


def test_traces_round_trip_as_files_and_malformed_files_are_named(tmp_path):
    angles = circle_angles("cw", 36)
    deviations = 1e-3 * np.sin(3 * angles)
    deviations[5] = np.nan  # over range
    trace = BallbarTrace("zx", 150.0, np.array([1.0, 2.0, 3.0]), "cw", 500.0, "pmc-design", angles, deviations)
    path = trace.save(tmp_path / "zx.csv")
    back = read_trace(path)
    assert (back.plane, back.radius, back.direction, back.feed, back.model) == ("zx", 150.0, "cw", 500.0, "pmc-design")
    assert np.allclose(back.centre, trace.centre) and np.allclose(back.angles, angles, atol=1e-8)
    assert np.array_equal(back.over_range, trace.over_range)
    assert np.allclose(back.deviations[~back.over_range], deviations[~trace.over_range], atol=1e-7)
    assert evaluate_trace(back) is None  # over range: no G
    text = path.read_text()
    broken = {
        "no-plane.csv": text.replace("# plane: zx\n", ""),
        "bad-row.csv": "\n".join([*text.splitlines()[:8], "ten,1.0", *text.splitlines()[9:]]),
        "bad-columns.csv": text.replace("angle_deg,deviation_um", "angle,radius"),
        "bad-plane.csv": text.replace("# plane: zx", "# plane: xz"),
        "short.csv": "\n".join(text.splitlines()[:10]),
    }
    for name, content in broken.items():
        (tmp_path / name).write_text(content)
        with pytest.raises(HexcalError, match=name):
            read_trace(tmp_path / name)


def test_the_virtual_bar_agrees_with_the_truth_and_the_prediction_with_the_twin():
    design = Geometry.load("pmc-design")
    truth = draw_true_machine(design, 3)
    for plane in PLANES:
        # an ideal bar on an exact twin, commanded with the design: what predicted_trace computes
        with KinematicTwin(truth, HardwareOptions(), rng=0, imperfections=Imperfections()) as machine:
            run = run_circle(machine, truth, design, plane, "ccw", VirtualBallbar.ideal(), rng=0)
        predicted = predicted_trace(design, truth, plane, "ccw")
        assert np.allclose(run.truth.deviations, predicted.deviations, atol=1e-7)
        # a real bar over range flags it instead of reading
        with KinematicTwin(truth, HardwareOptions(), rng=0, imperfections=Imperfections()) as machine:
            real = run_circle(machine, truth, design, plane, "ccw", VirtualBallbar(measuring_range=0.01), rng=0)
        assert real.trace.over_range.any() and evaluate_trace(real.trace) is None


def test_a_hidden_scale_mismatch_shows_in_the_elliptic_diagnostic_with_its_sign_and_size():
    design = Geometry.load("pmc-design")
    truth = draw_true_machine(design, 3)
    lead = Imperfections(lead=LeadError(scale_ppm=np.array([200.0, -200.0, 150.0, -150.0, 200.0, -100.0])))
    for plane, (a, b) in PLANES.items():
        with KinematicTwin(truth, HardwareOptions(), rng=0, imperfections=lead) as machine:
            run = run_circle(machine, truth, truth, plane, "ccw", VirtualBallbar(), rng=1)
        # the in-plane linear map of the true tool points against the commanded, fitted directly
        poses, centre = circle_poses(truth, plane, 100.0, circle_angles("ccw"))
        commanded = point_positions(poses, truth.probe_ball)
        design_matrix = np.column_stack([commanded[:, [a, b]] - centre[[a, b]], np.ones(len(commanded))])
        linear, *_ = np.linalg.lstsq(design_matrix, (run.tool_points - commanded)[:, [a, b]], rcond=None)
        scale, square = (linear[0, 0] - linear[1, 1]) * 1e6, (linear[1, 0] + linear[0, 1]) * 1e6
        result = evaluate_trace(run.trace)
        for measured, expected in ((result.scale_mismatch_ppm, scale), (result.squareness_urad, square)):
            if abs(expected) > 10.0:  # large enough to be a diagnosis, not the bar's noise
                assert np.sign(measured) == np.sign(expected)
                assert measured == pytest.approx(expected, rel=0.2)


@pytest.fixture(scope="module")
def twin_run(tmp_path_factory):
    """A twin's commissioning, seed 1, as declared (its report too): a calibrated machine and its identification."""
    return run_commissioning(CommissionSettings(physics=False, recording=False, seed=1), tmp_path_factory.mktemp("run"))


@pytest.mark.slow
def test_commissioning_runs_the_ballbar_and_validate_reads_its_traces(twin_run, tmp_path, capsys):
    ideal = run_commissioning(CommissionSettings(physics=False, recording=False, ideal=True), tmp_path / "ideal")
    summary = json.loads((ideal.folder / "summary.json").read_text())
    for plane in PLANES:
        assert summary["ballbar"][plane]["calibrated_um"] <= 0.1  # an exact machine, an exact calibration
    run = twin_run
    ballbar = json.loads((run.folder / "summary.json").read_text())["ballbar"]
    for values in ballbar.values():  # the bar's own errors are all that may differ from the truth's
        assert abs(values["calibrated_um"] - values["calibrated_truth_um"]) <= 0.1 * values["calibrated_truth_um"] + 0.5
        assert values["design_um"] is None or values["design_um"] > values["calibrated_um"]
    assert "## Ballbar (ISO 230-4)" in (run.folder / "report.md").read_text()
    assert (run.folder / "ballbar.png").stat().st_size > 0
    # the trace names the calibrated machine beside it: validate finds it and predicts ~nothing of itself
    path = run.folder / "ballbar" / "calibrated-xy-ccw.csv"
    code = main(["validate", "--machine", str(run.folder / "calibrated.toml"), "--ballbar", str(path), "--json"])
    assert code == EXIT_OK
    printed = json.loads(capsys.readouterr().out)
    assert printed["measured"]["circular_deviation_um"] == pytest.approx(
        evaluate_trace(read_trace(path)).circular_deviation_um
    )
    assert printed["predicted"]["circular_deviation_um"] < 1e-3
    (tmp_path / "bad.csv").write_text("angle_deg,deviation_um\n0,1\n")
    code = main(["validate", "--machine", "pmc-design", "--ballbar", str(tmp_path / "bad.csv")])
    err = capsys.readouterr().err
    assert code == EXIT_USER_ERROR and "bad.csv" in err and "header lacks" in err and "Traceback" not in err


# ---------------------------------------------------------------------- the plan of circles and its verdict
def _statement(design: Geometry, tilt: float = 0.0) -> Statement:
    """A calibration's statement made up for the plan: the leg offsets and the probe known to 3 µm, the declared
    screws (10 ppm), the machine at use as the defaults declare it; level (quick) unless ``tilt``."""
    names = (*(f"q_off{i}" for i in range(1, 7)), "PEx", "PEy", "PEz")
    budget = ErrorBudget(lead_ppm=10.0)
    covariance = np.diag(np.full(len(names), 3e-3**2))
    return Statement(
        design, covariance, names, budget.lead_sigma, None, UseConditions(), budget, Workspace(tilt=tilt), 30.0
    )


@pytest.fixture(scope="module")
def level_plan(design):
    return plan_ballbar(_statement(design), count=4, draws=400, recompute=False)


@pytest.fixture(scope="module")
def cli_plan(twin_run, tmp_path_factory):
    """``hexcal validate --plan-ballbar`` of the twin's run: 3 circles (its exit status, the folder)."""
    out = tmp_path_factory.mktemp("plan") / "ballbar"
    calibrated = str(twin_run.folder / "calibrated.toml")
    return main(["validate", "--plan-ballbar", calibrated, "--out", str(out), "--circles", "3"]), out


def test_a_tilted_circle_keeps_its_orientation_and_its_tool_point_on_the_circle(design):
    angles = circle_angles("cw", 36)
    level, centre = circle_poses(design, "yz", 100.0, angles)
    assert np.array_equal(level[:, :3], np.tile(design.home_pose[:3], (len(angles), 1)))  # today's: home's
    tilt = np.array([0.1, -0.05, 0.02])
    moved = centre + np.array([5.0, 0.0, 0.0])
    poses, same = circle_poses(design, "yz", 100.0, angles, moved, tilt)
    assert np.allclose(poses[:, :3], tilt) and np.allclose(same, moved)
    tools = point_positions(poses, design.probe_ball)
    assert np.allclose(tools[:, 0], same[0]) and np.allclose(np.linalg.norm(tools - same, axis=1), 100.0)
    assert np.allclose(tools[:, 1:] - same[1:], 100.0 * np.column_stack([np.cos(angles), np.sin(angles)]))


def test_circles_drawn_apart_share_the_statement_s_draws_and_G_is_iso_s_without_harmonics(design, level_plan):
    statement, (a, b, *_) = _statement(design), [c.circle for c in level_plan.circles]
    alone, together = predicted_traces(statement, [a], 36, 50), predicted_traces(statement, [a, b], 36, 50)
    assert np.allclose(alone[:, 0], together[:, 0], rtol=0.0, atol=1e-12)
    trace = BallbarTrace("xy", 100.0, np.zeros(3), "ccw", 1000.0, "m", circle_angles("ccw", 36), together[0, 1])
    g, radius = circle_statistics(trace.angles, trace.deviations)
    iso = evaluate_trace(trace)
    assert (g * 1e3, radius * 1e3) == pytest.approx((iso.circular_deviation_um, iso.radius_error_um))


@pytest.mark.slow
def test_the_plan_round_trips_and_its_g_code_runs_its_circles(cli_plan, tmp_path):
    code, folder = cli_plan
    tilted = BallbarPlan.load(folder)
    planes = {c.circle.plane for c in tilted.circles}
    assert code == EXIT_OK and planes == set(PLANES) and 1.0 <= tilted.joint_factor < 2.0  # one per plane at least
    for planned in tilted.circles:  # every band is the joint factor × the circle's 95th percentiles
        assert planned.g_band_um == pytest.approx(tilted.joint_factor * planned.g95_um)
    tilted.save(tmp_path)
    assert BallbarPlan.load(tmp_path / PLAN_FILE).to_dict() == tilted.to_dict()
    assert any(c.circle.tilt != "level" for c in tilted.circles)
    for planned in tilted.circles:
        c = planned.circle
        lines = (folder / f"circle-{planned.name}.ngc").read_text().splitlines()
        words = [dict((w[0], float(w[1:])) for w in line.split("(")[0].split()[1:]) for line in lines]
        arc = next(k for k, line in enumerate(lines) if line.split()[0] in ("G2", "G3"))
        start = words[arc - 2]  # the start point, before the bar is mounted
        assert lines[arc].startswith("G3" if c.direction == "ccw" else "G2")
        assert {"xy": "G17", "zx": "G18", "yz": "G19"}[c.plane] in lines[arc - 5]
        point = np.array([start["X"], start["Y"], start["Z"]])
        first, _ = PLANES[c.plane]
        assert np.allclose(point, c.centre + 100.0 * np.eye(3)[first], atol=1e-4)
        offset = np.array([words[arc].get(letter, 0.0) for letter in "IJK"])
        assert np.allclose(point + offset, c.centre, atol=1e-4) and words[arc]["F"] == tilted.feed_mm_per_min
        # A B C: roll-pitch-yaw of the platform, R = Rz(C)·Ry(B)·Rx(A), as genhexkins takes them
        angles = np.radians([start["A"], start["B"], start["C"]])
        assert np.allclose(rotation_matrix(angles), rotation_matrix(c.orientation), atol=1e-5)


def _traces(plan: BallbarPlan, shape=lambda angles: 0.0 * angles) -> dict[str, BallbarTrace]:
    """A trace of each circle: the model's own (nothing but the bar's noise), plus ``shape`` (mm)."""
    rng, traces = np.random.default_rng(5), {}
    for planned in plan.circles:
        c, angles = planned.circle, circle_angles(planned.circle.direction, 360)
        deviations = rng.normal(0.0, 1e-4, len(angles)) + shape(angles)
        traces[f"{planned.name}.csv"] = BallbarTrace(
            c.plane, c.radius, c.centre, c.direction, 1000.0, "m", angles, deviations
        )
    return traces


def test_a_trace_as_the_model_predicts_passes_and_one_beyond_its_band_fails_by_name(level_plan):
    plan = level_plan
    assert check_traces(plan, _traces(plan)).status == BallbarStatus.PASSED
    first = plan.circles[0]
    for shape in (
        lambda angles: 0.75e-3 * first.g_band_um * np.cos(2.0 * angles),  # G = 1.5 × the band
        lambda angles: 1.5e-3 * first.radius_band_um + 0.0 * angles,  # the radius 1.5 × its band out
    ):
        traces = _traces(plan)
        label = f"{first.name}.csv"
        traces[label] = _traces(plan, shape)[label]
        verdict = check_traces(plan, traces)
        assert verdict.status == BallbarStatus.FAILED and f"{first.name} ({label})" in verdict.message
        assert verdict.worst_ratio == pytest.approx(1.5, rel=0.05)
        assert [c.name for c in verdict.circles if not c.within] == [first.name]
    partial = dict(list(_traces(plan).items())[1:])
    verdict = check_traces(plan, partial)
    assert verdict.status == BallbarStatus.INCOMPLETE and verdict.missing == (first.name,)
    stray = _traces(plan)[label]
    stray = BallbarTrace(
        stray.plane, 100.0, stray.centre + 50.0, stray.direction, 1e3, "m", stray.angles, stray.deviations
    )
    with pytest.raises(HexcalError, match=r"stray\.csv: no circle of the plan is"):
        check_traces(plan, {"stray.csv": stray})


def test_the_cli_plans_a_run_s_circles_and_holds_its_traces_to_them(twin_run, cli_plan, tmp_path, capsys):
    (code, out), run = cli_plan, twin_run
    calibrated = str(run.folder / "calibrated.toml")
    plan = BallbarPlan.load(out)
    assert code == EXIT_OK and len(plan.circles) == 3 and (out / "README.md").is_file()
    assert sorted(p.name for p in out.glob("*.ngc")) == sorted(f"circle-{c.name}.ngc" for c in plan.circles)
    # identification.json holds the fit's shifts (MeasurementBias): the statement drawn again from the files is the
    # recorded one
    assert load_identification(run.folder).bias is not None
    assert plan.recomputed_max_um == pytest.approx(plan.statement_max_um)
    capsys.readouterr()
    assert main(["validate", "--plan-ballbar", calibrated, "--out", str(out), "--circles", "3"]) == EXIT_USER_ERROR
    assert "exists (use --force" in capsys.readouterr().err
    alone = tmp_path / "alone"
    alone.mkdir()
    (alone / "calibrated.toml").write_text(Path(calibrated).read_text())
    assert main(["validate", "--plan-ballbar", str(alone / "calibrated.toml"), "--out", str(tmp_path / "x")]) == 1
    err = capsys.readouterr().err
    assert "identification.json" in err and "--identification" in err and "Traceback" not in err
    # the plan's circles on the run's own twin, commanded by the calibrated model: the traces a bar writes
    settings, truth = run.settings, Geometry.load(run.folder / "truth.toml")
    imperfections = Profile.load(run.folder / "profile.toml").resolve(settings.seed)
    with virtual_machine(settings, Geometry.load(settings.machine), None, truth, imperfections) as machine:
        model = commanding_model(truth, run.identification)
        runs = run_plan(plan, machine, truth, model, VirtualBallbar(), rng=1, points=72)
    paths = [str(circle.trace.save(tmp_path / f"{name}.csv")) for name, circle in runs.items()]
    code = main(["validate", "--ballbar", *paths, "--plan", str(out), "--json"])
    verdict = json.loads(capsys.readouterr().out)
    assert code == (EXIT_OK if verdict["status"] == "passed" else EXIT_REFUSED)
    assert verdict["status"] == "passed" and len(verdict["circles"]) == 3  # a calibration as declared
    assert main(["validate", "--ballbar", paths[0], "--plan", str(tmp_path / "none")]) == EXIT_USER_ERROR
    assert "no ballbar plan" in capsys.readouterr().err


def test_an_identification_file_without_the_fits_shifts_is_planned_with_a_note_saying_so(twin_run):
    """An identification.json written before it recorded the fit's ``bias`` (MeasurementBias): the plan says
    its bands draw the declared lead alone, and the statement drawn again is not the recorded one."""
    model = Geometry.load(twin_run.folder / "calibrated.toml")
    data = json.loads((twin_run.folder / IDENTIFICATION_FILE).read_text(encoding="utf-8"))
    assert Statement.of(identification_from_dict(data), model).notes == ()
    del data["bias"]
    statement = Statement.of(identification_from_dict(data), model)
    assert statement.bias is None and len(statement.notes) == 1
    assert "does not hold how the lead during the measurement shifted the fit" in statement.notes[0]
    assert "written before" in statement.notes[0]
    assert statement.recomputed_um() > statement.max_um  # wider than the statement's, as the note says
