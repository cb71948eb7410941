"""What to do after a run: its next steps, most important first, each with the exact command for its folder.

An accepted calibration goes into the controller and is checked on the machine; a
refused one says what to change, by the rule it broke. The report lists them all
(:mod:`calib.run.report`), and ``hexcal commission`` prints the first ones.
"""

from __future__ import annotations

import json
import math
import os
import shlex
from pathlib import Path

import numpy as np

from calib.design.folder import MACHINE_FILE, load_design
from calib.design.record import Design
from calib.errors import HexcalError
from calib.estimation.result import EQUATIONS_PER_UNKNOWN
from calib.run.layout import CALIBRATED_FILE, DESIGN_FOLDER, MEASUREMENTS_FILE, SUMMARY_FILE


def next_steps(folder: str | os.PathLike[str], summary: dict | None = None, design: Design | None = None) -> list[str]:
    """What to do after the run in ``folder``, most important first, each with the exact command for this folder.

    A calibration accepted: put it into the controller (``hexcal export linuxcnc``), check it on the
    machine (``hexcal validate``), watch the run (``hexcal replay``, where it was recorded). A refused
    one: what to change, by the rule it broke. Lines are plain text with the commands in backticks:
    the report lists them all under "Next steps", and ``hexcal commission`` prints the first ones.
    ``summary`` (its ``summary.json``) and ``design`` (its ``design/``): the run's, when already read.
    """
    folder = Path(folder)
    if summary is None:
        try:
            summary = json.loads((folder / SUMMARY_FILE).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as error:
            raise HexcalError(f"{folder}: not a finished run folder ({error})") from None
    paths = (folder, folder / DESIGN_FOLDER / MACHINE_FILE, folder / MEASUREMENTS_FILE, folder / CALIBRATED_FILE)
    run, model, data, calibrated = (shlex.quote(str(path)) for path in paths)
    kind, status = str(summary.get("kind", "")), str(summary.get("status", ""))
    setup = summary.get("setup_source") if kind.startswith("setup") else None
    setup_option = f" --setup {shlex.quote(str(setup))}" if setup else ""
    again = f"hexcal identify --machine {model} --data {data}{setup_option} --out calibrated.toml"
    steps: list[str] = []
    if status != "ok":
        steps.append(_refusal_step(folder, summary, status, model, again, design))
        if summary.get("accepted"):
            steps.append(
                f"`{calibrated}` was written only because of --accept: keep it out of a controller until the cause "
                "is fixed"
            )
    if summary.get("accepted"):
        steps.append(
            f"put the calibrated model into the controller: `hexcal export linuxcnc {calibrated} --run {run} "
            f"--out {shlex.quote(str(folder / 'linuxcnc'))}` (LinuxCNC's genhexkins; `--units inch` for an inch "
            "configuration; docs/linuxcnc.md)"
        )
        virtual = "this was a virtual machine, checked against its truth in report.md; on a real machine, check"
        where = virtual if kind in ("virtual", "setup-commission") else "check"
        steps.append(
            f"{where} the calibration with the calibrated model in the controller: measure the validation line and "
            f"run `hexcal validate --machine {calibrated} --data LINE.csv` (position,reading in mm), or a ballbar "
            f"circle: `hexcal validate --machine {calibrated} --ballbar TRACE.csv` (ISO 230-4)"
        )
    if any(folder.glob("run*.rrd")):  # a recording: run.rrd, a resumed run's run-N.rrd
        steps.append(f"watch the run in the rerun viewer: `hexcal replay {run}`")
    return steps


def _refusal_step(
    folder: Path, summary: dict, status: str, model: str, again: str, record: Design | None = None
) -> str:
    """What to change after a refusal, by the rule the fit broke (``status``), with the command to run."""
    if summary.get("kind", "").startswith("setup"):
        design = f"`hexcal design --setup {shlex.quote(str(summary.get('setup_source')))} --out DESIGN`"
    else:
        try:
            record = load_design(folder / DESIGN_FOLDER) if record is None else record
        except (OSError, ValueError):  # no design to scale: the command with its numbers left to fill in
            record = None
        constraint, planes, per_plane = summary.get("constraint", "C1"), "PLANES", "PER_PLANE"
        if record is not None:
            constraint, planes = record.operator.name, len(record.planes)
            per_plane = int(np.bincount(record.plane_of).max())
            if status == "too-few-equations" and summary.get("equations"):
                # equations grow with the configurations: enough of them for the rule, and one more per plane
                wanted = EQUATIONS_PER_UNKNOWN * float(summary["unknowns"]) / float(summary["equations"])
                per_plane = math.ceil(per_plane * wanted) + 1
            elif status in ("rank-deficient", "over-tolerance"):
                planes, per_plane = planes + 2, 2 * per_plane
        design = (
            f"`hexcal design --machine {model} --constraint {constraint} --planes {planes} --per-plane {per_plane} "
            "--out DESIGN`"
        )
    accuracy = summary.get("accuracy") or {}
    predicted = (accuracy.get("predicted") or {}).get("max_um")
    head = f"the calibration was refused ({status}): "
    if status == "over-tolerance" and predicted is not None:
        tolerance = accuracy.get("tolerance_um", float("nan"))
        stated = accuracy.get("predicted") or {}
        one_way = None if stated.get("play_compensated") else stated.get("one_way_max_um")
        # where the play met from either direction is what takes it over, more data do not help
        remedy = (
            f"the legs' play met from either direction takes it over ({one_way:.3g} µm arriving one way): compensate "
            "each leg's lost motion in the controller or approach every target one way, "
            if one_way is not None and one_way <= tolerance
            else f"measure more (e.g. {design}, then measure it), "
        )
        return (
            head + f"these data support {predicted:.3g} µm over the working volume at use, not the tolerance "
            f"{tolerance:g} µm: {remedy}"
            f"claim a smaller working volume (`--workspace`), or, if {predicted:.3g} µm is good enough for the work, "
            f"identify again with that tolerance: `{again} --tolerance-um {math.floor(predicted) + 1}`"
        )
    what = {  # by the rule the fit broke
        "too-few-equations": f"measure more configurations — a design with enough of them: {design}, then measure it",
        "rank-deficient": "the data leave directions of the machine undetermined (report.md names them): measure more "
        f"planes or references, e.g. {design}, then measure it",
        "not-converged": "check the measurement file (the worst rows in report.md's Verdict: a bad reading, a wrong "
        f"machine model), then identify again: `{again}`",
        "model-inadequate": "the data hold an error the model does not (report.md's Verdict names the signatures and "
        "what to check, residuals.png shows them): fix the cause and measure again; only if the screws' class or the "
        f"shop's stability was declared wrongly, identify again declaring them: `{again} --lead-ppm PPM "
        "--drift-um-per-hour UM_PER_HOUR`",
    }
    return head + what.get(status, f"see report.md's Verdict, then identify again: `{again}`")
