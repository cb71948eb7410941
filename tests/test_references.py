"""References of any orientation, mountings and set-ups: the Jacobian, observability and the statement."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import shutil

import numpy as np
import pytest
import scipy.linalg

from calib import Geometry, defaults, forward_kinematics, inverse_kinematics
from calib.acquisition.hardware import SetupMachine
from calib.acquisition.measurements import MeasurementWriter, read_measurements
from calib.acquisition.setup_measurements import read_setup_measurements, setup_groups
from calib.checks.ballbar_plan import Statement
from calib.cli import EXIT_OK, EXIT_REFUSED, EXIT_USAGE, EXIT_USER_ERROR, main
from calib.design import cached_design
from calib.design.mixed import design_rows
from calib.errors import HexcalError
from calib.estimation.accuracy import LEAD_SCALES, PERIODIC_TERMS
from calib.estimation.identification import identify
from calib.estimation.observability import STRUCTURAL_GAUGE
from calib.estimation.reference_equations import (
    DRIFT_RATES,
    SetupRows,
    reference_jacobian,
    reference_values,
    setup_rows,
    touching_poses,
)
from calib.estimation.setup_fit import assess_setup
from calib.estimation.use import UseConditions
from calib.machine.parameters import PARAMETER_NAMES
from calib.machine.workspace import Workspace
from calib.run.contents import RunContents
from calib.run.procedure import run_procedure
from calib.run.setup_procedure import SETUP_BAND, SetupVisits
from calib.setup.budget import ErrorBudget
from calib.setup.references import SETUPS, Certificate, Mounting, Reference, ReferenceSetup, embedded_setup_text
from testbed import HardwareOptions, KinematicTwin, draw_true_machine
from testbed.imperfections import Imperfections, LeadError, ThermalGrowth
from testbed.lab.evaluation import express_in_gauge, screw_errors, tool_point_errors
from testbed.lab.references import (
    ScrewCompensated,
    SetupBench,
    certify,
    draw_true_references,
    measure_on_twin,
    with_certificates,
)
from testbed.profiles import Profile


@pytest.fixture(scope="module")
def machine():
    return Geometry.load("pmc-design")


@pytest.fixture(scope="module")
def plate_rows(machine):
    design = cached_design(machine, "C1", 3, 60)
    return SetupRows(np.zeros(len(design.poses), int), design.plane_of, design.poses)


def _square_rows(machine, plate_rows, per_face=40):
    square = SETUPS["plate+square"]
    faces = [touching_poses(machine, square, t, 0, per_face, rng=t) for t in (1, 2)]
    return SetupRows(
        np.r_[plate_rows.touch, np.full(per_face, 1), np.full(per_face, 2)],
        np.r_[plate_rows.level, np.zeros(2 * per_face, int)],
        np.vstack([plate_rows.poses, *faces]),
    )


def _finite_difference_jacobian(machine, setup, rows, names, step=1e-5, motor=None, pitch=10.0):
    """∂h/∂(unknowns) by central differences: every unknown perturbed in the model it belongs to; a screw's term at
    the motors' positions ``motor`` (default the legs' lengths from encoder zero) and lead ``pitch``."""
    legs = inverse_kinematics(machine, rows.poses)
    motor = legs if motor is None else motor

    def held(geometry, changed_setup, lengths=legs):
        poses = forward_kinematics(geometry, lengths).poses
        return reference_values(geometry, changed_setup, dataclasses.replace(rows, poses=poses))

    def perturbed(name, delta):
        if name in LEAD_SCALES or name in PERIODIC_TERMS:  # the nut's travel for the motor's (the encoders')
            leg, angle = int(name[-1]) - 1, 2.0 * np.pi * motor / pitch
            term = {"lead_sin": np.sin(angle), "lead_cos": np.cos(angle) - 1.0}.get(name[:-1], motor)
            lengths = legs.copy()
            lengths[:, leg] += delta * term[:, leg]
            return held(machine, setup, lengths)
        if name in PARAMETER_NAMES:
            values = machine.parameters([name]) + delta
            return held(Geometry.from_parameters(values, machine, [name]), setup)
        if "@" in name:  # a held value: h − η
            reference, level = name.split("@")
            mine = np.array(
                [
                    setup.touches[t].reference == reference and setup.touches[t].levels[lv] == float(level)
                    for t, lv in zip(rows.touch, rows.level, strict=True)
                ]
            )
            return held(machine, setup) - delta * mine
        owner, what = name.split(".")
        if what in "xyz":
            mountings = tuple(
                dataclasses.replace(m, ball=m.ball + delta * np.eye(3)["xyz".index(what)]) if m.name == owner else m
                for m in setup.mountings
            )
            return held(machine, dataclasses.replace(setup, mountings=mountings))
        first = next(r for r in setup.references if r.square == owner and not r.second_face)
        references = []
        for reference in setup.references:
            normal = reference.normal
            if reference.square == owner and what == "turn":
                c, s = np.cos(delta), np.sin(delta)
                normal = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ normal
            if reference.square == owner and what == "squareness" and reference.second_face:
                normal = normal + delta * first.normal
            references.append(dataclasses.replace(reference, normal=normal))
        return held(machine, dataclasses.replace(setup, references=tuple(references)))

    return np.column_stack([(perturbed(name, step) - perturbed(name, -step)) / (2 * step) for name in names])


@pytest.mark.slow
def test_the_plate_set_up_reproduces_the_c1_design_assessment(machine, plate_rows):
    """The generalised equations on the plate are C1's: the same statement from an independent code path (one way,
    the play met in full: the plate's design for a controller that does not compensate it, without lag unknowns)."""
    design = cached_design(machine, "C1", 3, 60)
    assessment = assess_setup(machine, SETUPS["plate"], plate_rows, both_ways=False)
    assert assessment.rank == assessment.unknowns == 38 and assessment.lost_motions == 0
    uncompensated = design.assessment(use=UseConditions(compensate_play=False)).predicted
    assert assessment.accuracy.max_um == pytest.approx(uncompensated.max_um, rel=1e-6)
    # approached both ways (a set-up's default), each leg's lag is an unknown the alternation determines, and the
    # play compensated as estimated: the plate's design, whose directions are the paper approach's, within 5 %
    both = assess_setup(machine, SETUPS["plate"], plate_rows)
    assert both.rank == both.unknowns == 44 and both.lost_motions == 6 and both.accuracy.play_compensated
    assert both.accuracy.max_um == pytest.approx(design.assessment().predicted.max_um, rel=0.05)
    assert both.accuracy.max_um < assessment.accuracy.max_um - 5.0


