"""The machine at use (issue 27): the statement holds every declared source, the truth is at least as strict.

- the analytic truth (:mod:`testbed.lab.at_use`) is the virtual machine itself: commanded the calibration's way
  (legs extending, at once, at the probe ball) it equals the stepped twin's tour to 1e-5 µm;
- each source at use only adds to the statement, and what it adds is the size the declaration says;
- the compliant equivalent takes up most of a payload's sag at the tool;
- a virtual run declares its profile's class (ISO 3408-3 P1 for ``precision``);
- ``accuracy.true`` is never coarser, fewer or shorter than ``accuracy.predicted`` (a shared run's summary);
- a controller compensating each leg's play as calibrated meets the estimate's error from either direction, in the
  statement and in the truth.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

pytest.importorskip("mujoco")

from calib.design import cached_design
from calib.errors import HexcalError
from calib.estimation.accuracy import predict_accuracy
from calib.estimation.use import (
    DIRECTION_PATTERNS,
    UseConditions,
    compliant_equivalent,
    deflection_left,
    leg_error_maps,
    worst_directions,
)
from calib.machine.statics import Payload, leg_deflections
from calib.machine.workspace import Workspace
from calib.setup.budget import ErrorBudget
from testbed import HardwareOptions, KinematicTwin, draw_true_machine
from testbed.imperfections import ThermalGrowth
from testbed.lab.at_use import MachineState, errors_at_use
from testbed.lab.declaration import declare
from testbed.lab.evaluation import express_in_gauge, frame_map, tool_point_errors, with_extending_lag
from testbed.profiles import Profile

#: The calibration's own way of arriving: legs extending, at once, at the probe ball.
CALIBRATION_WAY = UseConditions(directions="extending", working_period_h=0.0, tool_length=0.0)
#: The structural gauge of the pmc-design.
GAUGE = ("W_B1x", "W_B1y", "W_B1z", "B2y")
#: The precision profile's payload, as its physics carries it on the design (141.2 kg, 100 N/µm legs).
PAYLOAD = Payload(141.2, (84.67, -164.2, -82.23), 100.0)


def test_the_analytic_truth_is_the_stepped_twin(design):
    """Lead, backlash and joints of the precision profile (no heat: the stepped tour takes machine time), a model
    off the truth by the paper's errors: the same errors pose for pose, and the same turns."""
    truth = draw_true_machine(design, 3)
    imperfections = dataclasses.replace(Profile.load("precision").resolve(3), thermal=ThermalGrowth())
    lost = imperfections.backlash.lost_motion
    in_gauge = express_in_gauge(with_extending_lag(truth, lost), design, GAUGE)
    poses = Workspace(per_axis=3).poses(design)
    twin = KinematicTwin(truth, HardwareOptions.ideal(), rng=0, imperfections=imperfections)
    stepped = tool_point_errors(twin, truth, in_gauge, design, poses)
    worst, maxima, turns = errors_at_use(
        truth, frame_map(truth, in_gauge), imperfections, design, poses, CALIBRATION_WAY, MachineState(), None
    )
    assert np.nanmax(np.linalg.norm(stepped.errors, axis=1)) > 100e-3  # the design model is far off: a real test
    np.testing.assert_allclose(worst, stepped.errors, rtol=0, atol=1e-8)  # 1e-5 µm: the FK tolerances
    np.testing.assert_allclose(np.abs(worst), maxima, rtol=0, atol=1e-15)  # one case per pose: its own maxima
    np.testing.assert_allclose(turns, stepped.turns, rtol=0, atol=1e-9)


def test_either_direction_the_period_and_the_tool_never_make_the_truth_kinder(design):
    truth = draw_true_machine(design, 3)
    imperfections = Profile.load("precision").resolve(3)
    in_gauge = express_in_gauge(with_extending_lag(truth, 5e-3), design, GAUGE)
    poses = Workspace(per_axis=3).poses(design)
    state = MachineState(3600.0, np.full(6, 1.0))

    def largest(use: UseConditions) -> float:
        worst = errors_at_use(truth, frame_map(truth, in_gauge), imperfections, design, poses, use, state, None)[0]
        return float(np.nanmax(np.linalg.norm(worst, axis=1)))

    base = largest(CALIBRATION_WAY)
    for stricter in ({"directions": "either"}, {"working_period_h": 2.0}, {"tool_length": 200.0}):
        assert largest(dataclasses.replace(CALIBRATION_WAY, **stricter)) >= base, stricter  # the period holds t = 0
    assert largest(dataclasses.replace(CALIBRATION_WAY, directions="either")) > base + 5e-3  # the 5 µm of play


