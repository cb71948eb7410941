"""The default sensing has one home: change it there and everything that has a sensing default follows."""

from __future__ import annotations

import dataclasses

import pytest

from calib import defaults
from calib.acquisition.manual import ManualMachine
from calib.cli import build_parser
from calib.run.procedure import ProcedureSettings
from calib.setup.budget import ErrorBudget
from calib.setup.planes import CalibrationSetup

OTHER = defaults.Sensing(
    indicator_noise=0.7e-3,
    indicator_resolution=0.5e-3,
    indicator_travel=12.0,
    table_size=(630.0, 630.0),
    flatness=2e-3,
    encoder_resolution=0.5e-4,
    lost_motion=9e-3,
    acceptance=1.5e-3,
)


@pytest.fixture
def other_sensing(monkeypatch):
    monkeypatch.setattr(defaults, "SENSING", OTHER)
    return OTHER


def test_the_default_sensing_is_the_paper_s():
    sensing = defaults.sensing()
    assert (sensing.indicator_noise, sensing.indicator_resolution, sensing.indicator_travel) == (0.3e-3, 1e-3, 25.0)
    assert (sensing.flatness, sensing.lost_motion, sensing.acceptance, sensing.encoder_resolution) == (
        5e-3,
        5e-3,
        2e-3,
        1e-4,
    )
    assert sensing.table_size == (500.0, 500.0)


def test_the_set_up_the_budget_and_the_procedure_follow(other_sensing):
    setup = CalibrationSetup()
    assert (setup.indicator_noise, setup.indicator_resolution, setup.indicator_travel) == (0.7e-3, 0.5e-3, 12.0)
    assert setup.table_size == (630.0, 630.0)
    budget = ErrorBudget()
    assert dataclasses.astuple(budget)[:6] == (0.7e-3, 0.5e-3, 2e-3, 0.5e-4, 9e-3, 1.5e-3)
    assert ProcedureSettings().acceptance == 1.5e-3


def test_the_hardware_options_and_the_study_factors_follow(other_sensing):
    from testbed import HardwareOptions
    from testbed.lab.commission import CommissionSettings
    from testbed.lab.study_factors import factors

    options = HardwareOptions()
    assert (options.encoder_resolution, options.flatness) == (0.5e-4, 2e-3)
    assert (options.indicator_noise, options.indicator_resolution, options.indicator_travel) == (0.7e-3, 0.5e-3, 12.0)
    assert options.table_size == (630.0, 630.0)
    settings = CommissionSettings()
    assert (settings.indicator_noise, settings.flatness) == (0.7e-3, 2e-3)
    assert settings.declared_lost_motion == 5e-3  # a virtual run declares its profile's class, not the sensing's
    table = factors()
    assert table["noise_um"][1] == pytest.approx(0.7)
    assert table["flatness_um"][1] == pytest.approx(2.0) and table["resolution_um"][1] == pytest.approx(0.5)


def test_the_command_line_and_the_manual_driver_follow(other_sensing):
    parser = build_parser()
    identify = parser.parse_args(["identify", "--machine", "m", "--data", "d", "--out", "o"])
    assert (identify.indicator_noise, identify.indicator_resolution) == pytest.approx((0.7, 0.5))
    assert (identify.flatness, identify.lost_motion, identify.travel) == pytest.approx((2.0, 9.0, 12.0))
    design = parser.parse_args(["design", "--out", "x"])
    assert design.table_size == 630.0 and design.indicator_noise == pytest.approx(0.7)
    manual = ManualMachine()
    assert manual.travel == 12.0 and manual.encoder_resolution == 0.5e-4 and manual.decimals == 5
