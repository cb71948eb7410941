"""The payload's weight on the legs (calib.machine.statics): equilibrium written from scratch, and the physics.

:func:`testbed.model.carried_payload` reads what the physics testbed's platform actually carries from
its compiled MuJoCo model; the physics machine, legs given as springs, is then the
outside check: it settles where the truth's forward kinematics puts legs shortened
by the statics' deflections.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calib import Geometry, forward_kinematics, inverse_kinematics, point_positions
from calib.acquisition.measurements import MeasurementWriter, read_measurements
from calib.design import cached_design
from calib.design.mixed import design_rows
from calib.estimation.identification import identify
from calib.estimation.use import UseConditions
from calib.machine.statics import GRAVITY, leg_deflections, leg_forces
from calib.machine.workspace import Workspace
from calib.run.procedure import run_procedure
from calib.setup.budget import ErrorBudget
from calib.setup.references import SETUPS
from testbed import HardwareOptions, KinematicTwin, PhysicsMachine, draw_true_machine
from testbed.imperfections import Imperfections
from testbed.lab.references import draw_true_references, measure_on_twin
from testbed.model import carried_payload
from testbed.profiles import Profile


@pytest.fixture(scope="module")
def precision() -> Imperfections:
    """The "precision" profile's compliance alone: gravity on, 100 N/µm legs, 100 kg platform, 40 kg spindle."""
    return Imperfections(name="compliance only", compliance=Profile.load("precision").resolve(0).compliance)


#: Quiet sensing: 0.1 µm indicators, no resolution, flat references, exact encoders.
QUIET = HardwareOptions(indicator_noise=1e-4, indicator_resolution=0.0, flatness=0.0, encoder_resolution=0.0)


@pytest.fixture(scope="module")
def truth(design):
    return draw_true_machine(design, 2024)


def test_the_payload_is_the_platform_the_spindle_and_the_indicator_bodies(truth, precision):
    """Against mjcf/pmc.xml and testbed.model._payload read by hand: the disc at the template's place (the
    design's platform centroid, for any truth), the spindle over the tool point halfway up, four 0.3 kg
    indicator bodies (probe and fixture) with their centres 60 mm above their balls."""
    payload = carried_payload(truth, precision)
    disc = np.array([67.29, -251.14, 0.0])
    spindle = np.array([truth.probe_ball[0], truth.probe_ball[1], 0.5 * truth.probe_ball[2]])
    balls = np.vstack([truth.probe_ball, truth.indicator_balls]) + np.array([0.0, 0.0, 60.0])
    com = (100.0 * disc + 40.0 * spindle + 0.3 * balls.sum(axis=0)) / 141.2
    assert payload.mass_kg == pytest.approx(141.2 * 9.81 / GRAVITY, abs=1e-12)  # its weight at MuJoCo's 9.81 m/s²
    np.testing.assert_allclose(payload.com_mm, com, rtol=0, atol=1e-9)
    assert payload.leg_stiffness_n_per_um == (100.0,) * 6
    assert carried_payload(truth, Imperfections()) is None  # no gravity: every weight cancelled


def test_the_leg_forces_hold_the_weight(design, precision):
    """At poses over the working volume: the forces' resultant is the weight, lifted; their moment about the
    centre of mass is nil; each leg gives by its force over its stiffness. Written from the joints' positions."""
    payload = carried_payload(design, precision)
    poses = Workspace().poses(design)[::8]
    forces = leg_forces(design, poses, payload)
    weight = payload.mass_kg * GRAVITY
    for pose, force in zip(poses, forces, strict=True):
        joints = point_positions(pose, design.platform_joints)  # P_i in {W}, mm
        along = joints - design.base_joints_world
        on_platform = force[:, None] * along / np.linalg.norm(along, axis=1, keepdims=True)  # N, B_i → P_i if pushed
        centre = point_positions(pose, np.array(payload.com_mm))
        np.testing.assert_allclose(on_platform.sum(axis=0), [0.0, 0.0, weight], rtol=0, atol=1e-9 * weight)
        moment = np.cross((joints - centre) * 1e-3, on_platform).sum(axis=0)  # N·m
        np.testing.assert_allclose(moment, 0.0, rtol=0, atol=1e-9 * weight)
    assert np.all(forces[0] < 0.0)  # at home the hanging platform pulls every leg
    np.testing.assert_allclose(leg_deflections(design, poses, payload) * 1e3, forces / 100.0, rtol=1e-14)  # µm


def test_the_physics_settles_where_the_legs_give_by_the_statics(truth, precision):
    """Poses over the working volume, each commanded by its inverse kinematics: the settled platform is where
    the truth's forward kinematics puts the legs shortened by the statics' deflections.

    Measured (seed 2024): the tool point within 0.06 µm of it, where the sag itself is 8–21 µm; the rest is
    the leg loops' own give (they open by ~0.02 µm under the load; a leg's length between its joints is its
    encoder's less the spring's give plus that). Asserted to 0.1 µm: a payload 1 % heavier is 0.15 µm off.
    The springs' own extension is the statics' deflection at the settled pose to 5 ppm (asserted to 20: the
    physics' gravity, 9.81 against 9.80665 m/s², is 340 ppm).
    """
    machine = PhysicsMachine(truth, HardwareOptions.ideal(), rng=0, imperfections=precision)
    payload = carried_payload(truth, precision)
    springs = [machine.model.joint(f"leg{leg}_spring").qposadr[0] for leg in range(1, 7)]
    poses = Workspace().poses(truth)
    poses = poses[[0, 5, 33, 37, len(poses) - 1]]  # home; level, 150 mm off in Y; tilted, low, high, at a corner
    for pose in poses:
        legs = inverse_kinematics(truth, pose)
        assert machine.move_legs(legs[None]).settled
        actual = machine.pose()
        rigid, loaded = (
            forward_kinematics(truth, dq, guess=pose).poses
            for dq in (legs, legs - leg_deflections(truth, pose, payload)[0])
        )
        tool = [point_positions(p, truth.probe_ball) for p in (actual, loaded, rigid)]
        assert np.linalg.norm(tool[0] - tool[1]) <= 1e-4  # mm
        assert np.linalg.norm(tool[0] - tool[2]) >= 5e-3  # the sag, µm: far beyond the tolerance
        give = -machine.data.qpos[springs]  # m, shorter: the spring slide extends the leg
        expected = leg_deflections(truth, actual, payload)[0] * 1e-3
        np.testing.assert_allclose(give, expected, rtol=0, atol=2e-5 * np.abs(expected).max())


