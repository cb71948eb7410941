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
accepted, ``truth.toml``, ``summary.json``, ``report.md``, ``run.rrd`` (unless
``settings.recording`` is off; a resumed session's ``run-N.rrd``) — the session of
:func:`calib.run.session.run_setup_session`, which a real machine runs through ``--driver``.
A stopped run resumes as the plate's does: its design, truth and references are the run's,
its rows are kept, and only what it has not visited is measured.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from calib import Geometry
from calib.design.mixed import cached_setup_design, load_setup_design, save_setup_design
from calib.estimation.observability import structural_gauge_of
from calib.estimation.setup_fit import SetupFit, assess_setup
from calib.files import write_text_atomic
from calib.run.layout import DESIGN_FOLDER, TRUTH_FILE
from calib.run.record import RunRecord
from calib.run.session import ResumeState, VirtualSetupRun, run_setup_session
from calib.setup.references import ReferenceSetup

from .commission import (
    CommissionSettings,
    error_budget,
    hardware_options,
    resumed_state,
    session_recording_path,
    true_machine,
    virtual_machine,
)
from .evaluation import express_in_gauge, tool_point_errors
from .references import LeadCompensated, SetupBench, draw_true_references


@dataclasses.dataclass(frozen=True)
class SetupCommissionResult:
    """What a set-up run produced (its files are in ``folder``): its record."""

    folder: Path
    record: RunRecord

    @property
    def summary(self) -> dict[str, object]:
        """``summary.json`` as written (strict JSON: null, not NaN)."""
        return json.loads(self.record.to_json())


def run_setup_commissioning(
    settings: CommissionSettings,
    out: str | Path,
    progress: Callable[[str], None] | None = None,
    *,
    resume: bool = False,
    retry_skipped: bool = False,
) -> SetupCommissionResult:
    """Commission the run's virtual machine over ``settings.setup`` into the folder ``out``.

    ``resume``: continue the stopped run in ``out`` (its design and true machine; its rows kept,
    the configurations it skipped not tried again unless ``retry_skipped``).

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
    # the budget counts the declared lost motion, as `identify --setup` does from the run's file (its statement)
    budget = dataclasses.replace(error_budget(settings, options), lost_motion=settings.declared_lost_motion)
    workspace = settings.accuracy_workspace()

    folder.mkdir(parents=True, exist_ok=True)
    truth = true_machine(settings, model)
    state = ResumeState.empty()
    if resume:  # the run's own design and truth: only what it has not visited is measured
        state = resumed_state(folder, truth, settings.seed, retry_skipped, talk)
    else:
        talk(f"designing over set-up {setup.name} on {model.name}")
        design = cached_setup_design(model, setup, str(settings.setup), settings.design_seed, progress=talk)
        assessment = assess_setup(model, setup, design.rows, budget=budget, workspace=workspace)
        save_setup_design(
            design,
            model,
            folder / DESIGN_FOLDER,
            source=str(settings.setup),
            seed=settings.design_seed,
            assessment=assessment,
        )
        write_text_atomic(folder / TRUTH_FILE, truth.to_toml())
    references = draw_true_references(setup, model, truth, settings.seed)
    imperfections = settings.imperfections()

    def true_accuracy(fit: SetupFit) -> dict[str, float]:
        talk("the calibrated model over the working volume on a fresh virtual machine")
        leads = fit.lead_ppm()
        scales = np.zeros(6) if leads is None else leads[0] * 1e-6
        truth_in_gauge = express_in_gauge(truth, model, structural_gauge_of(model))
        with virtual_machine(settings, model, truth=truth, imperfections=imperfections) as fresh:
            errors = tool_point_errors(
                LeadCompensated(fresh, scales), truth, truth_in_gauge, fit.geometry, workspace.poses(fit.geometry)
            )
        return errors.accuracy()

    recording = session_recording_path(folder) if settings.recording else None
    with virtual_machine(settings, model, recording, truth=truth, imperfections=imperfections) as machine:
        bench = SetupBench(
            machine,
            references,
            options.indicator_noise,
            options.indicator_resolution,
            options.indicator_travel,
            rng=settings.seed,
        )
        result = run_setup_session(
            bench,
            load_setup_design(folder / DESIGN_FOLDER),
            folder,
            budget=budget,
            workspace=workspace,
            tolerance=settings.tolerance,
            accept=settings.accept,
            travel=options.indicator_travel,
            record=settings.to_dict(),
            progress=talk,
            truth=true_accuracy,
            kind="setup-commission",
            virtual=VirtualSetupRun(
                testbed="physics" if settings.physics else "twin",
                profile=settings.profile,
                recording=recording.name if recording is not None else None,
            ),
            started=started,
            resume=state,
        )
        if machine.recorder is not None and result.data.time is not None:  # this session's rows
            machine.recorder.mark_configurations(result.data.time[result.kept :], first=result.kept)
    return SetupCommissionResult(folder, result.record)
