"""The ballbar: ISO 230-4 evaluation, the virtual instrument, its traces as files, validate --ballbar."""

from __future__ import annotations

import json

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
from calib.cli import EXIT_OK, EXIT_USER_ERROR, main
from calib.errors import HexcalError
from testbed import HardwareOptions, KinematicTwin, draw_true_machine
from testbed.imperfections import Imperfections, LeadError
from testbed.lab.ballbar import VirtualBallbar, run_circle
from testbed.lab.commission import CommissionSettings, run_commissioning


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


def test_commissioning_runs_the_ballbar_and_validate_reads_its_traces(tmp_path, capsys):
    ideal = run_commissioning(CommissionSettings(physics=False, recording=False, ideal=True), tmp_path / "ideal")
    summary = json.loads((ideal.folder / "summary.json").read_text())
    for plane in PLANES:
        assert summary["ballbar"][plane]["calibrated_um"] <= 0.1  # an exact machine, an exact calibration
    run = run_commissioning(CommissionSettings(physics=False, recording=False, seed=1), tmp_path / "run")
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