def test_a_controller_compensating_the_true_play_meets_it_from_neither_side(design):
    """The truth of a compensated machine: each leg's true lost motion in ``[controller] backlash1…6`` takes the
    play out of either direction (to the FK's tolerance); a compensation off by δ leaves δ's lever."""
    truth = draw_true_machine(design, 3)
    imperfections = dataclasses.replace(Profile.load("precision").resolve(3), thermal=ThermalGrowth())
    lost = imperfections.backlash.lost_motion
    in_gauge = express_in_gauge(with_extending_lag(truth, lost), design, GAUGE)
    poses = Workspace(per_axis=3).poses(design)
    either = dataclasses.replace(CALIBRATION_WAY, directions="either")

    def largest(model, use: UseConditions) -> float:
        worst = errors_at_use(truth, frame_map(truth, in_gauge), imperfections, model, poses, use, MachineState(), None)
        return float(np.nanmax(np.linalg.norm(worst[0], axis=1)))

    one_way = largest(design, CALIBRATION_WAY)
    assert largest(design, either) > one_way + 5e-3  # uncompensated: the play is met
    # to 0.01 µm: a retracting leg's nut stands the play lower on its screw, whose periodic error has a slope
    assert largest(design.with_play_compensation(np.full(6, lost)), either) == pytest.approx(one_way, abs=1e-5)
    off = largest(design.with_play_compensation(np.full(6, lost + 2e-3)), either)
    assert one_way + 1e-3 < off < largest(design, either)


@pytest.fixture(scope="module")
def statement_inputs(design):
    """A design's covariance under the default budget: the statement's inputs without a measurement."""
    plan = cached_design(design, "C1", 3, 60)
    budget = dataclasses.replace(ErrorBudget(), lost_motion=0.0)
    covariance, bias, _ = plan._generalised_least_squares(budget, UseConditions())
    return plan, budget, covariance, bias


def test_every_source_at_use_adds_to_the_statement_by_its_declared_size(statement_inputs):
    plan, _, covariance, bias = statement_inputs
    names, poses = plan.report.estimated, Workspace(per_axis=3).poses(plan.machine)
    quiet = ErrorBudget(lead_ppm=0.0, lead_periodic=0.0, thermal_drift=0.0)
    alone = UseConditions(lost_motion=0.0, working_period_h=0.0, tool_length=0.0)

    def stated(use: UseConditions, budget: ErrorBudget = quiet) -> float:
        return predict_accuracy(plan.machine, covariance, names, poses, use=use, budget=budget, bias=bias).max_um

    base = stated(alone)
    assert base == pytest.approx(predict_accuracy(plan.machine, covariance, names, poses).max_um, rel=0.3)
    # the lost motion: every leg arriving retracting moves the tool by up to the legs' lever on 5 µm
    played = stated(dataclasses.replace(alone, lost_motion=5e-3))
    # the same draws arriving one way: what compensating the play would leave, which the over-tolerance verdict names
    full = predict_accuracy(
        plan.machine,
        covariance,
        names,
        poses,
        use=dataclasses.replace(alone, lost_motion=5e-3),
        budget=quiet,
        bias=bias,
    )
    assert full.max_um == played and full.one_way_max_um == pytest.approx(base, rel=1e-12)
    lever = np.abs(leg_error_maps(plan.machine, poses, alone.tool_points(plan.machine))[0]).sum(axis=-1).max()
    assert base + 2.0 < played < base + 5.0 * lever + 1.0
    assert stated(dataclasses.replace(alone, working_period_h=1.0), dataclasses.replace(quiet, thermal_drift=5e-3)) > (
        base + 2.0
    )
    assert stated(dataclasses.replace(alone, tool_length=300.0)) > base
    assert stated(alone, dataclasses.replace(quiet, lead_periodic=6e-3)) > base
    assert stated(dataclasses.replace(alone, joint_offset=30e-3)) > base

    # the deflection the exported machine leaves is a fixed error: it widens the spread (Anderson's theorem) by
    # less than 400 draws' own scatter of a 95th percentile (±1 µm here): told apart on 4000
    def drawn(use: UseConditions) -> float:
        return predict_accuracy(plan.machine, covariance, names, poses, use=use, budget=quiet, draws=4000).max_um

    assert drawn(dataclasses.replace(alone, payload=PAYLOAD)) > drawn(alone)
    # the play compensated by the controller: what a retracting leg meets is the estimate's error, not the play
    compensated = dataclasses.replace(alone, lost_motion=5e-3, play_error=(0.5e-3,) * 6)
    stated_compensated = predict_accuracy(plan.machine, covariance, names, poses, use=compensated, budget=quiet)
    assert stated_compensated.play_compensated and not full.play_compensated
    assert base < stated_compensated.max_um < base + 0.5 * (played - base)
    assert stated(dataclasses.replace(compensated, compensate_play=False)) == played  # the user says it does not
    recorded = predict_accuracy(plan.machine, covariance, names, poses, use=UseConditions(), grid_per_axis=3)
    assert (recorded.grid_per_axis, recorded.directions, recorded.working_period_h, recorded.tool_length_mm) == (
        3,
        "either",
        1.0,
        100.0,
    )


