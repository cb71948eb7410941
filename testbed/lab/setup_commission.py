"""A virtual commissioning over a set-up of references (``hexcal commission --setup``, conventions §19).

The same run as the plate's, with the set-up's pieces: one design over all its
references (:func:`calib.design.mixed.design_setup`), the virtual lab's true
references (:func:`testbed.lab.references.draw_true_references`: the square placed
by hand, maps on every face, mountings off their drawings, gauge blocks), the
set-up's procedure through the hardware protocol on the run's virtual machine
(twin or physics, :class:`testbed.lab.references.SetupBench`), the identification
over every unknown with the plate's refusals, and the truth beside the statement.

The run folder: ``settings.json``, ``design/`` (a set-up design folder),
``measurements.csv`` (reference and mounting columns), ``calibrated.toml`` when
accepted, ``truth.toml``, ``summary.json``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from calib import Geometry
from calib.design.mixed import design_setup, save_setup_design
from calib.files import json_text, write_text_atomic
from calib.measurements import MeasurementWriter
from calib.procedure import run_setup_procedure
from calib.record import SETTINGS_FILE, SUMMARY_FILE
from calib.references import (
    SETUP_CAVEAT,
    STRUCTURAL_GAUGE,
    ReferenceSetup,
    assess_setup,
    identify_setup,
    setup_verdict,
)
from calib.session import DESIGN_FOLDER, MEASUREMENTS_FILE

from .commission import (
    TRUTH_FILE,
    CommissionSettings,
    error_budget,
    hardware_options,
    true_machine,
    virtual_machine,
)
from .evaluation import express_in_gauge, tool_point_errors
from .references import LeadCompensated, SetupBench, draw_true_references


@dataclasses.dataclass(frozen=True)
class SetupCommissionResult:
    """What a set-up run produced (its files are in ``folder``): the summary as written."""

    folder: Path
    summary: dict[str, object]


def run_setup_commissioning(
    settings: CommissionSettings,
    out: str | Path,
    progress: Callable[[str], None] | None = None,
    on_measuring: Callable[[], None] | None = None,
) -> SetupCommissionResult:
    """Commission the run's virtual machine over ``settings.setup`` into the folder ``out``.

    Raises
    ------
    HexcalError
        For a set-up, machine file or settings that cannot be used (before anything runs).
    """
    talk = progress or (lambda line: None)
    started = time.monotonic()
    folder = Path(out)
    setup = ReferenceSetup.load(str(settings.setup))
    model = Geometry.load(settings.machine)
    options = hardware_options(settings)
    budget = dataclasses.replace(error_budget(settings, options), lost_motion=settings.declared_lost_motion)
    workspace = settings.accuracy_workspace()

    talk(f"designing over set-up {setup.name} on {model.name}")
    design = design_setup(model, setup, rng=settings.design_seed, progress=talk)
    folder.mkdir(parents=True, exist_ok=True)
    write_text_atomic(folder / SETTINGS_FILE, json_text(settings.to_dict()))
    assessment = assess_setup(model, setup, design.rows, budget=budget, workspace=workspace)
    save_setup_design(
        design,
        model,
        folder / DESIGN_FOLDER,
        source=str(settings.setup),
        seed=settings.design_seed,
        assessment=assessment,
    )
    truth = true_machine(settings, model)
    write_text_atomic(folder / TRUTH_FILE, truth.to_toml())
    references = draw_true_references(setup, model, truth, settings.seed)
    imperfections = settings.imperfections()

    if on_measuring is not None:
        on_measuring()
    talk(f"measuring {len(design.rows.poses)} configurations over {len(setup.touches)} touches")
    with (
        virtual_machine(settings, model, truth=truth, imperfections=imperfections) as machine,
        MeasurementWriter(folder / MEASUREMENTS_FILE, 1, directions=False, time=True, setup=True) as writer,
    ):
        bench = SetupBench(
            machine,
            references,
            options.indicator_noise,
            options.indicator_resolution,
            options.indicator_travel,
            rng=settings.seed,
        )
        data = run_setup_procedure(
            bench, model, setup, design.rows, writer, travel=options.indicator_travel, progress=talk
        )
        machine_time = float(machine.clock())
    talk(f"identifying over {len(data.dq)} readings")
    fit = identify_setup(model, setup, data, budget=budget, workspace=workspace)
    status, message = setup_verdict(fit, settings.tolerance)
    accepted = fit.geometry is not None and (status.label == "ok" or settings.accept)
    if accepted:
        text = fit.geometry.to_toml()
        if status.label != "ok":
            text = f"# REFUSED: {status.label} — written because --accept was given.\n# {message}\n" + text
        write_text_atomic(folder / "calibrated.toml", text)

    true = None
    if fit.geometry is not None:
        talk("the calibrated model over the working volume on a fresh virtual machine")
        leads = fit.lead_ppm()
        scales = np.zeros(6) if leads is None else leads[0] * 1e-6
        truth_in_gauge = express_in_gauge(truth, model, STRUCTURAL_GAUGE)
        with virtual_machine(settings, model, truth=truth, imperfections=imperfections) as fresh:
            errors = tool_point_errors(
                LeadCompensated(fresh, scales), truth, truth_in_gauge, fit.geometry, workspace.poses(fit.geometry)
            )
        true = errors.accuracy()
    summary = {
        "kind": "setup-commission",
        "setup": setup.name,
        "testbed": "physics" if settings.physics else "twin",
        "profile": settings.profile,
        "status": status.label,
        "message": message,
        "converged": fit.converged,
        "accepted": accepted,
        "configurations_planned": len(design.rows.poses),
        "configurations_measured": len(data.dq),
        "chi2": fit.chi2,
        "dof": fit.dof,
        "accuracy": {
            "workspace": workspace.to_dict(),
            "tolerance_um": settings.tolerance * 1e3,
            "predicted": fit.accuracy.to_dict() if fit.accuracy is not None else None,
            "true": true,
        },
        "values": dict(zip(fit.names, fit.values.tolist(), strict=True)),
        "caveat": SETUP_CAVEAT,
        "machine_time_s": machine_time,
        "wall_s": time.monotonic() - started,
    }
    text = json_text(summary)
    write_text_atomic(folder / SUMMARY_FILE, text)
    return SetupCommissionResult(folder, json.loads(text))  # as written: strict JSON (null, not NaN)