def test_the_jacobian_is_the_derivative_of_the_held_quantities(machine, plate_rows):
    setup = dataclasses.replace(SETUPS["plate+square"], periodic_model=True)
    rows = _square_rows(machine, plate_rows, per_face=10)
    picked = np.r_[0:8, 180:200]
    rows = SetupRows(rows.touch[picked], rows.level[picked], rows.poses[picked])
    exact, names = reference_jacobian(machine, setup, rows)
    numeric = _finite_difference_jacobian(machine, setup, rows, names)
    assert np.allclose(exact, numeric, atol=1e-6 * max(1.0, np.abs(exact).max()))
    assert {"stylus-x.x", "square.turn", "square.squareness", "square-y@0", "lead_sin1", "lead_cos6"} <= set(names)
    # the screws' columns at motors off the legs' lengths (a lead, a lag) and another screw lead
    motor = inverse_kinematics(machine, rows.poses) + np.linspace(0.5, 3.0, 6)
    exact, _ = reference_jacobian(machine, setup, rows, motor=motor, pitch=7.0)
    screws = [names.index(n) for n in PERIODIC_TERMS]
    numeric = _finite_difference_jacobian(machine, setup, rows, PERIODIC_TERMS, motor=motor, pitch=7.0)
    assert np.allclose(exact[:, screws], numeric, atol=1e-6 * max(1.0, np.abs(numeric).max()))
    assert not np.allclose(exact[:, screws], reference_jacobian(machine, setup, rows)[0][:, screws], atol=1e-3)


@pytest.mark.parametrize("name", ["plate", "plate+square"])
def test_ranks_and_null_spaces_agree_with_an_independent_svd(machine, plate_rows, name):
    setup = SETUPS[name]
    rows = plate_rows if name == "plate" else _square_rows(machine, plate_rows)
    assessment = assess_setup(machine, setup, rows, gauge=(), both_ways=False)  # the set-up's own unknowns
    numeric = _finite_difference_jacobian(machine, setup, rows, assessment.names)
    if name == "plate+square":  # the certified squareness is a prior, as in the assessment
        prior = np.zeros(len(assessment.names))
        prior[assessment.names.index("square.squareness")] = 1.0
        numeric = np.vstack([numeric, prior])
    singular = np.linalg.svd(numeric, compute_uv=False)
    rank = int(np.sum(singular > singular[0] * 1e-7))
    assert assessment.rank == rank == assessment.unknowns - 4  # the plate's structural gauge, nothing more
    null = scipy.linalg.null_space(numeric, rcond=1e-7)
    angles = scipy.linalg.subspace_angles(assessment.null_space, null)
    assert np.max(angles) < 1e-3
    if name == "plate+square":
        # what the square's placement by hand leaves unseen: the machine and the square turning together
        # (rad against mm: a turn δ moves the joints by ~1000 mm × δ, the square's angle by δ)
        turn = assessment.names.index("square.turn")
        assert np.linalg.norm(assessment.null_space[turn]) > 1e-4


@pytest.mark.slow
def test_a_square_sharpens_the_in_plane_statement(machine, plate_rows):
    square_rows = _square_rows(machine, plate_rows, 60)
    # exact screws: the references, not the lead, set the floor, and the faces see X and Y
    exact = ErrorBudget(lost_motion=0.0, lead_ppm=0.0, lead_periodic=0.0)
    once = UseConditions(lost_motion=0.0, working_period_h=0.0, tool_length=0.0)  # as measured: nothing at use
    plate = assess_setup(machine, SETUPS["plate"], plate_rows, budget=exact, use=once).accuracy
    square = assess_setup(machine, SETUPS["plate+square"], square_rows, budget=exact, use=once).accuracy
    assert square.x_um < 0.8 * plate.x_um and square.y_um < 0.8 * plate.y_um
    assert square.max_um < 0.6 * plate.max_um
    # declared P3 screws: their lead, at use and as it shifts the fit, is most of what is left, the square
    # still better
    assert assess_setup(machine, SETUPS["plate+square"], square_rows).accuracy.max_um < (
        assess_setup(machine, SETUPS["plate"], plate_rows).accuracy.max_um
    )


def test_set_up_files_are_read_and_bad_ones_named(tmp_path):
    text = """
name = "overhead"
description = "a plate above the platform"
[[reference]]
name = "ceiling"
normal = [0, 0, -1]
flatness = 0.003
[[mounting]]
name = "up-probe"
axis = [0, 0, -1]
ball = [128.18, 53.49, -400.0]
[[touch]]
reference = "ceiling"
mounting = "up-probe"
levels = [0, 50]
per_level = 30
"""
    path = tmp_path / "overhead.toml"
    path.write_text(text)
    setup = ReferenceSetup.load(str(path))
    assert setup.reference("ceiling").normal.tolist() == [0.0, 0.0, -1.0]
    assert setup.mounting("up-probe").parameters == ("up-probe.x", "up-probe.y", "up-probe.z")
    for broken, message in (
        (text.replace("normal = [0, 0, -1]", "normal = [0, 0, 0]"), "normal"),
        (text.replace('reference = "ceiling"', 'reference = "floor"'), "no reference 'floor'"),
        (text.replace("flatness = 0.003", "colour = 'grey'"), "colour"),
    ):
        path.write_text(broken)
        with pytest.raises(HexcalError, match=message):
            ReferenceSetup.load(str(path))
    with pytest.raises(HexcalError, match="the probe takes the machine's ball"):
        Mounting("probe", (0, 0, 1), ball=(0, 0, 0))
    with pytest.raises(HexcalError, match="no such set-up file"):
        ReferenceSetup.load(str(tmp_path / "missing.toml"))
    assert Reference("wall", (2.0, 0.0, 0.0)).normal.tolist() == [1.0, 0.0, 0.0]


@pytest.mark.slow
def test_the_setup_command_reports_rank_and_statement(capsys):
    assert main(["setup", "plate+square", "--json"]) == EXIT_OK
    data = json.loads(capsys.readouterr().out)
    assert data["rank"] == data["unknowns"] and data["predicted"]["max_um"] > 0
    assert "docs/accuracy.md holds plate+square+gauge-blocks" in data["caveat"]
    assert "of your own is not measured" in data["caveat"]
    assert set(data["mountings"]) == {"probe", "stylus-x", "stylus-y"}
    assert main(["setup", "granite-cube"]) == EXIT_USER_ERROR
    assert "embedded: plate, plate+square" in capsys.readouterr().err


