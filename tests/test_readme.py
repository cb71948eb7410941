"""Every ``hexcal`` line of the README, run, and its outcome held to what its comment states (issue 24).

A line's comment states its exit status as a leading ``(exit N)``, and none means success; a refused
run's comment names the rule it broke (``refused, over-tolerance``). The lines run in the README's
order in one working directory, as a user would type them, in-process (``calib.cli.main``); physics
examples are written with ``--twin``. Files a user brings (their machine file, a measured line, a
ballbar trace, a run measured on their machine) are stand-ins made from what the earlier lines wrote.
A few lines need what no test has (a controller, an operator, hours of runs): those are checked for
their usage only, each with the reason.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import re
import shlex
import shutil
from pathlib import Path

import pytest
from conftest import STORED_RUNS, assert_same_results

from calib import Geometry
from calib.cli import build_parser, main
from calib.run.advice import next_steps

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: A comment's leading exit status; a comment without one states success.
STATUS = re.compile(r"\(exit (\d+)\)")
#: A refused run's comment names the rule its fit broke.
REFUSED = re.compile(r"refused, ([a-z-]+)")
#: Lines a test cannot run, by their start, and what they need: checked for their usage only.
NOT_RUN = {
    "hexcal commission --driver tcp://": "a controller's driver listening at that address",
    "hexcal commission --driver manual": "an operator at the terminal, typing readings",
    "hexcal study run --runs 50 ": "300 physics runs: hours on two cores",
    "hexcal study summarize ": "the study of the line before",
    "hexcal study run --runs 200 ": "a Dask scheduler and workers on a batch cluster",
}
#: The run folder the README's first example writes (in a fresh working directory).
MAIN_RUN = Path("runs/commission-c1-seed0")


@dataclasses.dataclass(frozen=True)
class Example:
    """One ``hexcal`` line of the README: where it is, the command and its comment."""

    line: int
    command: str
    comment: str

    @property
    def argv(self) -> list[str]:
        return shlex.split(self.command)[1:]

    @property
    def status(self) -> int:
        match = STATUS.match(self.comment)
        return int(match.group(1)) if match else 0

    @property
    def refused_as(self) -> str | None:
        match = REFUSED.match(STATUS.sub("", self.comment, count=1).strip())
        return match.group(1) if match else None

    @property
    def not_run(self) -> str | None:
        return next((why for start, why in NOT_RUN.items() if self.command.startswith(start)), None)


def readme_examples() -> list[Example]:
    """Every line of the README's ``sh`` blocks that is a ``hexcal`` command, continuation lines joined."""
    examples, in_block, pending, start = [], False, "", 0
    for number, raw in enumerate(README.read_text(encoding="utf-8").splitlines(), start=1):
        text = raw.strip()
        if text.startswith("```"):
            in_block = text == "```sh"
            continue
        if not in_block:
            continue
        if not pending:
            start = number
        pending += text
        if pending.endswith("\\"):  # a command continued on the next line
            pending = pending[:-1].rstrip() + " "
            continue
        command, _, comment = pending.partition(" #")
        if command.startswith("hexcal "):
            examples.append(Example(start, command.strip(), comment.strip()))
        pending = ""
    return examples


EXAMPLES = readme_examples()


@dataclasses.dataclass(frozen=True)
class Outcome:
    status: int
    stdout: str
    stderr: str


def _run(argv: list[str]) -> Outcome:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            status = main(argv)
        except SystemExit as exit_:  # argparse: a usage error
            status = exit_.code
    return Outcome(int(status or 0), out.getvalue(), err.getvalue())


def _machine_file(path: Path) -> None:
    Geometry.load("pmc-design").save(path)


def _measured_run(path: Path) -> None:
    """A run measured on the user's machine: the measurements of the README's first run."""
    path.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(MAIN_RUN / "measurements.csv", path)


def _measured_line(path: Path) -> None:
    """A measured validation line (position,reading, mm): a line of the README's first run (the calibrated one where
    it was accepted)."""
    lines = json.loads((MAIN_RUN / "validation.json").read_text(encoding="utf-8"))
    line = lines.get("calibrated") or lines["design"]
    rows = zip(line["positions_mm"], line["heights_mm"], strict=True)
    path.write_text("position,reading\n" + "".join(f"{p:.4f},{h:.5f}\n" for p, h in rows), encoding="utf-8")


