"""A run does each thing once: one virtual machine, the measurements read once, the summary written once.

The checks after the measuring (the working volume, the ballbar) restart the run's machine instead of building
more: a restarted machine is the machine as it was made, bit for bit. The approach comparison is an option.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from conftest import STORED_RUNS, assert_same_results

pytest.importorskip("mujoco")

import calib.acquisition.measurements
import calib.run.record
from calib import inverse_kinematics
from calib.errors import HexcalError
from calib.machine.workspace import sample_poses
from testbed import HardwareOptions, KinematicTwin, PhysicsMachine, draw_true_machine
from testbed.lab.commission import CommissionSettings, run_commissioning
from testbed.profiles import Profile

#: Indicator noise that every reading shows (no quantum to hide it).
NOISY = HardwareOptions(indicator_noise=1e-3, indicator_resolution=0.0)
#: A small twin run (C3, 3 planes × 12, the design other tests share, solved): every phase, the report included.
SMALL = {"physics": False, "constraint": "C3", "planes": 3, "per_plane": 12, "recording": False, "seed": 5}
#: What 43fee2d's runs declared of the machine (its sensing's P3 screws and shop), as the stored run was made.
DECLARED_THEN = {"lead_ppm": 40.0, "lead_periodic": 6e-3, "thermal_drift": 5e-3}


def _session(machine, targets) -> list[np.ndarray]:
    """Everything a session can see: encoders, true pose and legs, indicators, the clock, after each step."""
    seen = []
    machine.set_table(0.0, (5.0, -3.0))
    for target in targets:
        result = machine.move_legs(np.array([target - 0.05, target]))
        readings = machine.read_indicators()
        assert readings.in_travel.all()
        seen += [result.encoders, machine.pose(), machine.leg_extensions(), readings.values]
        seen.append(np.array([machine.clock()]))
    machine.mount_indicators("fixture")
    seen.append(machine.read_indicators().values)
    return seen


@pytest.mark.parametrize("kind", [KinematicTwin, PhysicsMachine], ids=["twin", "physics"])
def test_a_restarted_machine_is_a_fresh_one(design, kind):
    truth = draw_true_machine(design, 7)
    imperfections = Profile.load("precision").resolve(3)  # thermal growth, lead, backlash, joints: all stateful
    targets = inverse_kinematics(design, sample_poses(design, 3, rng=5, half_widths=(0.02, 0.02, 0.1, 40, 40, 3)))
    with kind(truth, NOISY, rng=11, imperfections=imperfections) as fresh:
        expected = _session(fresh, targets)
    machine = kind(truth, NOISY, rng=11, imperfections=imperfections)
    first = _session(machine, targets[::-1])  # leaves time, heat, directions, table and noise stream elsewhere
    assert machine.clock() > 0.0 and not np.array_equal(first[0], expected[0])
    machine.restart()
    assert machine.clock() == 0.0 and machine.mount == "probe"
    again = _session(machine, targets)
    assert len(again) == len(expected)
    for seen, wanted in zip(again, expected, strict=True):
        np.testing.assert_array_equal(seen, wanted)  # bit for bit: the checks' numbers do not change


@pytest.fixture
def counted(monkeypatch):
    """Counts of what a run does: twins built, measurement files read, summary.json written."""
    counts = {"machines": 0, "reads": 0, "summaries": 0}
    build, read, write = (
        KinematicTwin.__init__,
        calib.acquisition.measurements.read_measurements,
        calib.run.record.write_text_atomic,
    )

    def building(self, *args, **kwargs):
        counts["machines"] += 1
        build(self, *args, **kwargs)

    def reading(path):
        counts["reads"] += 1
        return read(path)

    def writing(path, text):
        counts["summaries"] += str(path).endswith("summary.json")
        return write(path, text)

    monkeypatch.setattr(KinematicTwin, "__init__", building)
    for module in list(sys.modules.values()):  # every module that imported the reader by name
        if getattr(module, "read_measurements", None) is read:
            monkeypatch.setattr(module, "read_measurements", reading)
    monkeypatch.setattr(calib.run.record, "write_text_atomic", writing)
    return counts


@pytest.mark.slow
def test_a_run_builds_one_machine_reads_its_measurements_once_and_writes_its_summary_once(tmp_path, counted):
    result = run_commissioning(CommissionSettings(**SMALL, **DECLARED_THEN), tmp_path / "run")
    assert result.identification.geometry is not None  # the volume check and both ballbar sessions ran
    assert (tmp_path / "run" / "accuracy.json").is_file() and result.record.evaluation.ballbar["xy"]
    assert counted == {"machines": 1, "reads": 1, "summaries": 1}
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert "report" in summary["wall_split_s"]  # written once, after the report was timed
    assert "approach_comparison_twin" not in summary
    assert "approach comparison: not run (--compare-approaches)" in (tmp_path / "run" / "report.md").read_text()
    # and it measures what the commit before issue 26's new layout measured, cell for cell (its fit follows the error
    # model, whose table field is Matérn's since: conventions §17)
    assert_same_results(STORED_RUNS / "43fee2d-twin-c3-seed5", tmp_path / "run")


@pytest.mark.slow
def test_the_approach_comparison_is_an_option(tmp_path, counted):
    result = run_commissioning(CommissionSettings(**SMALL, compare_approaches=True), tmp_path / "run")
    rows = result.record.evaluation.approach_comparison_twin
    assert [row["approach"] for row in rows] == ["paper", "unidirectional"]
    assert all(row["accepted"] == result.procedure.accepted for row in rows)  # the whole design, measured again
    assert counted["machines"] == 3  # the run's, and one twin per approach
    report = (tmp_path / "run" / "report.md").read_text()
    assert "## The two approaches (kinematic twin" in report and "| unidirectional |" in report
    assert "not run (--compare-approaches)" not in report
    with pytest.raises(HexcalError, match="compare_approaches"):
        CommissionSettings(ideal=True, compare_approaches=True)
