"""The virtual machine: the hardware protocol over emulated servos, table and indicators.

:class:`VirtualMachine` holds what every virtual PMC has — leg drives with
backlash and encoders, the table, the indicators, the time-parametrised paths
and the recording — and a :class:`Platform`: how the platform actually moves
along a path. The kinematic twin and the physics testbed are the same
machine with another platform (composition: each names its
:attr:`VirtualMachine.platform_type`, and the machine is otherwise theirs alike).
What it asks of a recording is :class:`PathRecorder`, which
:class:`testbed.recording.Recorder` implements (the recording imports the
machine, never the other way).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Callable
from typing import Protocol

import numpy as np

from calib import Geometry, point_positions, rotation_matrix
from calib.acquisition.hardware import DEFAULT_FEED_RATE, IndicatorMount, IndicatorReadings, MoveRefused, MoveResult
from calib.errors import HexcalError
from calib.machine.geometry import mounted_balls

from .emulation import HardwareOptions, IndicatorModel, LegDrive, TableSurface
from .imperfections import Imperfections

#: Time step of path samples, s (the physics timestep).
PATH_STEP = 1e-3
#: Path samples kept for the recording and solved by the twin: every n-th (10 ms), and every waypoint.
PATH_DECIMATION = 10
#: Thermal creep below this since the platform was last placed is not worth re-placing it for, mm
#: (1 nm of leg: a thousandth of the indicators' resolution).
HOLD_TOLERANCE = 1e-6


class Platform(Protocol):
    """How the platform of a virtual machine moves: the physics, or the true geometry's kinematics."""

    kind: str

    def pose(self) -> np.ndarray:
        """The platform's true pose (6,) in {W}, rad and mm."""

    def run(self, samples: PathSamples, recording: bool) -> tuple[bool, float, np.ndarray]:
        """Move along ``samples`` (its ``legs``: actuator extensions from encoder zero).

        Returns (settled, settle time s, poses (n, 6) if ``recording`` else
        empty). Raises ``MoveRefused`` — and is then where it was — if the legs
        cannot follow the path (the machine does not assemble there).
        """

    def hold(self, legs: np.ndarray) -> None:
        """The actuators have crept to ``legs`` (6,) mm while the machine stood still (thermal growth)."""

    def place_table(self, table: TableSurface) -> None:
        """Put the table where ``table`` says, in the simulator if there is one."""

    def restart(self) -> None:
        """Back to the state it was made in (at home, at rest), without building it again."""


@dataclasses.dataclass(frozen=True)
class PathSamples:
    """One move, sampled every ``PATH_STEP``: the motor commands and what the legs did."""

    times: np.ndarray  # (n,) s, machine time
    motor: np.ndarray  # (n, 6) mm, commanded motor positions (encoder side)
    legs: np.ndarray  # (n, 6) mm, leg extensions after backlash (servo set-points)
    segment_ends: np.ndarray  # indices into the samples where each waypoint is reached

    def kept(self) -> np.ndarray:
        """The samples kept for the recording and solved by the twin: every ``PATH_DECIMATION``-th, every waypoint."""
        return np.unique(np.r_[np.arange(0, len(self.times), PATH_DECIMATION), self.segment_ends])

    def at_kept(self, poses: np.ndarray) -> np.ndarray:
        """Poses (n, 6) at every sample from ``poses`` at the :meth:`kept` ones; NaN at the others."""
        spread = np.full((len(self.times), 6), np.nan)
        spread[self.kept()] = poses
        return spread


class PathRecorder(Protocol):
    """What a virtual machine tells its recording (:class:`testbed.recording.Recorder`): every path, reading,
    table placement and event, at machine time ``time`` s."""

    def start(self, machine: VirtualMachine) -> None:
        """The machine as made: its static scene (the truth's frames and points, the table)."""

    def log_table(self, time: float, table: TableSurface) -> None:
        """The table placed (its centre and height)."""

    def log_path(self, samples: PathSamples, poses: np.ndarray) -> None:
        """One move: its samples and the platform's poses (n, 6) along them (empty where not known)."""

    def log_pose(self, time: float, pose: np.ndarray) -> None:
        """The platform's true pose (6,)."""

    def log_scalars(self, time: float, entity: str, values: np.ndarray) -> None:
        """One reading: ``encoders`` or ``indicators/{mount}``."""

    def log_event(self, time: float, text: str, level: str = "INFO") -> None:
        """A line of the procedure's or the operator's log."""

    def mark_configurations(self, times: np.ndarray, first: int = 0) -> None:
        """Times (n,) s of the session's measurement rows, the first of them row ``first``."""

    def close(self) -> None:
        """Finish the recording (idempotent)."""