def test_the_compliant_equivalent_takes_up_most_of_the_sag_at_the_tool(design):
    """The sag of the precision payload over the default volume is tens of µm at the tool; the point-joint
    machine fitted at the tool leaves a fraction of it (what genhexkins cannot hold stays in the statement)."""
    poses = Workspace().poses(design)
    points = UseConditions().tool_points(design)
    maps = leg_error_maps(design, poses, points)[0]

    def at_tool(legs: np.ndarray) -> float:
        errors = np.einsum("Pnai,ni->Pna", maps, legs)
        return float(np.linalg.norm(errors - errors[:, :1], axis=-1).max() * 1e3)

    sag = at_tool(-leg_deflections(design, poses, PAYLOAD))  # a rigid model commanding the loaded machine
    free = tuple(name for name in design.parameter_names if name not in GAUGE)
    left = at_tool(deflection_left(design, free, PAYLOAD, poses, points))
    assert sag > 20.0 and left < 0.35 * sag
    equivalent = compliant_equivalent(design, free, PAYLOAD, poses, points)
    moved = np.abs(equivalent.parameters() - design.parameters())
    assert 1e-3 < moved.max() < 0.5 and moved[[design.parameter_names.index(name) for name in GAUGE]].max() == 0.0


def test_a_virtual_run_declares_its_profile_s_class(design):
    """``precision``: ISO 3408-3 class P1 (v300p 6 µm over 300 mm = 20 ppm at 2σ, v2πp 4 µm), joints to ±10 µm,
    the nuts' 5 µm; its physics carries 141.2 kg on 100 N/µm legs; the twin carries nothing; ``ideal`` nothing."""
    declared = declare(Profile.load("precision"), design, physics=True)
    assert (declared.lead_ppm, declared.lead_periodic, declared.joint_offset, declared.lost_motion) == pytest.approx(
        (20.0, 4e-3, 10e-3, 5e-3)
    )
    assert declared.lead_pitch == 10.0 and 1e-3 < declared.thermal_drift < 3e-3
    assert declared.payload.mass_kg == pytest.approx(141.2, rel=1e-3)
    assert declared.payload.leg_stiffness_n_per_um == 100.0
    assert declare(Profile.load("precision"), design, physics=False).payload is None
    ideal = declare(Profile.load("ideal"), design, physics=True)
    assert (ideal.lead_ppm, ideal.lead_periodic, ideal.lost_motion, ideal.payload) == (0.0, 0.0, 0.0, None)
    worn = declare(Profile.load("worn"), design, physics=True)  # drawn spreads: declared at 2σ beyond the mean
    assert worn.lost_motion == pytest.approx((20.0 + 2 * 5.0) * 1e-3)


def test_the_worst_directions_are_the_largest_over_every_leg_combination():
    """One draw, one row at a time, every one of the 64 combinations of retracting legs in a plain loop."""
    rng = np.random.default_rng(7)
    draws, rows = 30, 11  # more draws than a chunk: the chunks' seams are crossed
    errors, play, lost = rng.normal(size=(draws, rows, 3)), rng.normal(size=(rows, 3, 6)), rng.normal(size=(draws, 6))
    expected = np.array(
        [
            [
                max(np.linalg.norm(errors[d, r] + play[r] @ (pattern * lost[d])) for pattern in DIRECTION_PATTERNS)
                for r in range(rows)
            ]
            for d in range(draws)
        ]
    )
    np.testing.assert_allclose(worst_directions(errors, play, lost), expected, rtol=1e-13)
    assert len(DIRECTION_PATTERNS) == 64 and not np.allclose(expected, np.linalg.norm(errors, axis=-1))


def test_use_conditions_name_what_is_wrong_and_read_back():
    with pytest.raises(HexcalError, match="working_period_h"):
        UseConditions(working_period_h=-1.0)
    with pytest.raises(HexcalError, match="directions"):
        UseConditions(directions="sideways")
    with pytest.raises(HexcalError, match="leg_stiffness"):
        Payload(10.0, (0.0, 0.0, 0.0), 0.0)
    with pytest.raises(HexcalError, match="play_error"):
        UseConditions(play_error=(1e-3,) * 5)
    use = UseConditions(joint_offset=1e-2, payload=PAYLOAD, elapsed_h=0.5, play_error=(1e-3,) * 6)
    assert UseConditions.from_dict(json.loads(json.dumps(use.to_dict()))) == use
    assert use.after(np.array([0.0, 3600.0])).elapsed_h == pytest.approx(0.5)
    # the fit's lost motions: compensated where every leg's was estimated and the user did not say otherwise
    backlash = {f"leg{leg}": (5e-3, 1e-3 * leg) for leg in range(1, 7)}
    assert UseConditions().with_play(backlash).play_error == tuple(1e-3 * leg for leg in range(1, 7))
    assert not UseConditions().with_play({"leg1": (5e-3, 1e-3)}).play_compensated
    assert not UseConditions(compensate_play=False).with_play(backlash).play_compensated
    assert not UseConditions(lost_motion=0.0).with_play(backlash).play_compensated  # no play declared: none to take


