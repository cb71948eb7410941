"""The commissioning procedure: drive a machine through a design and record what it measures.

It talks to the machine only through the hardware protocol
(:class:`calib.acquisition.hardware.Machine`), so the same procedure runs on the virtual
PMC and on a real controller. :func:`run_procedure` is the one procedure of every
calibration: group by group, an operator's step, the group's start, then each
configuration reached and its row written as it is accepted. What differs between the
plate and a set-up of references is its :class:`Visits`: :class:`PlateVisits` here,
:class:`calib.run.setup_procedure.SetupVisits` for a set-up. For the plate, per
constraint plane:

1. operator steps: mount the indicators of the set-up, put the table at the
   plane's height under them;
2. touch-off at the plane's centre (its first configuration) until every
   indicator reads within its travel; the readings there are the plane's set
   readings (for C3 on a tilted plane, three different ones — conventions §8);
3. for each planned configuration, in visiting order: the backlash-avoiding
   approach, the automatic constraint-motion generator (read the indicators,
   compute from the model the leg corrections that cancel the deviation,
   command them, repeat until every reading is within ±acceptance of its set
   value), then read the encoders and append the row to the measurement file.

Every correction keeps each leg's last direction of motion (a leg that must
go back overshoots and comes again), so each leg ends a configuration with its
lost motion taken up on a known side; the row records that side (``dir1..6``),
which lets the identification estimate the backlash the paper's approach
leaves in the data.

A configuration that cannot be reached or does not converge in
``max_rounds`` is logged and skipped, never fatal.
"""

from __future__ import annotations

import abc
import csv
import dataclasses
import io
import logging
import os
import time
from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from typing import Literal

import numpy as np

from calib import defaults
from calib.acquisition.hardware import DEFAULT_FEED_RATE, HardwareError, Machine
from calib.acquisition.measurements import MeasurementError, MeasurementWriter, split_tail
from calib.design import Design
from calib.errors import HexcalError
from calib.machine.geometry import Geometry
from calib.machine.kinematics import forward_kinematics, inverse_kinematics, point_positions
from calib.machine.rotation import rotation_matrix
from calib.setup.planes import frame_coordinates, poses_from_frame

logger = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class ProcedureSettings:
    """How the procedure moves and when it accepts a configuration (mm).

    Parameters
    ----------
    acceptance : float, mm
        A configuration counts when every reading is within ± this of its set value (paper: 2 µm).
    max_rounds : int
        Correction rounds of the constraint-motion generator before a configuration is skipped.
    approach : {"paper", "unidirectional"}
        ``"paper"``: move up and down at the plane centre, then out to the
        configuration, so every approach starts from the same place (paper §6).
        ``"unidirectional"``: every leg's final move runs in the same direction
        (extending), overshooting by ``overshoot``; corrections too.
    lift : float, mm
        How far the platform rises at the plane centre in the paper's approach.
    overshoot : float, mm
        The unidirectional approach's overshoot; must exceed the legs' lost motion.
    feed_rate : float, mm/s
    touch_off_step : float, mm
        Vertical step while seeking contact at touch-off.
    resume_tolerance : float, mm
        A resumed plane's indicators, back at the recorded touch-off's encoder readings, must read
        the recorded set values within this: more, and the indicator or the table moved between
        the sessions (a remounted indicator is millimetres off; a few µm are the lost motion, the
        noise and the heat of a pause).
    """

    acceptance: float = defaults.default("acceptance")
    max_rounds: int = 8
    approach: Literal["paper", "unidirectional"] = "paper"
    lift: float = 5.0
    overshoot: float = 0.05
    feed_rate: float = DEFAULT_FEED_RATE
    touch_off_step: float = 5.0
    resume_tolerance: float = 0.01

    def __post_init__(self) -> None:
        if self.approach not in ("paper", "unidirectional"):
            raise HexcalError(f"approach: expected 'paper' or 'unidirectional', got {self.approach!r}")
        if not (self.acceptance > 0.0 and self.max_rounds >= 1 and self.feed_rate > 0.0):
            raise HexcalError("ProcedureSettings: acceptance and feed rate must be positive, max_rounds ≥ 1")