def motor_profile(
    start: np.ndarray, waypoints: np.ndarray, feed_rate: float, step: float = PATH_STEP
) -> tuple[np.ndarray, np.ndarray]:
    """Motor positions (n, 6) and segment-end indices for a path through ``waypoints`` (k, 6), mm.

    Each segment takes distance / feed_rate (the largest leg travel at the
    feed rate) with a cosine velocity profile, so every leg starts and stops
    smoothly and moves monotonically within a segment.
    """
    samples = []
    current = np.asarray(start, dtype=float)
    for target in waypoints:
        distance = float(np.max(np.abs(target - current)))
        count = max(1, math.ceil(distance / feed_rate / step))
        fraction = (1.0 - np.cos(np.pi * np.arange(1, count + 1) / count)) / 2.0
        samples.append(current + fraction[:, None] * (target - current))
        current = np.asarray(target, dtype=float)
    return np.concatenate(samples), np.cumsum([len(s) for s in samples]) - 1


class VirtualMachine(contextlib.AbstractContextManager):
    """A virtual PMC implementing :class:`calib.acquisition.hardware.Machine`.

    Parameters
    ----------
    truth : Geometry
        The true machine (which the calibration core does not know).
    options : HardwareOptions
        Backlash, encoder, table and indicator imperfections.
    rng : numpy.random.Generator, int or None
        Seeds the table's height map and the indicator noise (independent streams).
    recorder : PathRecorder, optional
        Receives every path, reading and event (a :class:`testbed.recording.Recorder`).
    imperfections : Imperfections, optional
        The machine's mechanics beyond its geometry: lead error and backlash
        (in the drives), thermal growth and timing (here), joints and compliance
        (in the platform, :attr:`platform_type`: :class:`testbed.twin.KinematicPlatform`,
        :class:`testbed.physics.PhysicsPlatform`). Default: none, the calibration model itself.
    """

    #: How the platform moves, made from the truth and the imperfections (each kind of machine names its own).
    platform_type: Callable[[Geometry, Imperfections], Platform]

    def __init__(
        self,
        truth: Geometry,
        options: HardwareOptions | None = None,
        rng: np.random.Generator | int | None = None,
        recorder: PathRecorder | None = None,
        imperfections: Imperfections | None = None,
    ) -> None:
        imperfections = imperfections or Imperfections()  # none: the model itself
        self.truth = truth
        self.imperfections = imperfections
        self.platform = self.platform_type(truth, imperfections)
        self.kind = self.platform.kind  # "twin" or "physics"
        self.options = options or HardwareOptions()
        seed = rng if isinstance(rng, int) or rng is None else int(rng.integers(2**63))
        table_seed, noise_seed = np.random.SeedSequence(seed).spawn(2)
        self.drive = LegDrive(imperfections.backlash.lost_motion, self.options.encoder_resolution, imperfections.lead)
        self.table = TableSurface(self.options.table_size, self.options.flatness, np.random.default_rng(table_seed))
        self.indicators = IndicatorModel(self.options, np.random.default_rng(noise_seed))
        # the indicators' noise stream as made, for restart()
        self._noise = self.indicators.rng.bit_generator.state
        self._start()
        self.recorder = recorder
        if recorder is not None:
            recorder.start(self)

    def _start(self) -> None:
        """The state the machine is made in: at zero time, cold, the probe mounted, the table at 0 under the probe."""
        self.heating = np.zeros(6)  # the screws' heating state, µm (thermal growth)
        self._placed = np.zeros(6)  # the actuator extensions the platform was last put at, mm
        self.mount: IndicatorMount = "probe"
        self.time = 0.0
        self.table.place(0.0, point_positions(self.truth.home_pose, self.truth.probe_ball)[:2])
        self.platform.place_table(self.table)

    # ------------------------------------------------------------------ operator steps
    def set_table(self, height: float, centre: tuple[float, float] | None = None) -> None:
        centre = self.table.centre if centre is None else np.asarray(centre, dtype=float)
        self.idle(self.imperfections.timing.table_change_s)  # the operator takes time; the machine warms or cools
        self.table.place(height, centre)
        self.platform.place_table(self.table)
        if self.recorder is not None:
            self.recorder.log_table(self.time, self.table)
        self.log_event(f"operator: table at {height:g} mm, centre {np.round(centre, 3).tolist()} mm")

    def mount_indicators(self, mount: IndicatorMount) -> None:
        if mount not in ("probe", "fixture"):
            raise HexcalError(f"mount: expected 'probe' or 'fixture', got {mount!r}")
        self.idle(self.imperfections.timing.mount_s)
        self.mount = mount
        self.log_event(f"operator: mounted the {mount}")

    # ------------------------------------------------------------------ protocol
    def move_legs(self, path: np.ndarray, feed_rate: float = DEFAULT_FEED_RATE) -> MoveResult:
        path = np.atleast_2d(np.asarray(path, dtype=float))
        if path.ndim != 2 or path.shape[1] != 6 or not np.all(np.isfinite(path)):
            raise MoveRefused(f"move refused: expected finite encoder targets of shape (k, 6), got {path.shape}")
        if not feed_rate > 0.0:
            raise MoveRefused(f"move refused: feed rate must be positive, got {feed_rate}")
        lower, upper = self.truth.stroke
        outside = (path < lower) | (path > upper)
        if np.any(outside):
            row, leg = np.argwhere(outside)[0]
            raise MoveRefused(
                f"move refused: leg {leg + 1} target {path[row, leg]:.4f} mm (waypoint {row}) is beyond the "
                f"stroke [{lower:g}, {upper:g}] mm"
            )
        motor, ends = motor_profile(self.drive.motor, path, feed_rate)
        before = self.drive.state()
        legs = self.drive.follow_path(motor, ends)
        times = self.time + PATH_STEP * np.arange(1, len(motor) + 1)
        heating = self.heating
        thermal = self.imperfections.thermal
        if thermal.active:
            speeds = np.diff(np.vstack([before[0], motor]), axis=0) / PATH_STEP
            states = thermal.heat(self.heating, speeds, PATH_STEP)
            legs = legs + thermal.growth(times, self.truth.leg_offsets + legs, states)
            heating = states[-1]
        samples = PathSamples(times, motor, legs, ends)
        try:
            settled, settle_time, poses = self.platform.run(samples, self.recorder is not None)
        except MoveRefused:  # the machine did not move: neither did its drives
            self.drive.restore(before)
            raise
        self.heating = heating
        self._placed = legs[-1].copy()
        self.time = float(times[-1])
        self.idle(settle_time)
        if self.recorder is not None:
            self.recorder.log_path(samples, poses)
        message = "settled" if settled else "did not settle within the settle time"
        return MoveResult(settled, float(len(motor) * PATH_STEP + settle_time), self.read_encoders(), message)

    def read_encoders(self) -> np.ndarray:
        readings = self.drive.encoders()
        if self.recorder is not None:
            self.recorder.log_scalars(self.time, "encoders", readings)
            self.recorder.log_pose(self.time, self.pose())
        return readings

    def read_indicators(self) -> IndicatorReadings:
        self.idle(self.imperfections.timing.dwell_s)  # let it settle before reading, as an operator does
        pose = self.pose()
        balls = point_positions(pose, mounted_balls(self.truth, self.mount))
        values, in_travel = self.indicators.read(balls, rotation_matrix(pose[:3])[:, 2], self.table)
        if self.recorder is not None:
            self.recorder.log_scalars(self.time, f"indicators/{self.mount}", values)
        return IndicatorReadings(values, in_travel)

    def log_event(self, text: str, level: str = "INFO") -> None:
        if self.recorder is not None:
            self.recorder.log_event(self.time, text, level)

    # ------------------------------------------------------------------ machine time
    def actuators(self) -> np.ndarray:
        """True actuator extensions from encoder zero (6,), mm, now: the drive's leg and its thermal growth."""
        legs = self.drive.leg
        if self.imperfections.thermal.active:
            legs = legs + self.imperfections.thermal.growth(self.time, self.truth.leg_offsets + legs, self.heating)
        return legs

    def idle(self, seconds: float) -> None:
        """Let ``seconds`` of machine time pass at rest: the thermal state advances, analytically.

        No physics is stepped while nothing moves; if the legs grew, the platform
        is held at the new lengths.
        """
        if seconds <= 0.0:
            return
        self.time += seconds
        thermal = self.imperfections.thermal
        if thermal.active:
            self.heating = thermal.cool(self.heating, seconds)
            legs = self.actuators()
            if np.max(np.abs(legs - self._placed)) > HOLD_TOLERANCE:
                self.platform.hold(legs)
                self._placed = legs

    # ------------------------------------------------------------------ truth (evaluation only)
    def leg_extensions(self) -> np.ndarray:
        """True leg extensions from encoder zero (6,), mm: what the legs did after lead error and backlash."""
        return self.drive.leg.copy()

    def clock(self) -> float:
        """Machine time, s: moves, settling, dwells and operator steps since the machine was made."""
        return self.time

    def pose(self) -> np.ndarray:
        """The platform's true pose (6,) in {W}, rad and mm."""
        return self.platform.pose()

    def restart(self) -> None:
        """Switch the machine off and on again, cold: exactly the machine as it was made, without rebuilding it.

        The clock back at zero, the screws at room temperature, the drives at encoder zero centred in
        their play, the platform at home at rest, the probe mounted, the table where it was, the
        indicators' noise from the start of its stream: a check after the measuring (the working volume,
        a ballbar session) sees the very machine a new one of the same truth, imperfections and seed
        would be, none of the state the measuring left (its time, heat, last directions). A physics
        machine keeps its compiled model. The recording, if any, is finished first: it is the measuring's.
        """
        self.close()
        self.recorder = None
        self.drive.restore((np.zeros(6), np.zeros(6)))  # at encoder zero, centred in the play
        self.indicators.rng.bit_generator.state = self._noise
        self.platform.restart()
        self._start()

    def close(self) -> None:
        """Finish the recording."""
        if self.recorder is not None:
            self.recorder.close()

    def __exit__(self, *exc: object) -> None:
        self.close()