def _ballbar_trace(path: Path) -> None:
    """A ballbar circle measured with the calibrated model in the controller: one of the first run's traces."""
    trace = (MAIN_RUN / "ballbar" / "calibrated-xy-ccw.csv").read_text(encoding="utf-8")
    path.write_text(re.sub(r"(?m)^# model: .*$", "# model: calibrated.toml", trace), encoding="utf-8")


#: The user's own files the lines name, by the word naming them: made just before the first line that needs them.
STAND_INS = {
    "my-machine.toml": _machine_file,
    "my-pmc.toml": _machine_file,
    "my-run/measurements.csv": _measured_run,
    "line.csv": _measured_line,
    "xy-ccw.csv": _ballbar_trace,
}


@pytest.fixture(scope="session")
def outcomes(tmp_path_factory, design_cache) -> tuple[dict[int, Outcome], Path]:
    """Every line that can run, run in the README's order in one fresh working directory: by line number, and
    the directory."""
    assert len(EXAMPLES) >= 20, "the README's hexcal lines were not found"
    for start, why in NOT_RUN.items():  # no reason kept for a line that is gone
        assert any(e.command.startswith(start) for e in EXAMPLES), f"no README line starts {start!r} ({why})"
    work = tmp_path_factory.mktemp("readme")
    saved = {key: os.environ.pop(key, None) for key in ("DISPLAY", "WAYLAND_DISPLAY")}  # replay: no viewer here
    here = Path.cwd()
    os.chdir(work)
    try:
        results = {}
        for example in EXAMPLES:
            if example.not_run:
                continue
            for word in example.argv:
                if word in STAND_INS and not Path(word).exists():
                    STAND_INS[word](Path(word))
            results[example.line] = _run(example.argv)
        yield results, work
    finally:
        os.chdir(here)
        os.environ.update({key: value for key, value in saved.items() if value is not None})


def _run_folder(outcome: Outcome) -> Path | None:
    """The run folder a ``commission`` line wrote, as it printed it (relative to the working directory)."""
    match = re.search(r"^run written to (\S+)", outcome.stdout + outcome.stderr, re.MULTILINE)
    return Path(match.group(1)) if match else None


@pytest.mark.slow
@pytest.mark.parametrize("example", EXAMPLES, ids=[f"line {e.line}: {e.command}" for e in EXAMPLES])
def test_a_readme_line_ends_as_its_comment_states(outcomes, example, monkeypatch):
    if example.not_run:  # what it needs is not here: it must at least be a command hexcal takes
        build_parser().parse_args(example.argv)
        return
    results, work = outcomes
    monkeypatch.chdir(work)  # where the lines ran: the paths they printed are relative to it
    outcome = results[example.line]
    said = outcome.stdout + outcome.stderr
    assert outcome.status == example.status, f"{example.command}: exit {outcome.status}\n{said[-3000:]}"
    if example.refused_as:
        assert example.refused_as in said, f"{example.command}: not refused as {example.refused_as}\n{said[-3000:]}"
    if "--json" in example.argv:
        json.loads(outcome.stdout)  # standard output is the one JSON object
    if example.argv[0] == "replay":  # no display here: what the recording holds, read back
        assert "no display" in said and "run.rrd" in said, said[-3000:]
    folder = _run_folder(outcome)
    if example.argv[0] == "commission":
        assert folder is not None and folder.is_dir(), said[-3000:]
        report = (folder / "report.md").read_text(encoding="utf-8")
        steps = report.rsplit("\n## Next steps\n", 1)[1]  # every report ends with them, for this folder
        assert "\n## " not in steps and all(step in steps for step in next_steps(folder))
        summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
        accuracy = summary["accuracy"]
        predicted, true = (accuracy.get("predicted") or {}).get("max_um"), (accuracy.get("true") or {}).get("max_um")
        if predicted is not None and true is not None and true > predicted:  # which figure to believe
            assert "The statement did not hold on this run" in report
        if (summary.get("displacement_true_over_predicted") or 0.0) > 3.0:
            assert "beyond 3σ: here the prediction understates this run's errors" in report


