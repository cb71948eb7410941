"""What a controller compensates of each leg's ball screw (calib/machine/screws.py): the model, its inverse, its
tables, and what it refuses."""

from __future__ import annotations

import numpy as np
import pytest

from calib.errors import HexcalError
from calib.machine.screws import ScrewCompensation
from calib.setup.references import SETUPS, ReferenceSetup, embedded_setup_text
from testbed.imperfections import LeadError


def test_the_compensation_is_the_testbed_s_screw_and_its_inverse_puts_the_nut_where_asked(rng):
    """a = A cos φ, b = A sin φ: the nut travels as the testbed's screw does, and the motor the controller commands
    puts it at the extension asked, exactly and through a table of 256 entries within its reported residual."""
    amplitude, phase, scale = rng.uniform(0.5, 2.0, 6), rng.uniform(-np.pi, np.pi, 6), rng.uniform(-30, 30, 6)
    truth = LeadError(scale, amplitude, 10.0, phase)
    screws = ScrewCompensation(scale * 1e-6, amplitude * 1e-3 * np.cos(phase), amplitude * 1e-3 * np.sin(phase))
    motor = rng.uniform(-150.0, 150.0, (500, 6))
    np.testing.assert_allclose(screws.nut(motor), truth.nut(motor), rtol=0, atol=1e-12)
    np.testing.assert_allclose(screws.nut(screws.motor(motor)), motor, rtol=0, atol=1e-12)
    table = screws.tabled((-150.0, 150.0))
    assert len(table.knots) == 254 and 0.0 in table.knots  # a knot at encoder zero: the homed datum is exact
    left = table.table_residual()
    assert 0.05e-3 < left < 0.15e-3  # 8.4 entries per 10 mm lead: 7 % of up to 2 µm
    assert np.abs(table.motor(motor) - screws.motor(motor)).max() <= left * (1 + 1e-9)
    np.testing.assert_allclose(table.motor(np.zeros((1, 6))), 0.0, rtol=0, atol=1e-15)
    lead_only = ScrewCompensation(scale * 1e-6).tabled((-150.0, 150.0))
    assert len(lead_only.knots) == 11 and lead_only.table_residual() < 1e-12  # the lead's trim is linear


@pytest.mark.parametrize(
    ("fields", "expected"),
    [
        ({"sine": (1e-3,) * 6}, "sine and cosine are both given"),
        ({"sine": (0.2,) * 6, "cosine": (0.0,) * 6}, "is no screw's"),
        ({"scales": (-1.0,) * 6}, r"\|s\| < 0.01"),
        ({"scales": (0.0,) * 5}, "expected 6 finite values"),
        ({"pitch": 0.0}, "expected a screw lead > 0 mm"),
        ({"pitch": "10"}, "expected a screw lead > 0 mm"),
        ({"scales": (0.0,) * 6, "knots": (0.0, 0.0)}, "expected increasing extensions"),
    ],
)
def test_a_compensation_no_screw_has_is_refused_naming_what_is_wrong(fields, expected):
    with pytest.raises(HexcalError, match=expected):
        ScrewCompensation(**fields)


@pytest.mark.parametrize("flag", ["periodic_model", "drift_model"])
def test_a_set_up_file_turns_a_model_on_and_refuses_a_flag_that_is_not_one(flag):
    text = embedded_setup_text("plate+square")
    # no embedded set-up turns either on (docs/accuracy.md says why)
    assert not any(getattr(setup, flag) for setup in SETUPS.values())
    assert getattr(ReferenceSetup.from_toml(f"{flag} = true\n" + text, "mine.toml"), flag)
    with pytest.raises(HexcalError, match=f"{flag}: expected true or false"):
        ReferenceSetup.from_toml(f'{flag} = "yes"\n' + text, "mine.toml")
