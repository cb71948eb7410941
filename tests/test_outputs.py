"""Outputs a user keeps: nothing measured is lost, no input is overwritten, files get the user's permissions."""

from __future__ import annotations

import os
import socket
import stat

import pytest

from calib import Geometry
from calib.cli import EXIT_USER_ERROR, main
from calib.design import design_configurations
from calib.design.folder import save_design
from calib.files import write_text_atomic
from calib.run.folder import Outcome, RunFolder, RunFolderError
from calib.setup.planes import ConstraintPlane

HEADER = "plane,config,dq1,dq2,dq3,dq4,dq5,dq6,ind1\n"


def _previous_run(folder):
    folder.mkdir()
    (folder / "measurements.csv").write_text(HEADER + "0,0,0,0,0,0,0,0,12.5\n")
    (folder / "report.md").write_text("the previous run\n")
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def _contents(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir()}


# ---------------------------------------------------------------------- run folders
def test_a_failed_start_puts_the_previous_run_back(tmp_path):
    run = tmp_path / "run"
    before = _previous_run(run)
    with pytest.raises(RuntimeError, match="design failed"), RunFolder(run, force=True) as folder:
        assert not (run / "measurements.csv").exists()  # the old run is aside, the new one empty
        (folder.path / "design").mkdir()
        raise RuntimeError("design failed")
    assert _contents(run) == before
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # nothing left aside


def test_the_previous_run_goes_only_once_the_new_one_has_measured(tmp_path):
    run = tmp_path / "run"
    before = _previous_run(run)
    with pytest.raises(KeyboardInterrupt), RunFolder(run, force=True) as folder:
        (run / "measurements.csv").write_text(HEADER)  # a header is not a measurement
        raise KeyboardInterrupt
    assert _contents(run) == before and folder.outcome is Outcome.RESTORED
    with pytest.raises(KeyboardInterrupt), RunFolder(run, force=True) as folder:
        (run / "measurements.csv").write_text(HEADER + "1,0,0,0,0,0,0,0,12.5\n")
        assert len(list(tmp_path.iterdir())) == 2  # the old run still exists, aside
        raise KeyboardInterrupt
    assert (run / "measurements.csv").read_text().endswith("1,0,0,0,0,0,0,0,12.5\n")  # the new rows are kept
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_a_failed_start_leaves_no_empty_folder(tmp_path):
    with pytest.raises(ValueError), RunFolder(tmp_path / "new"):
        raise ValueError("bad input")
    assert not (tmp_path / "new").exists()


def test_run_folders_refuse_what_they_cannot_do(tmp_path):
    run = tmp_path / "run"
    _previous_run(run)
    with pytest.raises(RunFolderError, match="--resume to continue it, --force to replace it"):
        RunFolder(run)
    with pytest.raises(RunFolderError, match="nothing to resume"):
        RunFolder(tmp_path / "empty", resume=True)
    with pytest.raises(RunFolderError, match="exclude each other"):
        RunFolder(run, force=True, resume=True)


def test_commission_force_with_a_bad_machine_file_keeps_the_previous_run(tmp_path, capsys):
    run = tmp_path / "run"
    before = _previous_run(run)
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n")
    code = main(["commission", "--twin", "--machine", str(bad), "--force", "--out", str(run)])
    assert code == EXIT_USER_ERROR and "[base]: table is missing" in capsys.readouterr().err
    assert _contents(run) == before


def test_commission_force_whose_design_fails_keeps_the_previous_run(tmp_path, capsys):
    """The machine file reads, but the design cannot start (the probe never reaches the table)."""
    run = tmp_path / "run"
    before = _previous_run(run)
    high = tmp_path / "high.toml"
    high.write_text(Geometry.load("pmc-design").to_toml().replace("1190.45]", "2500.0]"))
    code = main(["commission", "--twin", "--machine", str(high), "--force", "--out", str(run), "--per-plane", "4"])
    assert code == EXIT_USER_ERROR and "not reachable" in capsys.readouterr().err
    assert _contents(run) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["high.toml", "run"]


def test_a_driver_run_with_force_keeps_the_measurements_until_it_measures(design, tmp_path, capsys):
    plan = design_configurations(design, __import__("calib").C1, [ConstraintPlane(0.0)], 4, rng=1)
    folder = save_design(plan, tmp_path / "design")
    run = tmp_path / "run"
    before = _previous_run(run)
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]  # nothing listens here once the probe is closed
    code = main(
        ["commission", "--driver", f"tcp://127.0.0.1:{port}", "--design", str(folder), "--force", "--out", str(run)]
    )
    assert code == EXIT_USER_ERROR and "cannot connect" in capsys.readouterr().err
    assert _contents(run) == before


# ---------------------------------------------------------------------- output files
def test_identify_never_overwrites_its_input_nor_an_existing_file(tmp_path, capsys):
    data = tmp_path / "m.csv"
    data.write_text(HEADER + "0,0,0,0,0,0,0,0,12.5\n0,1,1,1,1,1,1,1,12.5\n")
    before = data.read_bytes()
    assert main(["identify", "--machine", "pmc-design", "--data", str(data), "--out", str(data)]) == EXIT_USER_ERROR
    assert "is the input --data" in capsys.readouterr().err and data.read_bytes() == before
    assert main(["identify", "--machine", "pmc-design", "--data", str(data), "--out", str(data), "--force"]) == 1
    assert data.read_bytes() == before  # not even with --force
    existing = tmp_path / "calibrated.toml"
    existing.write_text("keep me\n")
    assert main(["identify", "--machine", "pmc-design", "--data", str(data), "--out", str(existing)]) == 1
    assert "exists (use --force to replace it)" in capsys.readouterr().err
    assert existing.read_text() == "keep me\n"


def test_exports_and_imports_refuse_to_overwrite(tmp_path, capsys):
    assert main(["export", "linuxcnc", "pmc-design", "--out", str(tmp_path)]) == 0
    hal = tmp_path / "genhexkins.hal"
    first = hal.read_bytes()
    assert main(["export", "linuxcnc", "pmc-paper-table2", "--out", str(tmp_path)]) == EXIT_USER_ERROR
    assert "exists (use --force" in capsys.readouterr().err and hal.read_bytes() == first
    assert main(["export", "linuxcnc", "pmc-paper-table2", "--out", str(tmp_path), "--force"]) == 0
    assert hal.read_bytes() != first
    ini = tmp_path / "genhexkins-joints.ini"
    code = main(["import", "linuxcnc", str(hal), "--ini", str(ini), "--out", str(ini)])
    assert code == EXIT_USER_ERROR and "is the input --ini" in capsys.readouterr().err


@pytest.fixture
def umask_022():
    previous = os.umask(0o022)
    yield
    os.umask(previous)


def _mode(path):
    return stat.S_IMODE(path.stat().st_mode)


def test_outputs_respect_the_umask(tmp_path, umask_022, design):
    assert _mode(write_text_atomic(tmp_path / "a.txt", "x")) == 0o644
    assert main(["export", "linuxcnc", "pmc-design", "--out", str(tmp_path / "cnc")]) == 0
    assert {_mode(p) for p in (tmp_path / "cnc").iterdir()} == {0o644}
    plan = design_configurations(design, __import__("calib").C1, [ConstraintPlane(0.0)], 4, rng=1)
    folder = save_design(plan, tmp_path / "design")
    assert _mode(folder) == 0o755
    assert {_mode(p) for p in folder.iterdir()} == {0o644}
    os.umask(0o077)
    assert _mode(write_text_atomic(tmp_path / "b.txt", "x")) == 0o600