class SetupMoved(HexcalError):
    """A resumed session's indicators do not read what the run recorded at a plane's touch-off."""


#: The reason of a plate's touch-off outcome (its plane's config 0): no correction rounds to count.
TOUCH_OFF = "touch-off"


@dataclasses.dataclass(frozen=True)
class ConfigurationOutcome:
    """What happened at one planned configuration."""

    plane: int
    config: int
    accepted: bool
    rounds: int  # corrections commanded by the generator
    reason: str
    readings: np.ndarray | None = None  # the accepted readings, mm (the row's)


@dataclasses.dataclass(frozen=True)
class ProcedureResult:
    """Outcomes of every planned configuration, and each plane's set readings."""

    outcomes: tuple[ConfigurationOutcome, ...]
    set_readings: dict[int, np.ndarray]
    approach: str

    @property
    def accepted(self) -> int:
        return sum(o.accepted for o in self.outcomes)

    @property
    def skipped(self) -> list[ConfigurationOutcome]:
        return [o for o in self.outcomes if not o.accepted]

    def rounds(self) -> np.ndarray:
        """Correction rounds of the accepted configurations (the plate's touch-offs excluded)."""
        return np.array([o.rounds for o in self.outcomes if o.accepted and o.reason != TOUCH_OFF], dtype=int)


class LegMotion:
    """What the controller commanded: each leg's last motor target and direction of motion (+1, −1; 0 unmoved).

    The controller knows what it commanded, so it knows on which side each leg took up its lost
    motion; every move of a procedure goes through here, the plate's and a set-up's alike.
    """

    def __init__(self, settings: ProcedureSettings) -> None:
        self.settings = settings
        self.motor = np.zeros(6)
        self.direction = np.zeros(6, dtype=int)

    def move(self, machine: Machine, path: np.ndarray) -> None:
        """Command ``path`` (k, 6) and remember the motor targets and each leg's last direction."""
        machine.move_legs(path, self.settings.feed_rate)
        for step in np.diff(np.vstack([self.motor, path]), axis=0):
            self.direction = np.where(step > 0.0, 1, np.where(step < 0.0, -1, self.direction))
        self.motor = np.array(path[-1])

    def one_way(self, target: np.ndarray, from_above: bool = False) -> np.ndarray:
        """Waypoints (2, 6) to the encoder ``target``: every leg from below, overshooting, so each ends extending
        (``from_above``: from above, so each ends retracting)."""
        if from_above:
            return np.array([target + self.settings.overshoot, target])
        return np.array([target - self.settings.overshoot, target])

    def correction(self, target: np.ndarray) -> np.ndarray:
        """Waypoints to a corrected target keeping every leg's last direction (overshoot where it reverses)."""
        keep = np.where(self.direction == 0, 1, self.direction)
        reverses = np.sign(target - self.motor) == -keep
        before = np.where(reverses, target - keep * self.settings.overshoot, target)
        return np.array([before, target]) if np.any(reverses) else target[None]


OUTCOME_COLUMNS = ("plane", "config", "accepted", "rounds", "reason")


