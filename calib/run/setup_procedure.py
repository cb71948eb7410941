"""A set-up's procedure: its references measured one (touch, level) at a time through the hardware protocol.

:class:`SetupVisits`, what :func:`calib.run.procedure.run_procedure` does differently for a set-up:
the operator's steps (:meth:`calib.acquisition.hardware.SetupMachine.place_reference`, the
mountings), a touch-off onto each configuration's reference while its reading is out of travel,
then the constraint motion along the reference's normal; every move through the plate's
:class:`calib.run.procedure.LegMotion`, each configuration approached one way, alternately from
below and from above with the paper's approach so that the fit estimates each leg's lost motion
(conventions §19).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from calib import defaults
from calib.acquisition.hardware import HardwareError, Machine, SetupMachine
from calib.acquisition.setup_measurements import SetupData, setup_groups
from calib.errors import HexcalError
from calib.estimation.reference_equations import SetupRows, approach_sides
from calib.machine.geometry import Geometry
from calib.machine.kinematics import inverse_kinematics
from calib.machine.rotation import rotation_matrix
from calib.run.procedure import (
    ConfigurationOutcome,
    Done,
    Group,
    LegMotion,
    ProcedureSettings,
    Row,
    TouchOffs,
    Visits,
)
from calib.setup.references import Mounting, Reference, ReferenceSetup

#: Constraint-motion rounds on a set-up's reference, and the band about mid-travel a reading is taken in, mm:
#: a set-up's fit uses each reading's offset (conventions §19), so it need not sit at a set value.
SETUP_ROUNDS, SETUP_BAND = 3, 1.0
#: Steps of the touch-off onto a reference while a reading is out of travel (each 0.45 of the travel).
SETUP_TOUCH_OFF_STEPS = 12


class SetupVisits(Visits):
    """A set-up's procedure, as :func:`calib.run.procedure.run_procedure` takes it: ``setup`` measured along ``rows``.

    Each (touch, level) group starts with what the operator does — put its reference in
    place at its level (the plate on its blocks at a height, the square on the plate),
    mount its indicator (the probe, a side stylus) — and each configuration is reached by
    the constraint motion: commanded with ``model``, the platform moves along the
    reference's normal by what the reading says until it is within ±:data:`SETUP_BAND` of
    mid-travel (at most :data:`SETUP_ROUNDS` corrections, the outcome's rounds), after a
    touch-off while the reading is out of travel. Configurations beyond the stroke, or that no
    touch-off brings into travel, are skipped (the machine's log says why).

    Every configuration is approached one way: each leg comes by ``settings.overshoot`` from below
    (it ends extending) or from above (it ends retracting), and every touch-off step and correction
    keeps each leg's last direction (:class:`LegMotion`), so each leg's lost motion is taken up on
    one known side; each row records that side (``dir1..dir6``). With ``settings.approach``
    ``"paper"`` (the default: both ways) the configurations alternate within each (touch, level)
    group, the even-placed from below and the odd-placed from above
    (:func:`calib.estimation.reference_equations.approach_sides`), so the fit estimates each leg's
    lost motion; with ``"unidirectional"`` every one comes from below, as the plate's unidirectional
    approach. The rows' ``plane`` is their (touch, level) group
    (:func:`calib.acquisition.setup_measurements.setup_groups`), ``config`` their place among the
    group's rows in ``rows`` (a resumed run's ``done`` and ``skipped`` name them so); the settings
    also give the feed rate.

    Parameters
    ----------
    model : Geometry
        The controller's model of the machine.
    setup : ReferenceSetup
        As the controller knows it (nominal normals and balls).
    rows : SetupRows
        The configurations (:func:`calib.design.mixed.design_rows`), in the order measured.
    travel : float, mm
        The indicators' travel (default the default sensing's).
    """

    approach = "paper"

    def __init__(self, model: Geometry, setup: ReferenceSetup, rows: SetupRows, travel: float | None = None) -> None:
        self.model, self.setup, self.rows = model, setup, rows
        self.travel = defaults.SENSING.indicator_travel if travel is None else float(travel)
        self.touch_level = setup_groups(setup)

    def begin(self, machine: Machine, settings: ProcedureSettings, done: Done, touch_offs: TouchOffs) -> None:
        if not isinstance(machine, SetupMachine):
            raise HexcalError(
                f"{type(machine).__name__}: this machine cannot be given a set-up's references (no place_reference "
                "operator step); measure the plate with the plate's procedure"
            )
        self.motion, self.approach = LegMotion(settings), settings.approach
        # each row's side, by its place in its group: the key a resumed run's rows keep
        self.sides = approach_sides(self.rows, settings.approach == "paper")
        self.set_readings = {}  # none: a set-up's fit takes each reading's offset (conventions §19)
        self.placed: tuple[str, float] | None = None
        self.mounted: str | None = None
        self.kept: list[tuple[int, int, np.ndarray, float, float, np.ndarray]] = []

    def groups(self) -> list[Group]:
        """Each run of consecutive rows on one (touch, level), its rows numbered on from the group's earlier ones."""
        counters: dict[int, int] = {}
        self.row_of: dict[tuple[int, int], int] = {}  # (group, config) → its row, in the rows' order
        for k, (t, lv) in enumerate(zip(self.rows.touch.tolist(), self.rows.level.tolist(), strict=True)):
            group = self.touch_level.index((int(t), int(lv)))
            config = counters.get(group, 0)  # the row's place in its group, measured or not: a resumed run's key
            counters[group] = config + 1
            self.row_of[(group, config)] = k
        touches = [self.setup.touches[t] for t, _ in self.touch_level]
        columns = [{"reference": touch.reference, "mounting": touch.mounting} for touch in touches]
        runs = itertools.groupby(self.row_of, key=lambda key: key[0])  # each run of consecutive rows on one group
        return [Group(group, tuple(config for _, config in run), columns=columns[group]) for group, run in runs]

    def prepare(self, machine: Machine, group: Group) -> None:
        """Put the group's reference at its level, mount its indicator: each when it changes."""
        t, lv = self.touch_level[group.plane]
        touch = self.setup.touches[t]
        if self.placed != (touch.reference, touch.levels[lv]):
            self.placed = (touch.reference, touch.levels[lv])
            machine.place_reference(*self.placed)
        if self.mounted != touch.mounting:
            self.mounted = touch.mounting
            machine.mount_indicators(self.mounted)

    def reach(self, machine: Machine, group: Group, config: int) -> ConfigurationOutcome:
        touch = self.setup.touches[self.touch_level[group.plane][0]]
        reference, mounting = self.setup.reference(touch.reference), self.setup.mounting(touch.mounting)
        row = self.row_of[(group.plane, config)]
        commanded = np.asarray(self.rows.poses[row], dtype=float)
        reading, rounds, reason = self._touch_reference(machine, reference, mounting, commanded, self.sides[row] < 0)
        readings = None if reading is None else np.array([reading])
        return ConfigurationOutcome(group.plane, config, reading is not None, rounds, reason, readings)

    def settled(self, machine: Machine, outcome: ConfigurationOutcome, row: Row | None) -> None:
        """Keep an accepted row (:meth:`data`); a skipped one's reason is in the machine's log already."""
        if row is not None:
            t, lv = self.touch_level[outcome.plane]
            offset = float(outcome.readings[0]) - 0.5 * self.travel
            self.kept.append((t, lv, row[0], offset, row[1], self.motion.direction.copy()))

    def progress(self, outcome: ConfigurationOutcome, count: int, total: int) -> str | None:
        """A line every 20 configurations, where one is measured."""
        if outcome.accepted and count % 20 == 0:
            return f"set-up {self.setup.name}: {count}/{total} configurations, {len(self.kept)} measured"
        return None

    def data(self) -> SetupData:
        """The last run's rows (offsets from mid-travel) and each leg's last direction."""
        kinds = (int, int, float, float, float, int)  # touch, level, dq, offset, time, directions
        columns = zip(*self.kept, strict=True) if self.kept else ([],) * 6
        arrays = (np.array(column, dtype=kind) for column, kind in zip(columns, kinds, strict=True))
        touch, level, dq, offsets, times, directions = arrays
        return SetupData(touch, level, dq.reshape(-1, 6), offsets, times, directions.reshape(-1, 6))

    def _touch_reference(
        self, machine: SetupMachine, reference: Reference, mounting: Mounting, commanded: np.ndarray, above: bool
    ) -> tuple[float | None, int, str]:
        """The constraint motion onto one configuration, approached from below (or from ``above``): its reading
        within the band, or None (skipped), the corrections it took and why (a touch-off's steps are no
        corrections; a refused move counts none, as the plate's).

        A reading out of travel says only which way the surface is (free: beyond the plunger; bottomed
        out: closer than its travel): the platform then steps that way along the normal by 0.45 of the
        travel, so the plunger never passes its end, for at most :data:`SETUP_TOUCH_OFF_STEPS` steps.
        """
        motion, travel = self.motion, self.travel
        target = np.array(commanded, dtype=float)
        # the plunger's direction as the model has it: a reading's offset is a move of this much along it
        along = float(reference.normal @ (rotation_matrix(target[:3]) @ np.asarray(mounting.axis, dtype=float)))
        normal = np.asarray(reference.normal, dtype=float)
        corrections, steps, offset = 0, 0, math.nan
        while True:
            legs = inverse_kinematics(self.model, target)
            try:  # one way onto the configuration, then every step keeps each leg's direction
                first = steps == corrections == 0
                motion.move(machine, motion.one_way(legs, above) if first else motion.correction(legs))
            except HardwareError as error:
                if getattr(error, "fatal", False):
                    raise
                machine.log_event(f"configuration skipped: {error}", "WARNING")
                return None, 0, str(error)
            measured = machine.read_indicators()
            if not measured.ok:  # free (0) or bottomed out (travel): step toward the surface, or back
                if steps == SETUP_TOUCH_OFF_STEPS:
                    reason = (
                        f"the {mounting.name} reading stayed out of travel over {steps} steps of {0.45 * travel:g} mm"
                    )
                    machine.log_event(f"configuration skipped: {reason}", "WARNING")
                    return None, corrections, reason
                steps += 1
                direction = -1.0 if measured.values[0] <= 0.5 * travel else 1.0
                target[3:] += direction * 0.45 * travel * along * normal
                continue
            offset = float(measured.values[0]) - 0.5 * travel
            if abs(offset) <= SETUP_BAND:
                return float(measured.values[0]), corrections, f"within ±{SETUP_BAND:g} mm of mid-travel"
            if corrections == SETUP_ROUNDS:
                break
            corrections += 1
            target[3:] += offset * along * normal
        reason = f"the {mounting.name} reading is {offset:+.3f} mm from mid-travel after {SETUP_ROUNDS} corrections"
        machine.log_event(f"configuration skipped: {reason}", "WARNING")
        return None, corrections, reason