@pytest.mark.slow
def test_the_setup_command_states_what_is_declared(tmp_path, capsys):
    """``hexcal setup`` takes the machine's declaration as the design and the fit do: the screws' lead sets what a
    periodic model's tables leave (LinuxCNC's 256 entries over the stroke: a 2 mm lead is tabled far more coarsely
    than a 10 mm one); it states no verdict, so it takes no tolerance."""
    path = tmp_path / "periodic.toml"
    path.write_text("periodic_model = true\n" + embedded_setup_text("plate+square"), encoding="utf-8")

    def predicted(*options: str) -> float:
        assert main(["setup", str(path), *options, "--json"]) == EXIT_OK
        return json.loads(capsys.readouterr().out)["predicted"]["max_um"]

    assert predicted("--lead-pitch-mm", "2") > predicted() + 3.0
    assert main(["setup", str(path), "--tolerance-um", "5"]) == EXIT_USAGE
    assert "unrecognized arguments: --tolerance-um" in capsys.readouterr().err


# ---------------------------------------------------------------------- measured on the virtual lab
def _exact(setup):
    """The set-up with perfect references (no map): what exact data need."""
    return dataclasses.replace(setup, references=tuple(dataclasses.replace(r, flatness=0.0) for r in setup.references))


EXACT = ErrorBudget(
    indicator_noise=0.0,
    indicator_resolution=0.0,
    flatness=0.0,
    encoder_resolution=0.0,
    lost_motion=0.0,
    lead_ppm=0.0,
    lead_periodic=0.0,
)


def _measure(machine, truth, setup, seed, lead=None, sensing=None, periodic=None, drift=None):
    """``periodic``: each screw's periodic error, (amplitude µm, phase rad) of (6,) each; ``drift``: each leg's
    drift (6,) µm/h, over a session timed as the precision profile's (dwells, table changes, mountings)."""
    options = sensing or HardwareOptions.ideal()
    references = draw_true_references(setup, machine, truth, seed)
    amplitude, phase = (np.zeros(6), np.zeros(6)) if periodic is None else periodic
    screws = LeadError(np.zeros(6) if lead is None else lead, amplitude, 10.0, phase)
    thermal = ThermalGrowth(drift_um_per_hour=np.zeros(6) if drift is None else drift)
    timing = Profile.load("precision").resolve(0).timing if drift is not None else Imperfections().timing
    imperfections = Imperfections(lead=screws, thermal=thermal, timing=timing)
    data = measure_on_twin(truth, machine, references, design_rows(machine, setup, seed), options, imperfections, seed)
    return references, data, imperfections


@pytest.fixture(scope="module")
def exact_square(machine):
    """plate+square's exact data on the twin (seed 3) and its fit: the set-up, the truth, its references, the rows and
    the fit, which several tests read."""
    setup = _exact(SETUPS["plate+square"])
    truth = draw_true_machine(machine, 3)
    references, data, _ = _measure(machine, truth, setup, 3)
    return setup, truth, references, data, identify(machine, data, setup=setup, budget=EXACT)


@pytest.mark.slow
def test_exact_data_on_a_square_give_the_true_machine_mountings_and_square(machine, exact_square):
    _, truth, references, _, fit = exact_square
    assert fit.converged and fit.chi2 < 10.0  # against the model floor's σ of 1 nm: sub-nanometre residuals
    expected = express_in_gauge(truth, machine, STRUCTURAL_GAUGE)
    names = [n for n in fit.parameters if n in PARAMETER_NAMES]
    assert np.abs(fit.values[: len(names)] - expected.parameters(names)).max() < 1e-4
    # the square's turn is seen against the machine's frame (the gauge turns the truth by B2y's angle)
    for mounting in references.setup.mountings:
        for axis, name in enumerate(mounting.parameters):
            assert fit.values[fit.parameters.index(name)] == pytest.approx(mounting.ball[axis], abs=1e-4)


@pytest.mark.slow
def test_the_lead_model_needs_a_length_standard_and_gauge_blocks_give_each_leg(machine, plate_rows):
    """Each leg's lead scale needs a length standard; its periodic screw error does not. On exact data both are
    recovered, the calibrated machine hands them to the controller, and its compensation (exact, and as
    LinuxCNC's tables of 256 entries interpolate it) puts the tool where commanded."""

    blocks = dataclasses.replace(SETUPS["plate+gauge-blocks"], periodic_model=True)
    without = dataclasses.replace(blocks, standards=())
    unseen = assess_setup(machine, without, plate_rows)
    assert unseen.rank == unseen.unknowns - 1  # a lead common to every leg is an exact scale of the machine
    direction = unseen.null_space[[unseen.names.index(n) for n in LEAD_SCALES], 0]
    assert np.all(np.sign(direction) == np.sign(direction[0])) and np.ptp(direction) < 0.2 * np.abs(direction).max()
    seen = assess_setup(machine, blocks, plate_rows)
    assert seen.rank == seen.unknowns
    truth = draw_true_machine(machine, 4)
    periodic_rows = [unseen.names.index(n) for n in PERIODIC_TERMS]
    assert np.abs(unseen.null_space[periodic_rows]).max() < 1e-6  # the periodic error is seen without the standard
    lead = np.array([50.0, -40.0, 30.0, -20.0, 10.0, -50.0])
    periodic = np.array([2.0, 1.0, 0.5, 1.5, 2.5, 1.0]), np.linspace(0.5, 5.5, 6)  # µm, rad
    _, data, imperfections = _measure(machine, truth, _exact(blocks), 4, lead, periodic=periodic)
    fit = identify(machine, data, setup=_exact(blocks), budget=EXACT)
    estimated, _ = fit.lead_ppm()
    assert np.allclose(estimated, lead, atol=0.05)
    # the fit holds each leg's lead: no lead signature is tested (its sliver outside the fit read 1e5 ppm per leg)
    assert {test.name for test in fit.signatures} == {"drift", "joints"}  # plate+square's has "lead" too (below)
    amplitude, _, phase = fit.periodic_um()
    np.testing.assert_allclose(amplitude, periodic[0], rtol=0, atol=1e-3)
    np.testing.assert_allclose(np.angle(np.exp(1j * (phase - periodic[1]))), 0.0, rtol=0, atol=1e-3)
    held = screw_errors(fit, imperfections.lead)  # a virtual run's summary: each screw against the truth
    assert np.abs(held.lead_ppm).max() < 0.05 and np.max(held.periodic_um) < 2e-3
    # the calibrated machine carries them to the controller ([controller] lead1…6, lead_sin…, LinuxCNC's COMP_FILEs)
    screws = fit.geometry.screw_compensation
    np.testing.assert_allclose(screws.scales, estimated * 1e-6, rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.hypot(screws.sine, screws.cosine), amplitude * 1e-3, rtol=0, atol=1e-12)

    def worst(compensation):
        with KinematicTwin(truth, HardwareOptions.ideal(), rng=0, imperfections=imperfections) as twin:
            controlled = twin if compensation is None else ScrewCompensated(twin, compensation)
            truth_in_gauge = express_in_gauge(truth, machine, STRUCTURAL_GAUGE)
            poses = Workspace().poses(fit.geometry)
            return tool_point_errors(controlled, truth, truth_in_gauge, fit.geometry, poses).accuracy().max_um

    assert worst(screws) < 0.05  # the controller's compensation puts the tool where commanded
    table = fit.geometry.screw_table  # as LinuxCNC's tables interpolate it: 8.4 entries per screw lead
    assert 0.0 < table.table_residual() < 0.25e-3 and worst(table) < 1.0
    assert worst(None) > 10.0