def test_a_pose_where_the_legs_cannot_hold_a_load_is_named(design, precision):
    """Every platform joint on one line: the legs give no moment about it, and no load is held (a geometry
    :class:`Geometry` itself refuses, its joints set past its checks)."""
    import copy

    from calib.errors import HexcalError

    on_a_line = copy.copy(design)
    object.__setattr__(on_a_line, "platform_joints", np.outer(np.arange(6) * 50.0, [1.0, 0.0, 0.0]))
    home = np.asarray(design.home_pose, dtype=float)[None]
    leg_forces(design, home, carried_payload(design, precision))  # the design holds it
    with pytest.raises(HexcalError, match="cannot hold a load"):
        leg_forces(on_a_line, home, carried_payload(design, precision))
    with pytest.raises(HexcalError, match="expected finite"):  # nor at a pose that is not one, said so
        leg_forces(design, np.full((1, 6), np.nan), carried_payload(design, precision))


def _takes_the_load_on_the_machine_it_found(design, rigid, loaded, payload, **options) -> None:
    """The two-pass fit of ``loaded`` rows (``rigid``'s encoders lengthened by the truth's statics) against the fits
    of ``rigid`` and of ``loaded`` on the design's forces: a budget of 0.1 µm, so χ² sees a percent of the sag."""
    exact = {"indicator_resolution": 0.0, "flatness": 0.0, "encoder_resolution": 0.0, "lost_motion": 0.0}
    budget = ErrorBudget(indicator_noise=1e-4, lead_ppm=0.0, lead_periodic=0.0, thermal_drift=0.0, **exact)
    declared = UseConditions(lost_motion=0.0, payload=payload)
    unloaded = identify(design, rigid, budget=budget, use=UseConditions(lost_motion=0.0), **options)
    on_design = identify(design, loaded, budget=budget, use=declared, statics=design, **options)
    found = identify(design, loaded, budget=budget, use=declared, **options)
    assert on_design.chi2 > 2.0 * unloaded.chi2  # the design's forces leave the load's error in the residual
    assert found.chi2 == pytest.approx(unloaded.chi2, rel=0.1)
    # the second pass is the fit on the rigid machine the first found (not on its loaded equivalent)
    names = tuple(n for n in on_design.parameters if n in design.parameter_names)
    values = np.array([dict(zip(on_design.parameters, on_design.values, strict=True))[n] for n in names])
    machine = Geometry.from_parameters(values, design, names)
    again = identify(design, loaded, budget=budget, use=declared, statics=machine, **options)
    np.testing.assert_array_equal(found.values, again.values)

    def off(fit) -> float:  # mm: the largest parameter's distance from what the unloaded readings give
        return float(np.abs(fit.values - unloaded.values).max())

    assert found.parameters == unloaded.parameters and off(found) < 0.5 * off(on_design)


@pytest.mark.slow
def test_the_fit_takes_the_load_on_the_machine_it_found(design, truth, precision, tmp_path):
    """A loaded machine's readings (encoders longer than the legs by the truth's statics): the design's joints,
    millimetres off the truth's, put each leg's force a percent off — 0.2–0.3 µm of a 20 µm sag, which χ² sees. The
    fit made again with the forces on the machine its first pass found reads the load as the truth's, and finds the
    machine the unloaded readings give."""
    plan = cached_design(design, "C1", 3, 60)
    with MeasurementWriter(tmp_path / "m.csv", plan.operator.n_equations) as writer:
        run_procedure(KinematicTwin(truth, QUIET, rng=0), plan, writer)
    rigid = read_measurements(tmp_path / "m.csv")
    payload = carried_payload(truth, precision)
    poses = forward_kinematics(truth, rigid.dq).poses
    loaded = dataclasses.replace(rigid, dq=rigid.dq + leg_deflections(truth, poses, payload))
    _takes_the_load_on_the_machine_it_found(design, rigid, loaded, payload)


@pytest.mark.slow
def test_a_set_up_s_fit_takes_the_load_on_the_machine_it_found(design, truth, precision):
    """The same of a set-up's fit (plate+square, its references exact): one pipeline, one two-pass fit."""
    setup = SETUPS["plate+square"]
    setup = dataclasses.replace(setup, references=tuple(dataclasses.replace(r, flatness=0.0) for r in setup.references))
    references = draw_true_references(setup, design, truth, 0)
    rigid = measure_on_twin(truth, design, references, design_rows(design, setup, 0), QUIET, Imperfections(), 0)
    payload = carried_payload(truth, precision)
    poses = forward_kinematics(truth, rigid.dq).poses
    loaded = dataclasses.replace(rigid, dq=rigid.dq + leg_deflections(truth, poses, payload))
    _takes_the_load_on_the_machine_it_found(design, rigid, loaded, payload, setup=setup)
