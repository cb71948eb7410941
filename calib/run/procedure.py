"""The commissioning procedure: drive a machine through a design and record what it measures.

It talks to the machine only through the hardware protocol
(:class:`calib.acquisition.hardware.Machine`), so the same procedure runs on the virtual
PMC and on a real controller. For each constraint plane:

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

import csv
import dataclasses
import io
import logging
import os
import time
from collections.abc import Callable, Collection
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


@dataclasses.dataclass(frozen=True)
class ConfigurationOutcome:
    """What happened at one planned configuration."""

    plane: int
    config: int
    accepted: bool
    rounds: int  # corrections commanded by the generator
    reason: str
    readings: np.ndarray | None = None  # the accepted readings, mm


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
        """Correction rounds of the accepted configurations (touch-offs excluded)."""
        return np.array([o.rounds for o in self.outcomes if o.accepted and o.config > 0], dtype=int)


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
        previous = self.motor
        for waypoint in path:
            step = waypoint - previous
            self.direction = np.where(step > 0.0, 1, np.where(step < 0.0, -1, self.direction))
            previous = waypoint
        self.motor = np.array(path[-1])

    def one_way(self, target: np.ndarray) -> np.ndarray:
        """Waypoints (2, 6) to the encoder ``target``: every leg from below, overshooting, so each ends extending."""
        return np.array([target - self.settings.overshoot, target])

    def correction(self, target: np.ndarray) -> np.ndarray:
        """Waypoints to a corrected target keeping every leg's last direction (overshoot where it reverses)."""
        keep = np.where(self.direction == 0, 1, self.direction)
        reverses = np.sign(target - self.motor) == -keep
        before = np.where(reverses, target - keep * self.settings.overshoot, target)
        return np.array([before, target]) if np.any(reverses) else target[None]


class _Controller:
    """The procedure's model of the machine: commanded poses and the legs they need."""

    def __init__(self, model: Geometry, design: Design, settings: ProcedureSettings) -> None:
        self.model, self.design, self.settings = model, design, settings
        self.operator = design.operator
        self.balls = self.operator.sensing_points(model)
        self.travel = design.setup.indicator_travel
        self.motion = LegMotion(settings)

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

    def approach(self, target: np.ndarray, centre: np.ndarray) -> np.ndarray:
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


def run_procedure(
    machine: Machine,
    design: Design,
    writer: MeasurementWriter,
    settings: ProcedureSettings | None = None,
    model: Geometry | None = None,
    progress: Callable[[str], None] | None = None,
    done: dict[tuple[int, int], np.ndarray] | None = None,
    *,
    skipped: Collection[tuple[int, int]] = (),
    log: OutcomeLog | None = None,
    touch_offs: dict[int, np.ndarray] | None = None,
    after: float | None = None,
) -> ProcedureResult:
    """Commission ``machine`` along ``design``, appending every accepted configuration to ``writer``.

    Parameters
    ----------
    machine : Machine
        Real or virtual, driven only through the hardware protocol.
    design : Design
        Planes and configurations (commanded poses on the design model).
    writer : MeasurementWriter
    settings : ProcedureSettings, optional
    model : Geometry, optional
        The controller's model of the machine (default: the design's).
    progress : callable, optional
        Receives one line per configuration.
    done : dict, optional
        Configurations already in the measurement file (a resumed run): (plane, config) →
        readings. They are not visited again; a plane whose touch-off is among them keeps
        its set readings.
    skipped : collection of (plane, config), optional
        Configurations an earlier session skipped (a resumed run): not tried again.
        A plane whose every configuration is done or skipped gets no operator step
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
    done = done or {}
    touch_offs = touch_offs or {}
    skipped = set(skipped)
    settings = settings or ProcedureSettings()
    model = model or design.machine
    controller = _Controller(model, design, settings)
    say = progress or (lambda line: logger.info(line))
    mount = design.operator.mount
    centre_xy = tuple(design.setup.centre(model, design.operator))
    outcomes: list[ConfigurationOutcome] = []
    set_readings: dict[int, np.ndarray] = {}
    total = len(design.plane_of)
    count = 0
    mounted = False
    clock = machine_clock(machine, after)

    def record(outcome: ConfigurationOutcome) -> None:
        outcomes.append(outcome)
        if log is not None:
            log.append(outcome)

    for plane_index, plane in enumerate(design.planes):
        members = np.flatnonzero(design.plane_of == plane_index)
        if members.size == 0:
            continue
        remaining = [c for c in range(members.size) if (plane_index, c) not in done and (plane_index, c) not in skipped]
        if not remaining:  # finished in an earlier session: no operator step, no touch-off
            count += members.size
            if (plane_index, 0) in done:
                set_readings[plane_index] = np.asarray(done[(plane_index, 0)], dtype=float)
            say(f"plane {plane_index}: done in an earlier session ({members.size} configurations)")
            continue
        if not mounted:
            machine.mount_indicators(mount)
            mounted = True
        machine.set_table(plane.table_height, centre_xy)
        machine.log_event(f"plane {plane_index}: table at {plane.table_height:g} mm")
        reference = design.poses[members[0]]
        touched = _touch_off(machine, controller, reference, settings)
        if touched is None:
            for config in remaining:
                record(ConfigurationOutcome(plane_index, config, False, 0, "touch-off failed"))
            say(f"plane {plane_index}: touch-off failed, plane skipped")
            count += members.size
            continue
        shift, readings = touched
        centre = controller.raised(reference, shift)
        if (plane_index, 0) in done:  # resumed: the plane's set readings are those recorded, if they still hold
            readings = np.asarray(done[(plane_index, 0)], dtype=float)
            if plane_index in touch_offs:
                _check_set_readings(machine, controller, plane_index, touch_offs[plane_index], centre, readings)
        else:
            writer.append(plane_index, 0, machine.read_encoders(), readings, controller.motion.direction, clock())
            record(ConfigurationOutcome(plane_index, 0, True, 0, "touch-off", readings))
        set_readings[plane_index] = readings
        machine.log_event(f"plane {plane_index} config 0: touch-off, set readings {np.round(readings, 4).tolist()} mm")
        count += 1
        for config, member in enumerate(members[1:], start=1):
            if (plane_index, config) in done or (plane_index, config) in skipped:
                count += 1
                continue
            target = controller.raised(design.poses[member], shift)
            outcome = _visit(machine, controller, plane_index, config, target, centre, readings, settings)
            count += 1
            if outcome.accepted:
                writer.append(
                    plane_index, config, machine.read_encoders(), outcome.readings, controller.motion.direction, clock()
                )
                machine.log_event(f"plane {plane_index} config {config}: accepted after {outcome.rounds} round(s)")
            else:
                machine.log_event(f"plane {plane_index} config {config}: rejected: {outcome.reason}", "WARN")
            record(outcome)
            say(
                f"configuration {count}/{total} (plane {plane_index}, config {config}): "
                + (
                    f"accepted, {outcome.rounds} correction round(s)"
                    if outcome.accepted
                    else f"skipped: {outcome.reason}"
                )
            )
    return ProcedureResult(tuple(outcomes), set_readings, settings.approach)


def _check_set_readings(
    machine: Machine,
    controller: _Controller,
    plane: int,
    legs: np.ndarray,
    centre: np.ndarray,
    recorded: np.ndarray,
) -> None:
    """Return to a plane's recorded touch-off (encoder readings ``legs``) and compare the indicators with it."""
    controller.motion.move(machine, controller.approach(np.asarray(legs, dtype=float), centre))
    now = machine.read_indicators()
    difference = np.asarray(now.values, dtype=float) - recorded
    if not now.ok or np.max(np.abs(difference)) > controller.settings.resume_tolerance:
        shown = ", ".join(f"{v:.4f}" for v in now.values)
        raise SetupMoved(
            f"plane {plane}: back at the recorded touch-off the indicators read {shown} mm where the run "
            f"recorded {', '.join(f'{v:.4f}' for v in recorded)} mm (more than "
            f"{controller.settings.resume_tolerance * 1e3:g} µm apart): the indicator or the table moved between "
            "the sessions, and this session's rows would not share the plane's held value. Nothing was written; "
            "put the set-up back as it was and resume, or start a new run"
        )