@pytest.mark.slow
def test_the_drift_model_takes_the_legs_drift_off_the_leads_and_the_machine(machine):
    """Exact data of plate+gauge-blocks over a session (half an hour of machine time) on a twin whose legs
    drift, each at its own rate: without the drift model the drift reads as lead (more than 5 ppm) and geometry; with it
    (``drift_model = true``) each leg's rate is found, and the leads and the machine are the truth's."""
    setup = _exact(SETUPS["plate+gauge-blocks"])
    truth = draw_true_machine(machine, 7)
    lead, drift = np.array([30.0, -20.0, 10.0, 0.0, -10.0, 20.0]), np.array([4.0, -3.0, 6.0, 2.0, -5.0, 1.0])
    _, data, imperfections = _measure(machine, truth, setup, 7, lead, drift=drift)
    assert np.ptp(data.time) > 1800.0
    plain = identify(machine, data, setup=setup, budget=EXACT)
    modelled = dataclasses.replace(setup, drift_model=True)
    fit = identify(machine, data, setup=modelled, budget=EXACT)
    assert fit.converged and fit.chi2 < 10.0 < plain.chi2  # the drift explained, to the model floor's σ of 1 nm
    rates = np.array([fit.values[fit.parameters.index(name)] for name in DRIFT_RATES]) * 1e3
    np.testing.assert_allclose(rates, drift, rtol=0, atol=0.01)
    assert [fit.unit(name) for name in DRIFT_RATES] == ["mm/h"] * 6
    assert np.abs(screw_errors(fit, imperfections.lead).lead_ppm).max() < 0.1
    assert np.abs(screw_errors(plain, imperfections.lead).lead_ppm).max() > 5.0
    expected = express_in_gauge(truth, machine, STRUCTURAL_GAUGE)
    names = [n for n in fit.parameters if n in PARAMETER_NAMES and not n.startswith("q_off")]
    assert np.abs(fit.values[[fit.parameters.index(n) for n in names]] - expected.parameters(names)).max() < 1e-4
    # the leg offsets are the legs' at the session's mean time: the drift since machine time 0 in them
    offsets = [fit.parameters.index(f"q_off{leg}") for leg in range(1, 7)]
    at_mean = expected.leg_offsets + drift * 1e-3 * data.time.mean() / 3600.0
    np.testing.assert_allclose(fit.values[offsets], at_mean, rtol=0, atol=1e-4)
    # the drift signature is the model's own now: not tested
    assert {test.name: test.dof for test in fit.signatures}["drift"] == 0
    with pytest.raises(HexcalError, match=r"drift model .* needs each row's machine time"):
        identify(machine, dataclasses.replace(data, time=None), setup=modelled, budget=EXACT)


@pytest.mark.slow
def test_a_step_on_the_square_determines_each_leg_s_lead_to_5_ppm_where_heights_alone_do_not(machine):
    """The lead model's σ per leg under the error model (the paper's sensing, screws otherwise exact), and one
    twin run of the step set-up within 3σ of ±50 ppm true leads (docs/setups.md runs 50)."""
    screws_exact = ErrorBudget(lost_motion=0.0, lead_ppm=0.0, lead_periodic=0.0)
    sigma = {}
    for name in ("plate+gauge-blocks", "plate+square+gauge-blocks"):
        setup = SETUPS[name]
        assessment = assess_setup(machine, setup, design_rows(machine, setup, 0), budget=screws_exact)
        sigma[name] = np.array([assessment.sigma(n) for n in LEAD_SCALES]) * 1e6
    assert sigma["plate+square+gauge-blocks"].max() <= 5.0 < sigma["plate+gauge-blocks"].max()
    setup = SETUPS["plate+square+gauge-blocks"]
    truth = draw_true_machine(machine, 6)
    lead = np.random.default_rng(6).uniform(-50.0, 50.0, 6)
    _, data, _ = _measure(machine, truth, setup, 6, lead, sensing=HardwareOptions())
    fit = identify(machine, data, setup=setup, budget=screws_exact)
    estimated, spread = fit.lead_ppm()
    assert spread.max() <= 5.0 and np.all(np.abs(estimated - lead) < 3.0 * spread)


@pytest.mark.slow
def test_certificates_round_trip_and_take_the_map_out(machine, tmp_path):

    setup = SETUPS["plate+square"]  # real maps: 5 µm plate, 2 µm faces
    truth = draw_true_machine(machine, 5)
    sensing = dataclasses.replace(HardwareOptions.ideal(), indicator_travel=25.0)
    references, data, _ = _measure(machine, truth, setup, 5, sensing=sensing)
    plain = identify(machine, data, setup=setup, budget=dataclasses.replace(EXACT, flatness=5e-3))
    certificates = {r.name: certify(references, r.name, uncertainty=0.0, spacing=5.0, rng=0) for r in setup.references}
    path = tmp_path / "plate.csv"
    path.write_text(certificates["plate"].to_csv())
    back = Certificate.read(path)
    probe = np.array([[10.0, -20.0], [100.0, 3.0]]) + certificates["plate"].origin
    assert np.allclose(back.at(probe), certificates["plate"].at(probe), atol=1e-9)
    certified = identify(machine, data, setup=with_certificates(setup, certificates), budget=EXACT)
    expected = express_in_gauge(truth, machine, STRUCTURAL_GAUGE)
    names = [n for n in plain.parameters if n in PARAMETER_NAMES]

    def worst(fit):
        return np.abs(fit.values[: len(names)] - expected.parameters(names)).max()

    assert worst(certified) < 0.3 * worst(plain)  # the maps were most of what stood between the data and the truth
    path.write_text("x_mm,y_mm,deviation_um\n0,0,1\n")
    with pytest.raises(HexcalError, match="uncertainty_um"):
        Certificate.read(path)


# ---------------------------------------------------------------------- one design over a mixed set-up
@pytest.fixture(scope="module")
def mixed(machine):
    from calib.design.mixed import design_setup

    return design_setup(machine, SETUPS["plate+square"], rng=3)


