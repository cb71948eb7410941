"""The accuracy statement over the working volume, the error model's verdicts and the refusals that say why."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calib import Geometry, inverse_kinematics
from calib.acquisition.measurements import MeasurementWriter, read_measurements
from calib.cli import EXIT_OK, EXIT_REFUSED, main
from calib.design import cached_design
from calib.estimation.accuracy import lead_sensitivities, per_axis_sigma, predict_accuracy, uniform_lead_effect
from calib.estimation.adequacy import chi2_survival, diagnose, residual_null, score_test
from calib.estimation.identification import identify
from calib.estimation.result import IdentificationStatus
from calib.estimation.use import UseConditions
from calib.machine.workspace import Workspace
from calib.run.procedure import run_procedure
from calib.setup.budget import TABLE_PV_SIGMAS, ErrorBudget, surface_covariance, thermal_factor
from testbed import HardwareOptions, KinematicTwin, TableSurface, draw_true_machine
from testbed.imperfections import Imperfections, JointGeometry, LeadError, ThermalGrowth
from testbed.lab.at_use import MachineState
from testbed.lab.commission import CommissionSettings, run_commissioning
from testbed.lab.evaluation import volume_check

#: What the machines these tests build are at use: no play (their drives have none), the rest at the defaults.
NO_PLAY = UseConditions(lost_motion=0.0)


def _measure(design_model, truth, plan, path, imperfections=None, seed=0):
    machine = KinematicTwin(truth, HardwareOptions(), rng=seed, imperfections=imperfections or Imperfections())
    with MeasurementWriter(path, plan.operator.n_equations, time=True) as writer:
        run_procedure(machine, plan, writer)
    return read_measurements(path)


# ---------------------------------------------------------------------- the statement
def test_the_statement_scales_with_the_covariance_and_is_seeded(design):
    names = ("q_off1", "q_off2", "B3x", "P4z")
    poses = Workspace().poses(design)
    covariance = np.diag([4e-6, 1e-6, 9e-6, 2e-6])
    one = predict_accuracy(design, covariance, names, poses)
    assert one == predict_accuracy(design, covariance, names, poses)  # seeded: the same statement
    four = predict_accuracy(design, 4.0 * covariance, names, poses)
    assert four.max_um == pytest.approx(2.0 * one.max_um, rel=1e-9)  # linear in σ
    assert one.median_um < one.max_um and one.sigma_max_um < one.max_um
    # the largest single-pose 1σ is the propagated variance (no sampling in it)
    sigma = per_axis_sigma(design, covariance, names, poses)
    assert one.sigma_max_um == pytest.approx(np.linalg.norm(sigma, axis=1).max() * 1e3, rel=1e-9)
    zero = predict_accuracy(design, np.zeros((4, 4)), names, poses)
    assert zero.max_um < 1e-9 and zero.orientation_urad < 1e-9
    # the legs' lead at use: a common scale moves the tool by scale × extension through the kinematics
    scale = 20e-6
    moved = uniform_lead_effect(design, poses, scale)
    extension = np.abs(inverse_kinematics(design, poses)).max()
    assert 0.0 < moved < 3.0 * scale * extension
    with_lead = predict_accuracy(design, np.zeros((4, 4)), names, poses, lead_sigma=scale)
    assert with_lead.max_um > 0.0


@pytest.mark.slow
def test_a_twin_run_states_its_accuracy_and_the_truth_beside_it(tmp_path):
    # at use (either direction, an hour, a 100 mm tool) this machine's statement is near the default 50 µm
    # (docs/accuracy.md): held here to 80 µm, so that the run is accepted and its report complete
    settings = CommissionSettings(physics=False, recording=False, seed=4, tolerance=0.08)
    result = run_commissioning(settings, tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    accuracy = summary["accuracy"]
    assert set(accuracy["predicted"]) >= {"max_um", "median_um", "sigma_max_um", "x_um", "y_um", "z_um"}
    assert "orientation_urad" in accuracy["predicted"] and accuracy["workspace"]["tilt_rad"] == 0.1
    assert set(accuracy["true"]) >= {"max_um", "x_um", "y_um", "z_um", "orientation_urad"}
    assert summary["status"] == "ok" and summary["converged"] and summary["accepted"]
    assert accuracy["true"]["max_um"] <= 1.5 * accuracy["predicted"]["max_um"]
    assert summary["chi2"] > 0 and summary["dof"] == summary["equations"] - summary["unknowns"]
    report = (tmp_path / "run" / "report.md").read_text()
    assert "## Verdict" in report and "Assumptions no residual can test" in report
    for plot in ("residuals.png", "accuracy-volume.png"):
        assert (tmp_path / "run" / plot).stat().st_size > 0
    assert result.identification.workspace == Workspace()
    data = read_measurements(tmp_path / "run" / "measurements.csv")
    assert data.time is not None and np.all(np.diff(data.time) > 0)  # machine time, row by row


# ---------------------------------------------------------------------- refusals
@pytest.mark.slow
def test_too_few_equations_and_one_plane_are_refused_saying_what_to_add(design, tmp_path):
    truth = draw_true_machine(design, 4)
    for planes, per_plane in ((3, 15), (1, 60)):
        plan = cached_design(design, "C1", planes, per_plane)
        data = _measure(design, truth, plan, tmp_path / f"{planes}x{per_plane}.csv")
        result = identify(design, data)
        assert result.status is IdentificationStatus.TOO_FEW_EQUATIONS and not result.success
        assert result.geometry is None and "more, spread over the planes" in result.message
        assert f"{len(data)} equations for {result.unknowns} unknowns" in result.message


@pytest.mark.slow
def test_a_lead_error_beyond_the_declared_class_is_refused_as_model_inadequate(design, tmp_path):
    truth = draw_true_machine(design, 5)
    plan = cached_design(design, "C1", 3, 60)
    lead = LeadError(scale_ppm=np.array([200.0, -200.0, 150.0, -150.0, 200.0, -100.0]))
    data = _measure(design, truth, plan, tmp_path / "lead.csv", Imperfections(lead=lead))
    result = identify(design, data)
    assert result.status is IdentificationStatus.MODEL_INADEQUATE
    assert result.converged and result.geometry is not None  # solved, kept for inspection, but refused
    assert result.chi2_p < 1e-3 and "the legs' extensions" in result.message
    # the signature names the legs' lead errors, relative to their mean (a common scale no plate sees)
    (test,) = [t for t in result.signatures if t.name == "lead"]
    assert test.p < 1e-3 and test.dof == 5 and test.unit == "ppm"
    centred = lead.scale_ppm - lead.scale_ppm.mean()
    assert np.allclose(test.estimates, centred, atol=0.25 * np.abs(centred).max())
    clean = identify(design, _measure(design, truth, plan, tmp_path / "clean.csv"), use=NO_PLAY)
    assert clean.status is IdentificationStatus.OK and clean.chi2_p > 1e-3
    assert {t.name for t in clean.signatures} == {"lead", "drift", "joints"}
    assert all(t.p > 1e-3 for t in clean.signatures)


@pytest.mark.slow
def test_the_statement_draws_the_lead_as_it_shifted_the_fit_and_as_it_acts_at_use(design, tmp_path):
    # within the declared class a lead error passes every test; what it does to the fit and at use must be
    # what the statement draws: the same truth and noise with and without it, fitted and commanded on the twin
    truth = draw_true_machine(design, 5)
    plan = cached_design(design, "C1", 3, 60)
    scales = np.array([30.0, -30.0, 20.0, -10.0, 30.0, -40.0]) * 1e-6
    lead = Imperfections(lead=LeadError(scale_ppm=scales * 1e6))
    fits, errors = {}, {}
    for name, imperfections in (("clean", Imperfections()), ("lead", lead)):
        data = _measure(design, truth, plan, tmp_path / f"{name}.csv", imperfections)
        fits[name] = fit = identify(design, data, use=NO_PLAY)
        assert fit.status is IdentificationStatus.OK, fit.message
        # the calibration's own way: legs extending, at once, at the probe ball (what the lead map is of)
        once = UseConditions(directions="extending", working_period_h=0.0, tool_length=0.0)
        volume = volume_check(truth, plan.machine, fit, 0.0, imperfections, MachineState(), None, use=once)
        errors[name] = volume.errors
    clean, shifted = fits["clean"], fits["lead"]
    assert shifted.bias is not None and shifted.bias.lead.shape == (len(shifted.parameters), 6)
    # the fit's shift: θ̂(lead) − θ̂(clean) = ∂θ̂/∂s · s (first order)
    moved = shifted.values - clean.values
    expected = shifted.bias.lead @ scales
    assert np.linalg.norm(moved - expected) < 0.4 * np.linalg.norm(expected)  # the other sign: 2×, none: 1×
    # at use: the tool-point errors move by the statement's lead map (its sign and size), shift and use together
    poses = shifted.workspace.poses(shifted.geometry)
    lead_tool, _ = lead_sensitivities(shifted.geometry, poses, shifted.parameters, shifted.bias)
    change = errors["lead"] - errors["clean"]
    predicted = -np.einsum("nai,i->na", lead_tool, scales)  # the statement's model − truth; the twin's the other
    reached = np.all(np.isfinite(change), axis=1)
    assert np.linalg.norm(change[reached] - predicted[reached]) < 0.4 * np.linalg.norm(predicted[reached])
    at_use_only, _ = lead_sensitivities(shifted.geometry, poses, shifted.parameters)
    assert not np.allclose(at_use_only, lead_tool, atol=0.1 * np.abs(lead_tool).max())  # the shift matters


@pytest.mark.slow
def test_the_fit_records_how_the_heat_while_measuring_moved_it(design, tmp_path):
    # legs drifting within the declared stability during the run: the fit moves by ∂θ̂/∂(rate) · rate (the rows'
    # times about their mean; each leg offset takes its growth to the mean time besides), which the statement draws
    # with the same rates as drift the legs at use (large rates: the twin's short run and its noise, which alone
    # moves this fit by ~0.3 mm between seeds, are ~30 % of the shift)
    truth, plan = draw_true_machine(design, 5), cached_design(design, "C1", 3, 60)
    rates = np.array([400.0, -200.0, 300.0, -400.0, 100.0, 200.0]) * 1e-3  # mm/h
    budget, fits = ErrorBudget(thermal_drift=0.4), {}
    for name, imperfections in (
        ("clean", Imperfections()),
        ("heat", Imperfections(thermal=ThermalGrowth(drift_um_per_hour=rates * 1e3))),
    ):
        data = _measure(design, truth, plan, tmp_path / f"{name}.csv", imperfections)
        fits[name] = identify(design, data, budget=budget, use=NO_PLAY)
    heated = fits["heat"]  # (the lead's test takes such heat for screws: the verdict is not what is tested here)
    assert heated.bias.heat.shape == (len(heated.parameters), 6)
    expected = heated.bias.heat @ rates
    expected[[heated.parameters.index(f"q_off{leg}") for leg in range(1, 7)]] += rates * np.mean(data.time) / 3600.0
    moved = heated.values - fits["clean"].values
    assert np.linalg.norm(moved - expected) < 0.4 * np.linalg.norm(expected)  # none: 1×, the other sign: 2×


@pytest.mark.slow
def test_legs_that_drift_during_the_run_are_refused_unless_the_drift_is_declared(design, tmp_path):
    truth = draw_true_machine(design, 6)
    plan = cached_design(design, "C1", 3, 60)
    rates = np.array([100.0, 0.0, -100.0, 0.0, 100.0, 0.0])  # µm/h
    heat = Imperfections(thermal=ThermalGrowth(drift_um_per_hour=rates))
    data = _measure(design, truth, plan, tmp_path / "drift.csv", heat)
    refused = identify(design, data, budget=ErrorBudget(thermal_drift=0.0))
    assert refused.status is IdentificationStatus.MODEL_INADEQUATE and "machine time" in refused.message
    (test,) = [t for t in refused.signatures if t.name == "drift"]
    assert test.p < 1e-3 and test.unit == "µm/h"
    assert np.allclose(test.estimates, rates, atol=30.0)
    # declared as the shop's stability, the same drift is no signature (χ² alone then judges the fit)
    declared = identify(design, data, budget=ErrorBudget(thermal_drift=0.2))
    (test,) = [t for t in declared.signatures if t.name == "drift"]
    assert test.p > 1e-3


@pytest.mark.slow
def test_joints_worn_beyond_their_declaration_are_refused_by_their_signature(design, tmp_path):
    # universal joints whose axes miss each other by 60 µm, on a machine declared with point joints: the leg
    # length error that follows the pose is named, and declared at that size it is no signature
    truth, plan = draw_true_machine(design, 6), cached_design(design, "C1", 3, 60)
    offsets = np.array([60.0, -60.0, 60.0, -60.0, 60.0, -60.0])  # µm
    worn = Imperfections(joints=JointGeometry(axis_offset_um=offsets))
    data = _measure(design, truth, plan, tmp_path / "worn.csv", worn)
    refused = identify(design, data, use=UseConditions(lost_motion=0.0, joint_offset=0.0))
    (test,) = [t for t in refused.signatures if t.name == "joints"]
    assert test.p < 1e-3 and test.unit == "µm" and refused.status is IdentificationStatus.MODEL_INADEQUATE
    assert "joints' pose" in refused.message and "--joint-offset-um" in refused.message
    declared = identify(design, data, use=UseConditions(lost_motion=0.0, joint_offset=0.06))
    (test,) = [t for t in declared.signatures if t.name == "joints"]
    assert test.p > 1e-3


def test_the_score_test_finds_an_omitted_parameter_and_not_one_the_model_has():
    rng = np.random.default_rng(7)
    jacobian, extra = rng.normal(size=(400, 8)), rng.normal(size=(400, 3))
    extra[:, 2] = jacobian @ rng.normal(size=8)  # a direction the model already takes
    noise = rng.normal(size=400)
    statistic, dof, p, _ = score_test(jacobian, noise, extra)

    # the χ² drop of refitting with the two new columns, computed directly
    def refit(columns):
        return np.sum((noise - columns @ np.linalg.lstsq(columns, noise, rcond=None)[0]) ** 2)

    drop = refit(jacobian) - refit(np.hstack([jacobian, extra[:, :2]]))
    assert dof == 2 and p > 1e-3 and statistic == pytest.approx(drop, rel=1e-9)
    # residual of a fit that lacks β = (0.5, −0.3): r = −Z⊥β + noise (min ‖r + Zβ‖ gives β back)
    beta = np.array([0.5, -0.3, 0.0])
    residual = noise - (extra - jacobian @ np.linalg.lstsq(jacobian, extra, rcond=None)[0]) @ beta
    statistic, dof, p, estimates = score_test(jacobian, residual, extra)
    assert p < 1e-12 and np.allclose(estimates[:2], beta[:2], atol=0.1)
    # a declared spread of the extra parameters as large as β makes them no inadequacy
    assert score_test(jacobian, residual, extra, prior_sd=10.0)[2] > 1e-3
    # the same spread given as the sources' declared columns: the same statistic
    as_declared = score_test(jacobian, residual, extra, declared=extra * 10.0)[0]
    assert as_declared == pytest.approx(score_test(jacobian, residual, extra, prior_sd=10.0)[0], rel=1e-9)
    # columns the model holds whole: no direction is tested, where rounding left one per column before (a set-up's
    # lead model and the lead signature: per-leg estimates of 1e14 ppm in the report)
    held = jacobian @ rng.normal(size=(8, 5))
    assert score_test(jacobian, noise, held)[:3] == (0.0, 0, 1.0)


def test_the_signature_tests_hold_every_declared_source_as_the_statement_draws_it():
    # a fit's residual under each leg's lead at its declared σ and heat mostly shared between the legs: the lead and
    # drift tests refuse at their stated rate; a drift test that took each leg's drift on its own at σ, and the
    # lead no part of its residual, refuses many times more
    rng = np.random.default_rng(13)
    rows, unknowns = 120, 20
    offsets = rng.normal(size=(2 * rows, 6))
    offsets -= 0.9 * offsets.mean(axis=1, keepdims=True)  # the rows see the legs' differences more than their sum
    jacobian = np.column_stack([rng.normal(size=(2 * rows, unknowns - 6)), offsets])
    hours, extensions = np.linspace(0.0, 2.0, rows), rng.uniform(-50.0, 50.0, size=(rows, 6))
    budget = ErrorBudget(lead_ppm=100.0, thermal_drift=0.002)  # 100 ppm for 2σ, 2 µm/h
    q = np.linalg.qr(jacobian)[0]
    lead = np.repeat(extensions, 2, axis=0) * offsets / 1e-3  # whitened, per unit scale
    drift = np.repeat(hours - hours.mean(), 2)[:, None] * offsets / 1e-3  # per mm/h
    refused = {"lead": 0, "drift": 0, "drift on its own": 0}
    draws = 400
    for _ in range(draws):
        heat = thermal_factor() @ rng.normal(size=6) * budget.thermal_drift
        residual = rng.normal(size=2 * rows) + lead @ rng.normal(size=6) * budget.lead_sigma + drift @ heat
        residual -= q @ (q.T @ residual)
        found = diagnose(
            jacobian, residual, lambda x: x / 1e-3, offsets, extensions, hours * 3600.0, 2, budget, dof=2 * rows - 20
        )
        for test in found.tests:
            refused[test.name] += test.p < 0.01
        refused["drift on its own"] += score_test(jacobian, residual, drift, budget.thermal_drift)[2] < 0.01
    assert refused["lead"] / draws < 0.025 and refused["drift"] / draws < 0.025
    assert refused["drift on its own"] / draws > 0.08


def test_the_table_field_admits_the_plates_the_testbed_draws_and_its_peak_to_valley_is_its_own():
    # the testbed's plates (bow, twist, waviness, a dip) are not drawn from the budget's field: the field must still
    # take them for likely shapes, or the χ² test refuses sound runs (a squared exponential gives χ²/n ≈ 2.5 here)
    rng = np.random.default_rng(21)
    flatness, side, nugget = 5e-3, 500.0, 1e-4  # mm: the default table, read to 0.1 µm
    ratios = []
    for seed in range(60):
        points = rng.uniform(-220.0, 220.0, (180, 2))
        heights = TableSurface((side, side), flatness, rng=seed).deviation(points) + rng.normal(0.0, nugget, 180)
        covariance = surface_covariance(points, flatness, side) + nugget**2 * np.eye(180)
        ratios.append(heights @ np.linalg.solve(covariance, heights) / 180)
    assert 0.4 < np.mean(ratios) < 1.2 and np.percentile(ratios, 90) < 1.5
    # flatness is a peak-to-valley: a field of flatness 1 has a median one of 1 over the plate (TABLE_PV_SIGMAS σ;
    # measured on 81 × 81 points, 4.61; this grid of 31 × 31 reads ~2.5 % less of the field's peaks)
    nodes = np.linspace(-0.5 * side, 0.5 * side, 31)
    grid = np.stack(np.meshgrid(nodes, nodes), axis=-1).reshape(-1, 2)
    covariance = surface_covariance(grid, 1.0, side)
    assert covariance[0, 0] == pytest.approx(TABLE_PV_SIGMAS**-2)
    values, vectors = np.linalg.eigh(covariance)
    fields = (vectors * np.sqrt(np.clip(values, 0.0, None))) @ rng.standard_normal((len(grid), 2000))
    assert np.median(np.ptp(fields, axis=0)) == pytest.approx(1.0, rel=0.04)


def test_chi2_is_held_to_the_declared_sources_the_equations_covariance_leaves_out():
    # a fit's residual: white noise and sources at their declared σ (heat, a lead) the whitening does not hold
    rng = np.random.default_rng(11)
    jacobian, declared = rng.normal(size=(300, 20)), rng.normal(size=(300, 6)) * 0.1
    null = residual_null(jacobian, 280, {"heat": declared})
    assert null.sources == ("heat",) and null.mean > 280 + 10 and "expected with the declared heat" in null.expected()
    q = np.linalg.qr(jacobian)[0]
    residuals = rng.normal(size=(4000, 300)) + rng.normal(size=(4000, 6)) @ declared.T
    residuals -= (residuals @ q) @ q.T
    chi2 = np.sum(residuals**2, axis=1)
    p = np.array([null.survival(value) for value in chi2])
    # the test refuses as often as it says it does; the white-noise χ² alone refuses far more
    assert 0.035 < np.mean(p < 0.05) < 0.065 and 0.005 < np.mean(p < 0.01) < 0.02
    assert np.mean([chi2_survival(value, 280) < 0.01 for value in chi2]) > 0.05
    # nothing declared (or nothing the fit cannot take): the plain χ²_ν
    taken = residual_null(jacobian, 280, {"lead": jacobian[:, :3] * 0.1})
    assert taken.survival(300.0) == pytest.approx(chi2_survival(300.0, 280), rel=1e-9)


def test_the_chi2_test_holds_the_heat_the_statement_draws_mostly_shared_between_the_legs():
    # a fit's residual under heat: legs drifting alike (as the statement draws) pass at the stated rate; legs
    # drifting each on its own at the declared σ are more than the declaration carries, and refused
    rng = np.random.default_rng(12)
    rows, unknowns = 120, 20
    offsets = rng.normal(size=(2 * rows, 6))
    offsets -= 0.9 * offsets.mean(axis=1, keepdims=True)  # the rows see the legs' differences more than their sum
    jacobian = np.column_stack([rng.normal(size=(2 * rows, unknowns - 6)), offsets])  # the leg offsets are unknowns
    hours = np.linspace(0.0, 2.0, rows)
    budget = ErrorBudget(lead_ppm=0.0, thermal_drift=0.0005)  # 0.5 µm/h
    null = diagnose(
        jacobian,
        np.zeros(2 * rows),
        lambda x: x / 1e-3,
        offsets,
        np.zeros((rows, 6)),
        hours * 3600.0,
        2,
        budget,
        dof=2 * rows - unknowns,
    ).null
    assert null.sources == ("heat",)
    q = np.linalg.qr(jacobian)[0]
    drift = np.repeat(hours - hours.mean(), 2)[:, None] * offsets / 1e-3  # (m, 6) whitened, per mm/h

    def refused(rates: np.ndarray) -> float:  # (draws, 6) mm/h
        residuals = rng.normal(size=(len(rates), 2 * rows)) + rates @ drift.T
        residuals -= (residuals @ q) @ q.T
        return float(np.mean([null.survival(value) < 0.01 for value in np.sum(residuals**2, axis=1)]))

    alike = rng.normal(size=(2000, 6)) @ thermal_factor().T * budget.thermal_drift
    assert refused(alike) < 0.02
    assert refused(rng.normal(size=(2000, 6)) * budget.thermal_drift) > 0.2


@pytest.mark.slow
def test_over_tolerance_is_refused_and_accept_writes_the_machine_with_its_verdict(design, tmp_path, capsys):
    truth = draw_true_machine(design, 6)
    data = tmp_path / "data.csv"
    _measure(design, truth, cached_design(design, "C1", 3, 60), data)
    out = tmp_path / "calibrated.toml"
    args = ["identify", "--machine", "pmc-design", "--data", str(data), "--out", str(out), "--tolerance-um", "1"]
    assert main(args) == EXIT_REFUSED
    assert "over-tolerance" in capsys.readouterr().err and not out.exists()
    assert main([*args, "--accept"]) == EXIT_REFUSED
    text = out.read_text()
    assert text.startswith("# REFUSED: over-tolerance") and Geometry.load(out).name.endswith("calibrated")
    # without play (this machine has none), declared so: the default tolerance holds
    assert main([*args[:-4], "--out", str(tmp_path / "ok.toml"), "--lost-motion", "0"]) == EXIT_OK


@pytest.mark.slow
def test_lost_motions_are_not_negative(design, tmp_path):
    truth = draw_true_machine(design, 8)
    plan = cached_design(design, "C1", 3, 60)
    result = identify(design, _measure(design, truth, plan, tmp_path / "none.csv"), use=NO_PLAY)  # no backlash
    assert result.status is IdentificationStatus.OK
    assert all(value >= 0.0 for value, _ in result.backlash.values())
    assert result.at_bound and any("ended at its bound" in w for w in result.warnings)


@pytest.mark.slow
def test_design_flags_what_cannot_support_a_calibration(tmp_path, capsys):
    assert main(["design", "--planes", "3", "--per-plane", "15", "--out", str(tmp_path / "d45")]) == EXIT_OK
    err = capsys.readouterr().err
    assert "too-few-equations" in err and "cannot support a calibration" in err
    # the default sensing's machine at use (5 µm of play either way, P3 screws, an hour) is stated near 60 µm:
    # what 180 configurations support, against a tolerance of 80 µm
    d180 = ["design", "--planes", "3", "--per-plane", "60", "--tolerance-um", "80", "--out", str(tmp_path / "d180")]
    assert main(d180) == EXIT_OK
    captured = capsys.readouterr()
    assert "cannot support" not in captured.err and "accuracy over the working volume" in captured.out


# ---------------------------------------------------------------------- the time column
def test_the_time_column_is_optional_and_a_file_without_it_resumes_without_it(tmp_path):
    path = tmp_path / "old.csv"
    with MeasurementWriter(path, 1) as writer:  # a data logger of before: no time_s
        writer.append(0, 0, np.zeros(6), [12.0], [1] * 6)
    with MeasurementWriter(path, 1, resume=True, time=True) as writer:
        writer.append(0, 1, np.ones(6), [12.5], [1] * 6, time=3.0)
    data = read_measurements(path)
    assert data.time is None and len(data) == 2
    timed = tmp_path / "new.csv"
    with MeasurementWriter(timed, 1, time=True) as writer:
        writer.append(0, 0, np.zeros(6), [12.0], [1] * 6, time=1.5)
        writer.append(0, 1, np.ones(6), [12.5], [-1] * 6, time=9.25)
    data = read_measurements(timed)
    np.testing.assert_array_equal(data.time, [1.5, 9.25])
    assert timed.read_text().splitlines()[0].endswith("ind1,time_s,dir1,dir2,dir3,dir4,dir5,dir6")