def _touch_off(
    machine: Machine, controller: _Controller, reference: np.ndarray, settings: ProcedureSettings
) -> tuple[float, np.ndarray] | None:
    """Approach the plane centre and step vertically until every indicator reads within its travel."""
    shift = 0.0
    for _ in range(12):
        pose = controller.raised(reference, shift)
        try:
            controller.motion.move(machine, controller.approach(controller.legs(pose), pose))
        except HardwareError as error:
            if getattr(error, "fatal", False):
                raise
            logger.warning("touch-off: %s", error)
            return None
        readings = machine.read_indicators()
        if readings.ok:
            # centre the readings in the travel, so the plane's configurations have room either way
            centring = float(np.mean(readings.values) - 0.5 * controller.travel)
            if abs(centring) <= settings.touch_off_step / 5.0:
                return shift, readings.values
            shift += centring * float(rotation_matrix(pose[:3])[2, 2])
            continue
        # all free (reading 0): the ball is above the table, go down; pushed in fully: go up
        free = np.all(readings.values <= 0.0)
        shift += -settings.touch_off_step if free else settings.touch_off_step
    return None


def _visit(
    machine: Machine,
    controller: _Controller,
    plane: int,
    config: int,
    target: np.ndarray,
    centre: np.ndarray,
    set_values: np.ndarray,
    settings: ProcedureSettings,
) -> ConfigurationOutcome:
    """Approach one configuration and hold the indicators at their set values."""
    pose = target
    try:
        controller.motion.move(machine, controller.approach(controller.legs(pose), centre))
        for rounds in range(settings.max_rounds + 1):
            readings = machine.read_indicators()
            if not readings.ok:
                return ConfigurationOutcome(plane, config, False, rounds, "indicator out of travel")
            deviation = readings.values - set_values
            if np.all(np.abs(deviation) <= settings.acceptance):
                return ConfigurationOutcome(plane, config, True, rounds, "within the acceptance band", readings.values)
            if rounds == settings.max_rounds:
                break
            machine.log_event(
                f"readings deviate by {np.round(deviation * 1e3, 1).tolist()} µm from the set "
                f"values: correcting the legs (round {rounds + 1})"
            )
            # what the model says the machine did, from its encoders
            estimate = forward_kinematics(controller.model, machine.read_encoders(), guess=pose)
            if estimate.success:
                pose = estimate.poses
            pose = controller.corrected(pose, deviation)
            controller.motion.move(machine, controller.motion.correction(controller.legs(pose)))
    except HardwareError as error:
        if getattr(error, "fatal", False):
            raise
        return ConfigurationOutcome(plane, config, False, 0, str(error))
    return ConfigurationOutcome(
        plane,
        config,
        False,
        settings.max_rounds,
        f"not within ±{settings.acceptance * 1e3:g} µm after {settings.max_rounds} rounds",
    )