def test_a_mixed_design_fills_every_touch_and_reaches_the_pools_rank(machine, mixed):
    setup = SETUPS["plate+square"]
    counts = {
        (t, lv): int(np.sum((mixed.rows.touch == t) & (mixed.rows.level == lv)))
        for t, lv in {(t, lv) for t, touch in enumerate(setup.touches) for lv in range(len(touch.levels))}
    }
    assert all(counts[(t, lv)] == setup.touches[t].per_level for t, lv in counts)
    assert {step.phase for step in mixed.history} == {"greedy", "augment"}
    assert len({(step.touch, step.level) for step in mixed.history if step.phase == "greedy"}) >= 3  # across all
    # the rank an independent SVD finds in the chosen rows (gauge removed, the squareness prior added)
    assessment = assess_setup(machine, setup, mixed.rows)
    # approached both ways: the lost motions are unknowns the approach determines, not the poses
    assert mixed.rank + 6 == assessment.rank == assessment.unknowns and assessment.lost_motions == 6
    # chosen, not drawn: better conditioned and a sharper statement than the same counts drawn at random
    drawn = setup_rows(machine, setup, rng=3)  # every touch drawn at random
    faces = drawn.touch > 0
    random_faces = SetupRows(
        np.r_[mixed.rows.touch[mixed.rows.touch == 0], drawn.touch[faces]],
        np.r_[mixed.rows.level[mixed.rows.touch == 0], drawn.level[faces]],
        np.vstack([mixed.rows.poses[mixed.rows.touch == 0], drawn.poses[faces]]),
    )
    assert assessment.accuracy.max_um < assess_setup(machine, setup, random_faces).accuracy.max_um


@pytest.mark.slow
def test_design_and_observe_take_a_set_up(tmp_path, capsys):
    import tomllib

    folder = tmp_path / "square-design"
    assert main(["design", "--setup", "plate+square", "--seed", "3", "--out", str(folder), "--json"]) == EXIT_OK
    printed = json.loads(capsys.readouterr().out)
    written = tomllib.loads((folder / "design.toml").read_text())
    assert written["kind"] == "setup" and written["setup_name"] == "plate+square"
    assert {key: printed[key] for key in written} == json.loads(json.dumps(written))
    lines = (folder / "configurations.csv").read_text().splitlines()
    assert (
        len(lines) - 1
        == written["configurations"]
        == sum(t.per_level * len(t.levels) for t in SETUPS["plate+square"].touches)
    )
    assert lines[0].startswith("touch,reference,mounting,level_mm,wx")
    assert {line.split(",")[1] for line in lines[1:]} == {"plate", "square-x", "square-y"}
    # a plate-only command refuses it with a reason, not a traceback
    assert main(["commission", "--twin", "--design", str(folder), "--out", str(tmp_path / "run")]) == EXIT_USER_ERROR
    assert "a set-up design" in capsys.readouterr().err
    # --setup and --constraint exclude each other
    assert main(["observe", "--setup", "plate+square", "--constraint", "C1"]) == EXIT_USER_ERROR
    assert "give one of them" in capsys.readouterr().err
    # the plate alone is the plate's own observability: --setup plate is --constraint C1
    assert main(["observe", "--setup", "plate", "--seed", "3", "--json"]) == EXIT_OK
    plate = json.loads(capsys.readouterr().out)
    assert main(["observe", "--constraint", "C1", "--seed", "3", "--json"]) == EXIT_OK
    assert plate == json.loads(capsys.readouterr().out)