@pytest.mark.slow
def test_the_truth_is_never_coarser_fewer_or_shorter_than_the_statement(tmp_path):
    """A twin run's ``summary.json`` (a small C3 one, its tool preset): every condition the statement names is
    met or exceeded by the truth's."""
    from testbed.lab.commission import CommissionSettings, run_commissioning

    settings = CommissionSettings(physics=False, constraint="C3", planes=3, per_plane=12, recording=False, seed=5)
    accuracy = run_commissioning(settings, tmp_path / "run", report=False).summary["accuracy"]
    predicted, true = accuracy["predicted"], accuracy["true"]
    assert true["grid_per_axis"] >= max(predicted["grid_per_axis"], 5)
    assert true["working_period_h"] >= predicted["working_period_h"] > 0.0
    assert true["tool_length_mm"] >= predicted["tool_length_mm"] > 0.0
    assert true["directions"] == "either" and predicted["directions"] in ("either", "extending")
    assert true["poses"] >= predicted["poses"]
    assert true["play_compensated"] == predicted["play_compensated"]  # the controller the statement holds for


def test_a_refusal_the_play_takes_over_says_to_compensate_it_not_to_measure_more(tmp_path):
    """The advice of an over-tolerance refusal follows the statement: where arriving one way would pass, more
    configurations cannot help (the play is met at use whatever the data); otherwise more data can."""
    from calib.run.advice import next_steps

    def advice(one_way: float) -> str:
        predicted = {"max_um": 53.4, "one_way_max_um": one_way}
        summary = {
            "status": "over-tolerance",
            "kind": "virtual",
            "accuracy": {"tolerance_um": 50.0, "predicted": predicted},
        }
        return next_steps(tmp_path, summary)[0]

    assert "compensate each leg's lost motion" in advice(34.9) and "measure more" not in advice(34.9)
    assert "measure more" in advice(51.0) and "--tolerance-um 54" in advice(51.0)
    compensated = {"status": "over-tolerance", "kind": "virtual", "accuracy": {"tolerance_um": 50.0}}
    compensated["accuracy"]["predicted"] = {"max_um": 53.4, "one_way_max_um": 34.9, "play_compensated": True}
    assert "compensate" not in next_steps(tmp_path, compensated)[0]  # it is compensated already: measure more


def test_a_payload_half_declared_is_named_and_nothing_is_written(tmp_path, capsys):
    from calib.cli import main

    data = tmp_path / "measurements.csv"
    data.write_text("plane,config,dq1,dq2,dq3,dq4,dq5,dq6,ind1\n", encoding="utf-8")
    out = tmp_path / "calibrated.toml"
    argv = ["identify", "--machine", "pmc-design", "--data", str(data), "--out", str(out), "--payload-kg", "140"]
    assert main(argv) != 0 and not out.exists()
    err = capsys.readouterr().err
    assert "a payload is declared by all three" in err and "Traceback" not in err
    assert main(["identify", "--data", str(data), "--out", str(out), "--payload-com-mm", "1,2"]) != 0
    assert "expected X,Y,Z in mm" in capsys.readouterr().err and not out.exists()


def test_a_design_predicts_the_directions_its_run_records_and_states_the_play_compensated(statement_inputs):
    """The design's statement is the run's: the paper's approach records each leg's last move from its plane's first
    configuration (the stored run of e1cae5a, measured on this design, agrees in ≥ 95 % of its rows), so the design
    estimates each leg's lost motion as the fit will and states the play compensated, below the play met in full."""
    from conftest import STORED_RUNS

    from calib.acquisition.measurements import read_measurements

    plan = statement_inputs[0]
    measured = read_measurements(STORED_RUNS / "e1cae5a-twin-c1-seed0" / "measurements.csv")
    rows = [np.flatnonzero(plan.plane_of == p)[c] for p, c in zip(measured.plane, measured.config, strict=True)]
    assert np.mean(plan.approach_directions()[rows] == measured.directions) >= 0.95
    use = UseConditions()
    compensated = plan.assessment(use=use).predicted
    full = plan.assessment(use=dataclasses.replace(use, compensate_play=False)).predicted
    assert compensated.play_compensated and not full.play_compensated
    assert compensated.one_way_max_um < compensated.max_um < full.max_um - 5.0