class OutcomeLog:
    """What happened at every visited configuration, appended and flushed row by row (``outcomes.csv``).

    The measurement file holds the accepted configurations; this log holds the
    skipped ones too, with the reason, so that a resumed run knows what not to
    try again.
    """

    def __init__(self, path: str | os.PathLike[str], resume: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        exists = resume and self.path.exists() and self.path.stat().st_size > 0
        if exists:
            body, tail = split_tail(self.path.read_bytes().decode("utf-8"))  # as stored, \r\n and all
            if tail:  # a line cut short when the run stopped
                with open(self.path, "r+", encoding="utf-8") as stream:
                    stream.truncate(len(body.encode("utf-8")))
        self._stream = open(self.path, "a" if exists else "w", newline="", encoding="utf-8")
        self._writer = csv.writer(self._stream, lineterminator="\n")
        if not exists:
            self._writer.writerow(OUTCOME_COLUMNS)
            self._flush()

    def _flush(self) -> None:
        self._stream.flush()
        os.fsync(self._stream.fileno())

    def append(self, outcome: ConfigurationOutcome) -> None:
        self._writer.writerow([outcome.plane, outcome.config, int(outcome.accepted), outcome.rounds, outcome.reason])
        self._flush()

    def close(self) -> None:
        if not self._stream.closed:
            self._stream.close()

    def __enter__(self) -> OutcomeLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_skipped(path: str | os.PathLike[str]) -> dict[tuple[int, int], str]:
    """Configurations an earlier session skipped, (plane, config) → reason, from its ``outcomes.csv``."""
    path = Path(path)
    if not path.is_file():
        return {}
    body, _ = split_tail(path.read_text(encoding="utf-8"))
    skipped: dict[tuple[int, int], str] = {}
    for row in csv.DictReader(io.StringIO(body)):
        try:
            key = (int(row["plane"]), int(row["config"]))
            if row["accepted"] == "0":
                skipped[key] = row["reason"]
            else:
                skipped.pop(key, None)
        except (KeyError, TypeError, ValueError):
            raise MeasurementError(f"{path}: malformed outcome row {row}") from None
    return skipped


def machine_clock(machine: Machine, after: float | None = None) -> Callable[[], float]:
    """The machine time of a row, s: the machine's ``clock()``, or the wall clock from now where it says None.

    ``after``: the last machine time a resumed run recorded. A clock that restarted (a new session of a
    virtual machine, a controller switched off) is shifted to continue from it, so a run's ``time_s``
    never goes back; a clock that kept counting is taken as it is.
    """
    if machine.clock() is not None:
        read = lambda: float(machine.clock())  # noqa: E731
    else:
        started = time.monotonic()
        read = lambda: time.monotonic() - started  # noqa: E731
    if after is None:
        return read
    offset = max(0.0, after - read())
    return lambda: read() + offset


#: A resumed run's rows, (plane, config) → readings (mm), and its touch-offs, plane → encoder readings (6,) mm.
Done, TouchOffs = Mapping[tuple[int, int], np.ndarray], Mapping[int, np.ndarray]
#: An accepted configuration's row: encoder readings (6,) mm and machine time, s.
Row = tuple[np.ndarray, float]


@dataclasses.dataclass(frozen=True)
class Group:
    """Configurations measured after one operator step: a plate's plane, a set-up's (touch, level) in turn."""

    plane: int  # the rows' plane: the plate's plane, a set-up's (touch, level) group
    configs: tuple[int, ...]  # its configurations in visiting order (the rows' config)
    opening: bool = False  # the first is measured by the group's start (the plate's touch-off), not reached alone
    columns: Mapping[str, str] = dataclasses.field(default_factory=dict)  # the rows' further (reference, mounting)


@dataclasses.dataclass(frozen=True)
class Started:
    """A group's start: the outcome of the configuration it measured, to write, or why the group cannot go on."""

    outcome: ConfigurationOutcome | None = None
    failed: str | None = None


class Visits(abc.ABC):
    """What differs between the plate's procedure and a set-up's; :func:`run_procedure` does the rest, once.

    How a group is prepared (the operator's step), how it starts, how one configuration is
    reached and what the run keeps and says of it. :meth:`begin` starts a run: what a
    strategy keeps is of its last run.
    """

    #: The approach the run records: ``"paper"`` or ``"unidirectional"``.
    approach: str
    #: Every move of the run: each row's leg directions (``dir1..dir6``) are its.
    motion: LegMotion
    #: Each group's set readings (the plate's planes), mm.
    set_readings: dict[int, np.ndarray]

    @abc.abstractmethod
    def begin(self, machine: Machine, settings: ProcedureSettings, done: Done, touch_offs: TouchOffs) -> None:
        """A new run on ``machine`` with ``settings``, a resumed run's rows ``done`` and its touch-offs."""

    @abc.abstractmethod
    def groups(self) -> list[Group]:
        """The groups in the order measured."""

    def passed_over(self, group: Group) -> str | None:
        """A group an earlier session finished (no operator step): what the progress says of it."""
        return None

    @abc.abstractmethod
    def prepare(self, machine: Machine, group: Group) -> None:
        """The operator's step before a group."""

    def start(self, machine: Machine, group: Group) -> Started:
        """What the machine does before a group's configurations are reached one by one."""
        return Started()

    @abc.abstractmethod
    def reach(self, machine: Machine, group: Group, config: int) -> ConfigurationOutcome:
        """Reach one configuration and say whether it is accepted (its readings then the row's)."""

    @abc.abstractmethod
    def settled(self, machine: Machine, outcome: ConfigurationOutcome, row: Row | None) -> None:
        """After an outcome (its ``row`` written if accepted): what the machine's log says, what the strategy keeps."""

    @abc.abstractmethod
    def progress(self, outcome: ConfigurationOutcome, count: int, total: int) -> str | None:
        """The progress line after the ``count``-th of ``total`` configurations, if any."""


def run_procedure(
    machine: Machine,
    design: Design | Visits,
    writer: MeasurementWriter | None = None,
    settings: ProcedureSettings | None = None,
    model: Geometry | None = None,
    progress: Callable[[str], None] | None = None,
    done: Done | None = None,
    *,
    skipped: Collection[tuple[int, int]] = (),
    log: OutcomeLog | None = None,
    touch_offs: TouchOffs | None = None,
    after: float | None = None,
) -> ProcedureResult:
    """Commission ``machine`` along ``design``, appending every accepted configuration to ``writer``.

    Group by group in order: the operator's step (once, unless an earlier session finished the
    group), the group's start, then each configuration reached; an accepted one's row goes to
    ``writer`` with its machine time and each leg's last direction, every outcome to ``log``.

    Parameters
    ----------
    machine : Machine
        Real or virtual, driven only through the hardware protocol.
    design : Design or Visits
        A plate's planes and configurations (commanded poses on the design model), measured by
        :class:`PlateVisits`; or a set-up's (:class:`calib.run.setup_procedure.SetupVisits`).
    writer : MeasurementWriter, optional
        None: the rows are not written (a set-up's strategy keeps its own).
    settings : ProcedureSettings, optional
    model : Geometry, optional
        The controller's model of the machine (default: the design's; a plate's only).
    progress : callable, optional
        Receives the progress lines (a plate's: one per configuration).
    done : dict, optional
        Configurations already in the measurement file (a resumed run): (plane, config) →
        readings. They are not visited again; a plane whose touch-off is among them keeps
        its set readings.
    skipped : collection of (plane, config), optional
        Configurations an earlier session skipped (a resumed run): not tried again.
        A group whose every configuration is done or skipped gets no operator step
        (no mounting, no table) and no touch-off.
    log : OutcomeLog, optional
        Receives the outcome of every configuration visited.
    touch_offs : dict, optional
        A resumed run's recorded touch-offs: plane → its encoder readings (6,) mm. Before a plane
        goes on, the machine returns there and its indicators must read the recorded set values
        (within ``settings.resume_tolerance``); otherwise :class:`SetupMoved` stops the session
        before anything is written, since the rows of both sessions would not share one held value.
    after : float, s, optional
        The last machine time the run recorded: this session's times continue from it.

    Raises
    ------
    SetupMoved
        A resumed plane's indicators read other set values than the run recorded.
    """
    if isinstance(design, Visits):
        if model is not None:
            raise HexcalError("run_procedure: a model is a plate design's; a set-up's strategy has its own")
        visits = design
    else:
        visits = PlateVisits(design, model)
    done = done or {}
    passed = set(done) | set(skipped)
    settings = settings or ProcedureSettings()
    say = progress or (lambda line: logger.info(line))
    visits.begin(machine, settings, done, touch_offs or {})
    clock = machine_clock(machine, after)
    groups = visits.groups()
    total = sum(len(group.configs) for group in groups)
    outcomes: list[ConfigurationOutcome] = []
    count = 0

    def record(outcome: ConfigurationOutcome) -> None:
        outcomes.append(outcome)
        if log is not None:
            log.append(outcome)

    def keep(group: Group, outcome: ConfigurationOutcome) -> None:
        row = (machine.read_encoders(), clock()) if outcome.accepted else None
        if row is not None and writer is not None:
            writer.append(
                group.plane, outcome.config, row[0], outcome.readings, visits.motion.direction, row[1], **group.columns
            )
        visits.settled(machine, outcome, row)
        record(outcome)
        if (line := visits.progress(outcome, count, total)) is not None:
            say(line)

    for group in groups:
        left = [config for config in group.configs if (group.plane, config) not in passed]
        if not left:  # finished in an earlier session: no operator step, no touch-off
            count += len(group.configs)
            if (line := visits.passed_over(group)) is not None:
                say(line)
            continue
        visits.prepare(machine, group)
        started = visits.start(machine, group)
        if started.failed is not None:
            for config in left:
                record(ConfigurationOutcome(group.plane, config, False, 0, started.failed))
            say(f"plane {group.plane}: {started.failed}, plane skipped")
            count += len(group.configs)
            continue
        reached = group.configs
        if group.opening:  # the start measured the first (the plate's touch-off)
            count += 1
            if started.outcome is not None:
                keep(group, started.outcome)
            reached = group.configs[1:]
        for config in reached:
            count += 1
            if (group.plane, config) not in passed:
                keep(group, visits.reach(machine, group, config))
    return ProcedureResult(tuple(outcomes), dict(visits.set_readings), visits.approach)


class PlateVisits(Visits):
    """The plate's procedure (C1/C3): per plane the table at its height, a touch-off, then each configuration.

    The indicators are mounted once; each plane's touch-off at its centre (its config 0) gives
    the plane's set readings (conventions §8), and every other configuration is approached (the
    paper's approach or one way, :class:`ProcedureSettings`) and corrected until the indicators
    read their set values. A resumed plane whose touch-off is recorded is first checked there
    (:class:`SetupMoved`). Its model of the machine (``model``, the controller's) gives the poses it
    commands and the legs they need.
    """

    def __init__(self, design: Design, model: Geometry | None = None) -> None:
        self.design, self.model = design, model or design.machine

    def begin(self, machine: Machine, settings: ProcedureSettings, done: Done, touch_offs: TouchOffs) -> None:
        self.settings, self.done, self.touch_offs = settings, done, touch_offs
        self.operator = self.design.operator
        self.balls = self.operator.sensing_points(self.model)
        self.motion, self.approach = LegMotion(settings), settings.approach
        self.centre_xy = tuple(self.design.setup.centre(self.model, self.operator))
        self.members = {p: np.flatnonzero(self.design.plane_of == p) for p in range(len(self.design.planes))}
        self.set_readings = {}
        self.mounted = False

    def groups(self) -> list[Group]:
        return [Group(p, tuple(range(m.size)), opening=True) for p, m in self.members.items() if m.size]

    def passed_over(self, group: Group) -> str | None:
        if (group.plane, 0) in self.done:
            self.set_readings[group.plane] = np.asarray(self.done[(group.plane, 0)], dtype=float)
        return f"plane {group.plane}: done in an earlier session ({len(group.configs)} configurations)"

    def prepare(self, machine: Machine, group: Group) -> None:
        """Mount the indicators (once), put the table at the plane's height."""
        if not self.mounted:
            machine.mount_indicators(self.operator.mount)
            self.mounted = True
        height = self.design.planes[group.plane].table_height
        machine.set_table(height, self.centre_xy)
        machine.log_event(f"plane {group.plane}: table at {height:g} mm")

    def start(self, machine: Machine, group: Group) -> Started:
        """The touch-off: the plane's set readings (a resumed plane's as recorded, if they still hold)."""
        plane = group.plane
        reference = self.design.poses[self.members[plane][0]]
        touched = self._touch_off(machine, reference)
        if touched is None:
            return Started(failed="touch-off failed")
        self.shift, readings = touched
        self.centre = self.raised(reference, self.shift)
        if (plane, 0) in self.done:
            readings = np.asarray(self.done[(plane, 0)], dtype=float)
            if plane in self.touch_offs:
                self._check_set_readings(machine, plane, readings)
            self.set_readings[plane] = readings
            self._touched_off(machine, plane)
            return Started()
        self.set_readings[plane] = readings
        return Started(ConfigurationOutcome(plane, 0, True, 0, TOUCH_OFF, readings))

    def reach(self, machine: Machine, group: Group, config: int) -> ConfigurationOutcome:
        """Approach one configuration and hold the indicators at their set values."""
        plane, settings = group.plane, self.settings
        pose = self.raised(self.design.poses[self.members[plane][config]], self.shift)
        set_values = self.set_readings[plane]
        try:
            self.motion.move(machine, self.route(self.legs(pose), self.centre))
            for rounds in range(settings.max_rounds + 1):
                readings = machine.read_indicators()
                if not readings.ok:
                    return ConfigurationOutcome(plane, config, False, rounds, "indicator out of travel")
                deviation = readings.values - set_values
                if np.all(np.abs(deviation) <= settings.acceptance):
                    return ConfigurationOutcome(
                        plane, config, True, rounds, "within the acceptance band", readings.values
                    )
                if rounds == settings.max_rounds:
                    break
                machine.log_event(
                    f"readings deviate by {np.round(deviation * 1e3, 1).tolist()} µm from the set "
                    f"values: correcting the legs (round {rounds + 1})"
                )
                # what the model says the machine did, from its encoders
                estimate = forward_kinematics(self.model, machine.read_encoders(), guess=pose)
                if estimate.success:
                    pose = estimate.poses
                pose = self.corrected(pose, deviation)
                self.motion.move(machine, self.motion.correction(self.legs(pose)))
        except HardwareError as error:
            if getattr(error, "fatal", False):
                raise
            return ConfigurationOutcome(plane, config, False, 0, str(error))
        reason = f"not within ±{settings.acceptance * 1e3:g} µm after {settings.max_rounds} rounds"
        return ConfigurationOutcome(plane, config, False, settings.max_rounds, reason)

    def settled(self, machine: Machine, outcome: ConfigurationOutcome, row: Row | None) -> None:
        plane, config = outcome.plane, outcome.config
        if config == 0:
            self._touched_off(machine, plane)
        elif outcome.accepted:
            machine.log_event(f"plane {plane} config {config}: accepted after {outcome.rounds} round(s)")
        else:
            machine.log_event(f"plane {plane} config {config}: rejected: {outcome.reason}", "WARN")

    def progress(self, outcome: ConfigurationOutcome, count: int, total: int) -> str | None:
        if outcome.config == 0:
            return None
        return f"configuration {count}/{total} (plane {outcome.plane}, config {outcome.config}): " + (
            f"accepted, {outcome.rounds} correction round(s)" if outcome.accepted else f"skipped: {outcome.reason}"
        )

    def legs(self, pose: np.ndarray) -> np.ndarray:
        return inverse_kinematics(self.model, pose)

    def raised(self, pose: np.ndarray, dz: float) -> np.ndarray:
        """The pose with the operator's frame moved ``dz`` mm along Z_W."""
        coordinates = frame_coordinates(self.model, self.operator, pose)
        coordinates[5] += dz
        return poses_from_frame(self.model, self.operator, coordinates)

    def corrected(self, pose: np.ndarray, deviation: np.ndarray) -> np.ndarray:
        """The pose that cancels reading deviations (m,) mm, from the model.

        A reading above its set value means the ball is low: raise it by the
        deviation along the plunger. One ball (C1): move the probe frame
        straight up. Three balls (C3): solve for the change of Ω_x, Ω_y, P_z
        that moves each ball's height by its own amount.
        """
        lift = deviation * rotation_matrix(pose[:3])[2, 2]
        if len(self.balls) == 1:
            return self.raised(pose, float(lift[0]))
        step = 1e-6
        base = point_positions(pose, self.balls)[:, 2]
        jacobian = np.empty((3, 3))
        for column, coordinate in enumerate((0, 1, 5)):
            shifted = pose.copy()
            shifted[coordinate] += step
            jacobian[:, column] = (point_positions(shifted, self.balls)[:, 2] - base) / step
        change = np.linalg.solve(jacobian, lift)
        corrected = pose.copy()
        corrected[[0, 1, 5]] += change
        return corrected

    def route(self, target: np.ndarray, centre: np.ndarray) -> np.ndarray:
        """Waypoints (k, 6) to the encoder ``target`` from wherever the machine is.

        Paper: to the plane ``centre`` (a pose), up by ``lift`` and back down, then out to the
        target; a leg that would move less than the overshoot from the centre comes from below,
        so that every leg's last move takes up the lost motion. Unidirectional: every leg
        from below, overshooting.
        """
        if self.settings.approach == "unidirectional":
            return self.motion.one_way(target)
        middle = self.legs(centre)
        up = self.legs(self.raised(centre, self.settings.lift))
        short = np.abs(target - middle) < self.settings.overshoot
        return np.array([middle, up, middle, np.where(short, target - self.settings.overshoot, target), target])

    def _touch_off(self, machine: Machine, reference: np.ndarray) -> tuple[float, np.ndarray] | None:
        """Approach the plane centre and step vertically until every indicator reads within its travel."""
        step, shift = self.settings.touch_off_step, 0.0
        for _ in range(12):
            pose = self.raised(reference, shift)
            try:
                self.motion.move(machine, self.route(self.legs(pose), pose))
            except HardwareError as error:
                if getattr(error, "fatal", False):
                    raise
                logger.warning("touch-off: %s", error)
                return None
            readings = machine.read_indicators()
            if readings.ok:
                # centre the readings in the travel, so the plane's configurations have room either way
                centring = float(np.mean(readings.values) - 0.5 * self.design.setup.indicator_travel)
                if abs(centring) <= step / 5.0:
                    return shift, readings.values
                shift += centring * float(rotation_matrix(pose[:3])[2, 2])
                continue
            # all free (reading 0): the ball is above the table, go down; pushed in fully: go up
            free = np.all(readings.values <= 0.0)
            shift += -step if free else step
        return None

    def _touched_off(self, machine: Machine, plane: int) -> None:
        readings = self.set_readings[plane]
        machine.log_event(f"plane {plane} config 0: touch-off, set readings {np.round(readings, 4).tolist()} mm")

    def _check_set_readings(self, machine: Machine, plane: int, recorded: np.ndarray) -> None:
        """Return to a plane's recorded touch-off (its encoder readings) and compare the indicators with it."""
        tolerance = self.settings.resume_tolerance
        legs = np.asarray(self.touch_offs[plane], dtype=float)
        self.motion.move(machine, self.route(legs, self.centre))
        now = machine.read_indicators()
        difference = np.asarray(now.values, dtype=float) - recorded
        if not now.ok or np.max(np.abs(difference)) > tolerance:
            shown = ", ".join(f"{v:.4f}" for v in now.values)
            raise SetupMoved(
                f"plane {plane}: back at the recorded touch-off the indicators read {shown} mm where the run "
                f"recorded {', '.join(f'{v:.4f}' for v in recorded)} mm (more than {tolerance * 1e3:g} µm "
                "apart): the indicator or the table moved between the sessions, and this session's rows would not "
                "share the plane's held value. Nothing was written; put the set-up back as it was and resume, or "
                "start a new run"
            )