@pytest.mark.slow
def test_a_set_up_measurement_file_round_trips_and_identify_takes_it(machine, tmp_path, capsys):
    from calib.acquisition.setup_measurements import read_setup_measurements, save_setup_measurements

    setup = SETUPS["plate+square"]
    truth = draw_true_machine(machine, 4)
    _, data, _ = _measure(machine, truth, setup, 4, sensing=HardwareOptions())
    path = save_setup_measurements(tmp_path / "measurements.csv", setup, data, travel=25.0)
    header = path.read_text().splitlines()[0]
    assert header.endswith(",ind1," + ",".join(f"dir{i}" for i in range(1, 7)) + ",reference,mounting")
    again = read_setup_measurements(path, setup, travel=25.0)
    np.testing.assert_array_equal(again.touch, data.touch)
    np.testing.assert_array_equal(again.level, data.level)
    np.testing.assert_allclose(again.offsets, data.offsets, rtol=0, atol=1e-9)
    # approached both ways: every leg ends each configuration extending or, every other one, retracting
    np.testing.assert_array_equal(again.directions, data.directions)
    assert again.directions.shape == (len(data.dq), 6) and set(np.unique(again.directions)) == {-1, 1}
    assert np.all(again.directions == again.directions[:, :1])  # every leg alike: the approach's side
    # a file of the earlier format, without the directions, still reads
    older = save_setup_measurements(
        tmp_path / "older.csv", setup, dataclasses.replace(data, directions=None), travel=25.0
    )
    assert older.read_text().splitlines()[0].endswith(",ind1,reference,mounting")
    assert read_setup_measurements(older, setup, travel=25.0).directions is None
    out = tmp_path / "calibrated.toml"
    argv = ["identify", "--setup", "plate+square", "--machine", "pmc-design", "--data", str(path), "--out", str(out)]
    code = main([*argv, "--tolerance-um", "1000", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert report["converged"] and report["status"] in ("ok", "model-inadequate")
    assert (code == EXIT_OK) == (report["status"] == "ok") and out.exists() == report["accepted"]
    assert {"stylus-x.x", "square.turn", "plate@0"} <= set(report["values"])
    if out.exists():
        expected = express_in_gauge(truth, machine, STRUCTURAL_GAUGE)
        names = [n for n in PARAMETER_NAMES if n not in STRUCTURAL_GAUGE]
        sigma = np.array([report["standard_errors"][n] for n in names])
        errors = Geometry.load(out).parameters(names) - expected.parameters(names)
        assert np.all(np.abs(errors) <= 4 * sigma + 1e-3)  # within the fit's own uncertainty
    # what is not a set-up's file, or not this set-up's, is named
    plate = tmp_path / "plate.csv"
    plate.write_text("plane,config,dq1,dq2,dq3,dq4,dq5,dq6,ind1\n0,0,0,0,0,0,0,0,12.5\n")
    assert main([*argv[:6], str(plate), "--out", str(tmp_path / "x.toml")]) == EXIT_USER_ERROR
    assert "no reference,mounting columns" in capsys.readouterr().err
    wrong = tmp_path / "wrong.csv"
    lines = path.read_text().splitlines()
    wrong.write_text("\n".join([lines[0], lines[1].replace(",plate,probe", ",square-x,probe"), *lines[2:]]) + "\n")
    assert main([*argv[:6], str(wrong), "--out", str(tmp_path / "y.toml")]) == EXIT_USER_ERROR
    assert "row 1: plane 0 of set-up 'plate+square' is probe on plate" in capsys.readouterr().err


@pytest.mark.slow
def test_the_set_up_procedure_drives_the_protocol_and_writes_what_it_measured(machine, tmp_path):
    # operator steps once per (touch, level), a touch-off from commanded poses far off the true faces, every
    # row in a measurement file that reads back as the data; a machine without references is refused
    setup = SETUPS["plate+square"]
    truth = draw_true_machine(machine, 4)
    references = draw_true_references(setup, machine, truth, 4)
    rows = design_rows(machine, setup, 4)
    keep = np.concatenate([np.flatnonzero((rows.touch == t) & (rows.level == lv))[:5] for t, lv in setup_groups(setup)])
    poses = rows.poses[keep].copy()
    for k, t in enumerate(rows.touch[keep]):  # commanded 20 mm off the faces, alternately either side
        if t > 0:
            poses[k, 3:] += (20.0 if k % 2 else -20.0) * np.asarray(setup.reference(setup.touches[t].reference).normal)
    rows = SetupRows(rows.touch[keep], rows.level[keep], poses)
    events = []
    path = tmp_path / "setup.csv"
    with KinematicTwin(truth, HardwareOptions(), rng=4) as twin:
        twin.log_event = lambda text, level="INFO": events.append(text)
        bench = SetupBench(twin, references, 0.3e-3, 1e-3, 25.0, rng=4)
        assert isinstance(bench, SetupMachine) and not isinstance(twin, SetupMachine)
        read, saturated = bench.read_indicators, []
        bench.read_indicators = lambda: saturated.append(not (r := read()).ok) or r
        with MeasurementWriter(path, 1, directions=False, time=True, setup=True) as writer:
            visits = SetupVisits(machine, setup, rows, travel=25.0)
            run_procedure(bench, visits, writer)
            data = visits.data()
        with pytest.raises(HexcalError, match="cannot be given a set-up's references"):
            run_procedure(twin, SetupVisits(machine, setup, rows))
    steps = [e for e in events if e.startswith("operator:")]
    assert len([e for e in steps if "placed" in e]) == len(setup_groups(setup))
    assert [e for e in steps if "mounted" in e] == [f"operator: mounted the {m.name}" for m in setup.mountings]
    assert len(data.dq) >= len(rows.poses) - 2 and np.abs(data.offsets).max() <= SETUP_BAND
    # the faces' rows started 20 mm off, the plunger free or bottomed out: the touch-off found them
    assert np.count_nonzero(data.touch > 0) >= 8
    assert sum(saturated) >= 5  # readings out of travel on the way
    back = read_setup_measurements(path, setup, 25.0)
    assert np.array_equal(back.touch, data.touch) and np.array_equal(back.level, data.level)
    assert np.allclose(back.dq, data.dq, atol=1e-9) and np.allclose(back.offsets, data.offsets, atol=1e-9)
    assert read_measurements(path).time is not None


#: A set-up run on the twin; its statement at use is ≈ 55 µm (docs/accuracy.md), held to 80 µm so that the checks of
#: an accepted calibration run.
SETUP_RUN = ["commission", "--setup", "plate+square", "--twin", "--seed", "2", "--tolerance-um", "80"]


@pytest.fixture(scope="module")
def setup_twin_run(tmp_path_factory):
    """One virtual set-up run (plate+square, twin, seed 2) that several tests read: its folder, exit status and
    what ``--json`` printed."""
    run = tmp_path_factory.mktemp("setup-run") / "run"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main([*SETUP_RUN, "--out", str(run), "--json"])
    return run, code, json.loads(printed.getvalue())


def test_commission_over_a_set_up_on_the_twin_states_its_accuracy_beside_the_truth(setup_twin_run, tmp_path, capsys):
    shared, code, summary = setup_twin_run
    run = tmp_path / "run"
    shutil.copytree(shared, run)  # this test removes files: its own copy
    argv = [*SETUP_RUN, "--out", str(run)]
    assert summary == json.loads((run / "summary.json").read_text())
    assert summary["kind"] == "setup-commission" and summary["setup"] == "plate+square" and summary["converged"]
    assert (code == EXIT_OK) == (summary["status"] == "ok") and (run / "calibrated.toml").exists() == summary[
        "accepted"
    ]
    assert summary["configurations_accepted"] >= 0.9 * summary["configurations_planned"]
    predicted, true = summary["accuracy"]["predicted"], summary["accuracy"]["true"]
    assert predicted["max_um"] > 0.0 and 0.0 < true["max_um"] < 1.5 * predicted["max_um"]
    assert summary["recording"] == "run.rrd"
    for name in ("settings.json", "truth.toml", "measurements.csv", "design/design.toml", "run.rrd", "report.md"):
        assert (run / name).is_file(), name
    # what a plate run checks, a set-up run checks too: the validation line on its plate and the ballbar
    assert summary["validation_calibrated_pv_um"] < 0.2 * summary["validation_design_pv_um"]
    assert set(json.loads((run / "validation.json").read_text())) == {"design", "calibrated"}
    assert set(summary["ballbar"]) == {"xy", "yz", "zx"}
    measured = [c for c in summary["ballbar"].values() if None not in (c["calibrated_um"], c["design_um"])]
    assert measured and all(circles["calibrated_um"] < circles["design_um"] for circles in measured)
    # the run's measurements are a set-up's file: identify --setup gives the run's statement from it
    again = tmp_path / "again.toml"
    data = str(run / "measurements.csv")
    identify = ["identify", "--setup", "plate+square", "--machine", "pmc-design", "--data", data, "--json"]
    # declared as the run declared its machine (its profile's class: identification.json says it)
    declared = json.loads((run / "identification.json").read_text())
    budget, use = declared["budget_mm"], declared["use"]
    identify += ["--lead-ppm", repr(budget["lead_ppm"]), "--lead-periodic-um", repr(budget["lead_periodic"] * 1e3)]
    identify += ["--drift-um-per-hour", repr(budget["thermal_drift"] * 1e3)]
    identify += ["--joint-offset-um", repr(use["joint_offset"] * 1e3), "--lost-motion", repr(use["lost_motion"] * 1e3)]
    assert main([*identify, "--out", str(again)]) in (EXIT_OK, EXIT_REFUSED)
    report = json.loads(capsys.readouterr().out)
    assert report["accuracy"]["predicted"]["max_um"] == pytest.approx(predicted["max_um"], rel=1e-6)
    # a set-up names its own references and design, and is virtual only for now
    assert main([*argv[:3], "--constraint", "C3", "--out", str(tmp_path / "x")]) == EXIT_USER_ERROR
    assert "--setup plate+square with --constraint" in capsys.readouterr().err
    assert main([*argv[:3], "--design", str(run / "design"), "--out", str(tmp_path / "y")]) == EXIT_USER_ERROR
    assert "a virtual set-up run designs itself" in capsys.readouterr().err
    assert "accuracy.png" in (run / "report.md").read_text() and (run / "accuracy.png").is_file()
    assert "| true |" in (run / "report.md").read_text()  # the truth beside the statement
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
    # the report is rebuilt from the folder alone, as a plate run's is (in the folder the run wrote it in)
    written = (shared / "report.md").read_text()
    (shared / "report.md").unlink()
    assert main(["report", str(shared)]) == EXIT_OK
    assert (shared / "report.md").read_text() == written
    # a set-up run folder from before set-up runs kept identification.json: said, with what to do, not a traceback
    (run / "identification.json").unlink()
    assert main(["report", str(run)]) == EXIT_USER_ERROR
    said = capsys.readouterr().err
    assert "identify --setup plate+square" in said and "internal error" not in said


def test_one_report_serves_a_set_up_run_with_the_plate_s_verdict(setup_twin_run):
    """A set-up run's report is the plate's report (calib.run.report.write_report): the same verdict lines,
    its worst rows named as the set-up's rows, the error model, the files; beside them the set-up's own tables."""
    import calib.run.report

    run, _, summary = setup_twin_run
    assert summary["converged"]
    report = (run / "report.md").read_text()
    verdict = report.split("\n## Verdict\n", 1)[1].split("\n## ", 1)[0]
    said = [line for line in verdict.splitlines() if line.startswith("- ")]
    assert said[0].startswith(f"- **{summary['status']}**; calibrated machine written: ")
    assert said[1].startswith(f"- equations {summary['equations']} for {summary['unknowns']} unknowns (")
    assert said[2].startswith(f"- model adequacy: χ² = {summary['chi2']:.4g} for ν = {summary['dof']} degrees")
    # χ² sums the readings' residuals and the square's prior (its certified squareness): ν counts both, as its test
    fit = json.loads((run / "identification.json").read_text())
    assert fit["priors"] == 1 and summary["dof"] == summary["equations"] + 1 - summary["unknowns"]
    assert fit["chi2_null"]["dof"] == summary["dof"]
    assert said[3].startswith("- worst rows: largest normalised residuals: row ") and " on plate at " in said[3]
    assert any(line.startswith("- signature of the legs' extensions: χ² = ") for line in said)
    # a signature the model's unknowns hold in full (a lead model's own lead) is said not tested, not as a χ² of 0
    contents = RunContents.load(run)
    held = [dataclasses.replace(test, statistic=0.0, dof=0, p=1.0) for test in contents.identification.signatures]
    ident = dataclasses.replace(contents.identification, signatures=held)
    contents = dataclasses.replace(contents, identification=ident)
    untested = [line for line in calib.run.report._verdict_lines(contents) if line.startswith("- signature of ")]
    assert untested and all(line.endswith(": not tested, the model's unknowns hold all of it") for line in untested)
    predicted = summary["accuracy"]["predicted"]["max_um"]
    assert said[-1].startswith(f"- accuracy over the working volume: predicted {predicted:.3g} µm against the")
    assert "![residuals](residuals.png)" in verdict and (run / "residuals.png").is_file()
    for section in ("## Set-up", "## Rank and gauge", "## Accuracy over the working volume", "## Unknowns"):
        assert f"\n{section}\n" in report, section
    for section in ("## What limits the result", "## Files", "## Next steps"):
        assert f"\n{section}\n" in report, section
    assert "## Parameters (paper Table 2" not in report  # the plate's own: a set-up's unknowns have their table
    assert "\n## Validation (paper Fig. 10)\n" in report  # the plate's line, run on the set-up's plate
    assert not hasattr(calib.run.report, "write_setup_report")  # one function, not two


def _directions(run):
    """Each row's recorded last direction per leg (n, 6) in a run's measurement file."""
    return read_measurements(run / "measurements.csv").directions


def test_the_periodic_model_identifies_each_screw_s_periodic_error_and_hands_it_to_the_controller(setup_twin_run):
    """A set-up with ``periodic_model`` (here plate+square's measurements on the twin, the precision profile: 1 µm
    per screw at a random phase, re-identified as the run declared its machine) finds each screw's periodic error
    within 0.3 µm and 3σ; the calibrated machine carries it; the equations' budget no longer holds it as noise; and
    the ballbar's bands draw the statement again, with what the controller's tables leave of it."""
    from calib.acquisition.setup_measurements import read_setup_measurements
    from calib.run.record import load_identification

    run, _, _ = setup_twin_run
    declared = load_identification(run)  # without the periodic model: the declared class's v2πp as noise
    setup = dataclasses.replace(SETUPS["plate+square"], periodic_model=True)
    data = read_setup_measurements(run / "measurements.csv", setup, defaults.sensing().indicator_travel)
    machine = Geometry.load("pmc-design")
    fit = identify(machine, data, setup=setup, budget=declared.budget, use=declared.use, tolerance=0.08)
    assert fit.success, fit.message
    true = Profile.load(run / "profile.toml").resolve(2).lead  # the run's seed
    truth = np.r_[true.periodic_um * np.cos(true.phase_rad), true.periodic_um * np.sin(true.phase_rad)]
    columns = [fit.parameters.index(name) for name in PERIODIC_TERMS]
    estimated, sigma = fit.values[columns] * 1e3, fit.standard_errors[columns] * 1e3
    error = estimated - truth
    assert np.all(np.abs(error) < 0.3) and np.all(np.abs(error) < 3.0 * sigma + 0.05), (error, sigma)
    held = screw_errors(fit, true)  # what a virtual run's summary holds of it: each leg's distance from the truth
    np.testing.assert_allclose(held.periodic_um, np.hypot(error[:6], error[6:]), rtol=0, atol=1e-9)
    assert held.lead_ppm is None and np.all(np.array(held.periodic_sigma_um) > 0.0)
    screws = fit.geometry.screw_compensation
    assert screws.scales is None and screws.periodic and screws.pitch == 10.0  # no length standard: no lead
    np.testing.assert_allclose(np.r_[screws.sine, screws.cosine] * 1e3, estimated, rtol=0, atol=1e-8)
    assert declared.budget.lead_periodic > 0.0 and fit.budget.lead_periodic == 0.0
    assert fit.accuracy.max_um < declared.accuracy.max_um  # the periodic error out of the statement, its estimate in
    statement = Statement.of(fit, fit.geometry)
    assert statement.budget.lead_periodic > 0.0 and statement.notes[0].startswith("the screws were estimated")
    assert statement.recomputed_um() == pytest.approx(fit.accuracy.max_um, rel=1e-9)


def test_a_set_up_run_approached_both_ways_estimates_each_leg_s_lost_motion(setup_twin_run):
    """The set-up's default approach alternates from below and from above: every leg's lost motion is estimated,
    near the twin's, and the controller compensates it (the statement, and the calibrated machine's backlash)."""

    run, _, summary = setup_twin_run
    directions = _directions(run)
    assert all(set(np.unique(directions[:, leg])) == {-1, 1} for leg in range(6))
    assert summary["approach"] == "paper"
    true = Profile.load(run / "profile.toml").resolve(2).backlash.lost_motion * 1e3  # µm, the run's seed
    estimated = summary["backlash_um"]
    assert sorted(estimated) == [f"leg{leg}" for leg in range(1, 7)]
    for leg, truth in zip(sorted(estimated), true, strict=True):
        lost, error = estimated[leg]["lost_motion"], estimated[leg]["standard_error"]
        assert 0.0 < error < 2.0 and abs(lost - truth) <= 3.0 * error, (leg, lost, error, truth)
    assert summary["accuracy"]["predicted"]["play_compensated"] is True
    assert summary["accepted"]
    play = Geometry.load(run / "calibrated.toml").play_compensation
    assert play is not None
    np.testing.assert_allclose(play * 1e3, [estimated[f"leg{leg}"]["lost_motion"] for leg in range(1, 7)])


def test_a_set_up_run_approached_one_way_estimates_no_lost_motion(setup_twin_run, tmp_path, capsys):
    """The unidirectional approach over a set-up: every leg from below, no lost motion estimated, the play met in
    full (the design is the shared run's, from the cache)."""
    from testbed.lab.commission import CommissionSettings, run_commissioning

    settings = CommissionSettings(physics=False, setup="plate+square", seed=2, recording=False, tolerance=0.08)
    result = run_commissioning(dataclasses.replace(settings, approach="unidirectional"), tmp_path / "run", report=False)
    summary = result.summary
    assert summary["approach"] == "unidirectional" and summary["converged"]
    assert np.all(_directions(tmp_path / "run") == 1)
    assert summary["backlash_um"] == {} and summary["accuracy"]["predicted"]["play_compensated"] is False
    if result.identification.geometry is not None:
        assert result.identification.geometry.play_compensation is None
    # the command line takes the approach with a set-up (what it refuses is the plate's comparison of both)
    argv = [*SETUP_RUN, "--approach", "unidirectional", "--compare-approaches", "--out", str(tmp_path / "x")]
    assert main(argv) == EXIT_USER_ERROR
    said = capsys.readouterr().err
    assert "--compare-approaches" in said and "--approach" not in said.replace("--compare-approaches", "")


def test_a_set_up_design_is_searched_once_and_read_back_from_the_cache_to_the_bit(machine, tmp_path, monkeypatch):
    import functools

    from calib.design import mixed

    # a key of this test's own (the plate's C1 design, which the set-up's search starts from, stays shared)
    monkeypatch.setattr(mixed, "SETUP_CACHE_VERSION", f"{mixed.SETUP_CACHE_VERSION}-{tmp_path.name}")
    monkeypatch.setattr(mixed, "design_setup", functools.partial(mixed.design_setup, candidates=4))  # a quick one
    setup = SETUPS["plate"]
    searched = mixed.cached_setup_design(machine, setup, "plate", seed=1)
    searches = []
    monkeypatch.setattr(mixed, "design_setup", lambda *args, **kwargs: searches.append(args))
    cached = mixed.cached_setup_design(machine, setup, "plate", seed=1)
    assert searches == []  # read back, not searched again
    for field in ("touch", "level", "poses"):
        np.testing.assert_array_equal(getattr(cached.rows, field), getattr(searched.rows, field))
    assert cached.history == searched.history and cached.condition_number == searched.condition_number
    # another seed or another machine is another design
    assert mixed.setup_design_key(machine, "plate", 2) != mixed.setup_design_key(machine, "plate", 1)
    assert mixed.setup_design_key(machine.turned_about_table_normal(0.1), "plate", 1) != mixed.setup_design_key(
        machine, "plate", 1
    )
    # an embedded set-up enters by its file's text, as a set-up file does: a changed embedded set-up is another design
    copy = tmp_path / "plate.toml"
    copy.write_text(mixed.embedded_setup_text("plate"), encoding="utf-8")
    assert mixed.setup_design_key(machine, str(copy), 1) == mixed.setup_design_key(machine, "plate", 1)
    monkeypatch.setattr(mixed, "embedded_setup_text", lambda name: "periodic_model = true\n" + copy.read_text())
    assert mixed.setup_design_key(machine, "plate", 1) != mixed.setup_design_key(machine, str(copy), 1)


def test_a_summary_s_screw_errors_read_back_with_a_number_not_known():
    """``summary.json``'s ``screw_errors``: strict JSON writes a NaN (a σ not known) as null, which reads back NaN."""
    from calib.files import json_text
    from calib.run.statement import ScrewErrors

    written = ScrewErrors(lead_ppm=(1.0, -2.0, 0.5, 0.0, 3.0, -1.0), lead_sigma_ppm=(np.nan, 1.0, 1.0, 1.0, 1.0, 1.0))
    text = json_text(written.to_dict())
    assert "null" in text and "periodic_um" not in text
    read = ScrewErrors.from_dict(json.loads(text))
    assert read.lead_ppm == written.lead_ppm and read.periodic_um is None and math.isnan(read.lead_sigma_ppm[0])
    assert ScrewErrors.from_dict({}) is None


@pytest.mark.slow
def test_a_solver_step_that_leaves_the_workspace_is_stepped_back_from(machine, exact_square, monkeypatch):
    """A set-up fit whose step leaves the workspace (the forward kinematics fails at an evaluation, as a wild step
    of Levenberg–Marquardt's does) is solved again by the trust-region method, which shrinks its step where the
    forward kinematics fails again (here one of its trial steps too): the same solution, not a refusal as not
    converged."""
    import calib.machine.kinematics

    setup, _, _, data, plain = exact_square
    solve = calib.machine.kinematics.forward_kinematics
    calls = []

    def failing(geometry, dq, *args, **kwargs):  # the third evaluation: LM's first; the seventh: a trial step of trf
        calls.append(1)
        result = solve(geometry, dq, *args, **kwargs)
        if len(calls) in (3, 7):  # its first configuration did not converge
            return dataclasses.replace(result, converged=np.r_[False, result.converged[1:]])
        return result

    monkeypatch.setattr(calib.machine.kinematics, "forward_kinematics", failing)
    stepped = identify(machine, data, setup=setup, budget=EXACT)
    assert len(calls) > 7 and stepped.converged and stepped.status is plain.status, stepped.message
    np.testing.assert_allclose(stepped.values, plain.values, rtol=0, atol=1e-6)
