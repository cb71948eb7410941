"""A set-up's procedure: its references measured one (touch, level) at a time through the hardware protocol.

The operator's steps (:meth:`calib.acquisition.hardware.SetupMachine.place_reference`, the
mountings), a touch-off onto each configuration's reference while its reading is out of travel,
then the constraint motion along the reference's normal; every move through the plate's
:class:`calib.run.procedure.LegMotion`, each configuration approached one way (conventions §19).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection

import numpy as np

from calib import defaults
from calib.acquisition.hardware import HardwareError, SetupMachine
from calib.acquisition.measurements import MeasurementWriter
from calib.acquisition.setup_measurements import SetupData, setup_groups
from calib.errors import HexcalError
from calib.estimation.reference_equations import SetupRows
from calib.machine.geometry import Geometry
from calib.machine.kinematics import inverse_kinematics
from calib.machine.rotation import rotation_matrix
from calib.run.procedure import ConfigurationOutcome, LegMotion, OutcomeLog, ProcedureSettings, machine_clock
from calib.setup.references import Mounting, Reference, ReferenceSetup

#: Constraint-motion rounds on a set-up's reference, and the band about mid-travel a reading is taken in, mm:
#: a set-up's fit uses each reading's offset (conventions §19), so it need not sit at a set value.
SETUP_ROUNDS, SETUP_BAND = 3, 1.0
#: Steps of the touch-off onto a reference while a reading is out of travel (each 0.45 of the travel).
SETUP_TOUCH_OFF_STEPS = 12


def run_setup_procedure(
    machine: SetupMachine,
    model: Geometry,
    setup: ReferenceSetup,
    rows: SetupRows,
    writer: MeasurementWriter | None = None,
    travel: float | None = None,
    settings: ProcedureSettings | None = None,
    progress: Callable[[str], None] | None = None,
    *,
    done: Collection[tuple[int, int]] = (),
    skipped: Collection[tuple[int, int]] = (),
    log: OutcomeLog | None = None,
    after: float | None = None,
) -> SetupData:
    """Measure ``setup`` along ``rows`` on ``machine``: the operator steps, then each configuration.

    Each (touch, level) group starts with what the operator does — put its reference in
    place at its level (the plate on its blocks at a height, the square on the plate),
    mount its indicator (the probe, a side stylus) — and each configuration is reached by
    the constraint motion: commanded with ``model``, the platform moves along the
    reference's normal by what the reading says until it is within ±:data:`SETUP_BAND` of
    mid-travel (at most :data:`SETUP_ROUNDS` corrections), after a touch-off while the reading
    is out of travel. Configurations beyond the stroke, or that no touch-off brings into
    travel, are skipped (the machine's log says why).

    Every configuration is approached one way, as the plate's unidirectional approach: each
    leg comes from below by ``settings.overshoot``, and every touch-off step and correction
    keeps each leg's last direction (:class:`LegMotion`), so each leg ends extending, its lost
    motion taken up on one known side; each row records that side (``dir1..dir6``).

    Parameters
    ----------
    machine : SetupMachine
        Real or virtual, driven only through the hardware protocol.
    model : Geometry
        The controller's model of the machine.
    setup : ReferenceSetup
        As the controller knows it (nominal normals and balls).
    rows : SetupRows
        The configurations (:func:`calib.design.mixed.design_rows`), in the order measured.
    writer : MeasurementWriter, optional
        Opened with ``setup=True``, one reading and the time column: each configuration is
        appended as it is measured (``plane`` is its group, :func:`calib.acquisition.setup_measurements.setup_groups`).
    travel : float, mm
        The indicators' travel (default the default sensing's).
    settings : ProcedureSettings, optional
        Its feed rate and overshoot (a set-up always approaches one way: ``approach`` is the plate's).
    done, skipped : collections of (plane, config), optional
        A resumed run's rows already measured, and configurations an earlier session skipped: not
        visited again (a group left with nothing to visit gets no operator step). ``plane`` is the
        row's (touch, level) group, ``config`` its place among the group's rows in ``rows``.
    log : OutcomeLog, optional
        Receives the outcome of every configuration visited.
    after : float, s, optional
        The last machine time the run recorded: this session's times continue from it.

    Returns
    -------
    SetupData
        This session's rows (offsets from mid-travel) and each leg's last direction.
    """
    if not isinstance(machine, SetupMachine):
        raise HexcalError(
            f"{type(machine).__name__}: this machine cannot be given a set-up's references (no place_reference "
            "operator step); measure the plate with the plate's procedure"
        )
    travel = defaults.SENSING.indicator_travel if travel is None else float(travel)
    motion = LegMotion(settings or ProcedureSettings())
    clock = machine_clock(machine, after)
    groups = setup_groups(setup)
    passed = set(done) | set(skipped)
    placed: tuple[str, float] | None = None
    mounted: str | None = None
    counters: dict[int, int] = {}
    touch_rows, level_rows, readings, offsets, times, directions = [], [], [], [], [], []
    for k, commanded in enumerate(np.asarray(rows.poses, dtype=float)):
        t, lv = int(rows.touch[k]), int(rows.level[k])
        group = groups.index((t, lv))
        config = counters.get(group, 0)  # the row's place in its group, measured or not: a resumed run's key
        counters[group] = config + 1
        if (group, config) in passed:
            continue
        touch = setup.touches[t]
        reference, mounting = setup.reference(touch.reference), setup.mounting(touch.mounting)
        if placed != (touch.reference, touch.levels[lv]):
            placed = (touch.reference, touch.levels[lv])
            machine.place_reference(*placed)
        if mounted != touch.mounting:
            mounted = touch.mounting
            machine.mount_indicators(mounted)
        reading, reason = _touch_reference(machine, motion, model, reference, mounting, commanded, travel)
        if log is not None:
            log.append(ConfigurationOutcome(group, config, reading is not None, 0, reason))
        if reading is None:
            continue
        dq, now = machine.read_encoders(), clock()
        if writer is not None:
            writer.append(
                group, config, dq, [reading], motion.direction, now, reference=touch.reference, mounting=mounted
            )
        times.append(now)
        directions.append(motion.direction.copy())
        touch_rows.append(t)
        level_rows.append(lv)
        readings.append(dq)
        offsets.append(reading - 0.5 * travel)
        if progress is not None and (k + 1) % 20 == 0:
            progress(f"set-up {setup.name}: {k + 1}/{len(rows.poses)} configurations, {len(offsets)} measured")
    return SetupData(
        np.array(touch_rows, dtype=int),
        np.array(level_rows, dtype=int),
        np.array(readings, dtype=float).reshape(-1, 6),
        np.array(offsets, dtype=float),
        np.array(times, dtype=float),
        np.array(directions, dtype=int).reshape(-1, 6),
    )


def _touch_reference(
    machine: SetupMachine,
    motion: LegMotion,
    model: Geometry,
    reference: Reference,
    mounting: Mounting,
    commanded: np.ndarray,
    travel: float,
) -> tuple[float | None, str]:
    """The constraint motion onto one configuration: its reading within the band, or None (skipped), and why.

    A reading out of travel says only which way the surface is (free: beyond the plunger; bottomed
    out: closer than its travel): the platform then steps that way along the normal by 0.45 of the
    travel, so the plunger never passes its end, for at most :data:`SETUP_TOUCH_OFF_STEPS` steps.
    """
    target = np.array(commanded, dtype=float)
    # the plunger's direction as the model has it: a reading's offset is a move of this much along it
    along = float(reference.normal @ (rotation_matrix(target[:3]) @ np.asarray(mounting.axis, dtype=float)))
    normal = np.asarray(reference.normal, dtype=float)
    corrections, steps, offset = 0, 0, math.nan
    while True:
        legs = inverse_kinematics(model, target)
        try:  # one way onto the configuration, then every step keeps each leg's direction
            motion.move(machine, motion.one_way(legs) if steps == corrections == 0 else motion.correction(legs))
        except HardwareError as error:
            if getattr(error, "fatal", False):
                raise
            machine.log_event(f"configuration skipped: {error}", "WARNING")
            return None, str(error)
        measured = machine.read_indicators()
        if not measured.ok:  # free (0) or bottomed out (travel): step toward the surface, or back
            if steps == SETUP_TOUCH_OFF_STEPS:
                reason = f"the {mounting.name} reading stayed out of travel over {steps} steps of {0.45 * travel:g} mm"
                machine.log_event(f"configuration skipped: {reason}", "WARNING")
                return None, reason
            steps += 1
            direction = -1.0 if measured.values[0] <= 0.5 * travel else 1.0
            target[3:] += direction * 0.45 * travel * along * normal
            continue
        offset = float(measured.values[0]) - 0.5 * travel
        if abs(offset) <= SETUP_BAND:
            return float(measured.values[0]), f"within ±{SETUP_BAND:g} mm of mid-travel"
        if corrections == SETUP_ROUNDS:
            break
        corrections += 1
        target[3:] += offset * along * normal
    reason = f"the {mounting.name} reading is {offset:+.3f} mm from mid-travel after {SETUP_ROUNDS} corrections"
    machine.log_event(f"configuration skipped: {reason}", "WARNING")
    return None, reason