@pytest.mark.slow
def test_conventions_19_names_the_files_a_set_up_run_writes(outcomes):
    results, work = outcomes
    (example,) = [e for e in EXAMPLES if e.argv[:1] == ["commission"] and "--setup" in e.argv]
    folder = work / _run_folder(results[example.line])
    summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    section = (ROOT / "docs" / "conventions.md").read_text(encoding="utf-8").split("## §19", 1)[1]
    text = " ".join(section.split("\n## ", 1)[0].split())
    listing = text.split("The run folder:", 1)[1].split("A stopped virtual set-up run resumes", 1)[0]
    named = {token.rstrip("/") for token in re.findall(r"`([^`]+)`", listing)}
    file_like = re.compile(r"[\w-]+(\.(json|csv|toml|md|png|rrd)|/)")
    listed = {name.rstrip("/") for name in re.findall(r"`([^`]+)`", listing) if file_like.fullmatch(name)}
    if not summary["accepted"]:
        listed.discard("calibrated.toml")  # "when accepted"
    written = {path.name for path in folder.iterdir()}
    assert listed <= written, f"§19 lists files a set-up run does not write: {sorted(listed - written)}"
    assert written <= named, f"a set-up run writes files §19 does not name: {sorted(written - named)}"


@pytest.mark.slow
def test_the_first_example_measures_what_e1cae5a_measured(outcomes):
    """The README's first run, made faster since (issue 25), against the same run stored from e1cae5a: its measuring,
    cell for cell (its fit and statement follow the machine's declaration since issue 27)."""
    _, work = outcomes
    assert_same_results(STORED_RUNS / "e1cae5a-twin-c1-seed0", work / MAIN_RUN)


@pytest.mark.slow
def test_a_set_up_run_s_summary_has_every_key_of_a_plate_run_s(outcomes):
    """One record (``RunRecord``): a set-up's summary holds the plate's keys, and reads back as the record it was."""
    from calib.run.record import Evaluation, RunRecord

    results, work = outcomes
    (example,) = [e for e in EXAMPLES if e.argv[:1] == ["commission"] and "--setup" in e.argv]
    setup_run = work / _run_folder(results[example.line])
    plate, setup = (json.loads((folder / "summary.json").read_text()) for folder in (work / MAIN_RUN, setup_run))
    # the evaluation's keys are written where the run has them (a set-up's: the truth of its statement)
    evaluation_keys = {f.name for f in dataclasses.fields(Evaluation)}
    assert set(plate) - evaluation_keys <= set(setup)
    assert setup["kind"] == "setup-commission" and setup["approach"] == "paper"  # both ways, its play estimated
    assert setup["configurations_accepted"] + setup["configurations_skipped"] == setup["configurations_planned"]
    settings = json.loads((setup_run / "settings.json").read_text())
    assert json.loads(RunRecord.from_summary(setup, settings).to_json()) == setup  # strict JSON: NaN is null


def test_a_run_s_settings_are_read_by_attribute_and_written_back_as_they_were():
    """``RunRecord.settings`` is typed (``RunSettings``): a stored run's and a driver run's ``settings.json``."""
    from calib.run.record import RunSettings

    stored = json.loads((STORED_RUNS / "e1cae5a-physics-c1-seed21-today" / "settings.json").read_text())
    settings = RunSettings.from_json(stored)
    assert (settings.seed, settings.physics, settings.ideal, settings.recording) == (21, True, False, True)
    assert (settings.flatness_mm, settings.indicator_noise_mm, settings.offset_error_mm) == (0.005, 0.0003, 5.0)
    assert settings.driver is None and settings.to_json() == stored
    driver = RunSettings.from_json({"driver": "json:./machine.py", "approach": "paper", "accept": False})
    assert driver.driver == "json:./machine.py" and driver.seed is None and driver.flatness_mm is None
    assert driver.to_json() == {"driver": "json:./machine.py", "approach": "paper", "accept": False}
