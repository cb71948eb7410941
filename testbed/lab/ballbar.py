"""A virtual ballbar on the virtual machine: the instrument and its circular tests.

The bar is an instrument like the indicators: its own length noise and
resolution, a measuring range (a real one has about ±1 mm; beyond it the
reading is flagged, not taken), and a centre ball placed by hand — set where
the machine puts its tool when commanded to the centre, off by a placement
error the controller does not know. The spindle ball is the tool point (the
true probe ball). The machine is driven only through the hardware protocol,
the circle commanded with any machine model (:mod:`calib.checks.ballbar`), or a
plan's circles (:mod:`calib.checks.ballbar_plan`) through the controller's compensations
(:func:`run_plan`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from calib import Geometry, inverse_kinematics, point_positions
from calib.acquisition.hardware import Machine, MoveRefused
from calib.checks import ballbar as iso
from calib.checks.ballbar_plan import BallbarPlan
from calib.machine.screws import ScrewCompensation
from calib.run.layout import BALLBAR_FOLDER
from calib.run.statement import BallbarCircles

from .evaluation import commanding_model
from .references import ScrewCompensated


@dataclasses.dataclass(frozen=True)
class VirtualBallbar:
    """The instrument (mm).

    Parameters
    ----------
    noise : float, mm
        1σ of a length reading (a telescoping ballbar's transducer: 0.1 µm).
    resolution : float, mm
        Quantum of a reading (0.1 µm).
    measuring_range : float, mm
        ± travel of the bar about its nominal length (±1 mm).
    placement : float, mm
        1σ per axis of where the centre ball ends up against where the machine put it (20 µm).
    """

    noise: float = 0.1e-3
    resolution: float = 0.1e-3
    measuring_range: float = 1.0
    placement: float = 20e-3

    @classmethod
    def exact(cls) -> VirtualBallbar:
        """Exact readings of a bar with the real range (an ``--ideal`` run's): no noise, quantum or placement error."""
        return cls(noise=0.0, resolution=0.0, placement=0.0)

    @classmethod
    def ideal(cls) -> VirtualBallbar:
        """A perfect bar of unlimited range, centre ball exactly placed: what the truth itself would give."""
        return cls(noise=0.0, resolution=0.0, measuring_range=math.inf, placement=0.0)

    def read(self, lengths: np.ndarray, radius: float, rng: np.random.Generator) -> np.ndarray:
        """Readings (n,), mm, of true deviations ``lengths − radius``; NaN beyond the measuring range."""
        deviation = np.asarray(lengths, dtype=float) - radius
        reading = deviation + (rng.normal(0.0, self.noise, deviation.shape) if self.noise > 0.0 else 0.0)
        if self.resolution > 0.0:
            reading = np.round(reading / self.resolution) * self.resolution
        # a bar gives no number beyond its range, its own noise's included (a trace file is read so)
        taken = (np.abs(deviation) <= self.measuring_range) & (np.abs(reading) <= self.measuring_range)
        return np.where(taken, reading, np.nan)


@dataclasses.dataclass(frozen=True)
class BallbarRun:
    """A circle measured on a virtual machine: the bar's trace and the truth's own.

    ``truth`` is the same circle evaluated from the true tool points about the
    true centre ball by an ideal bar (no noise, no resolution, no range).
    ``tool_points`` (n, 3) and ``ball`` (3,) are those true positions, mm in the true {W}.
    """

    trace: iso.BallbarTrace
    truth: iso.BallbarTrace
    tool_points: np.ndarray
    ball: np.ndarray


def run_circle(
    machine: Machine,
    truth: Geometry,
    model: Geometry,
    plane: str,
    direction: str,
    bar: VirtualBallbar | None = None,
    rng: np.random.Generator | int | None = None,
    radius: float = iso.DEFAULT_RADIUS,
    points: int = iso.DEFAULT_POINTS,
    feed: float = iso.DEFAULT_FEED,
    label: str | None = None,
    centre: np.ndarray | None = None,
    orientation: np.ndarray | None = None,
) -> BallbarRun:
    """Command one circle with ``model`` on ``machine`` (a virtual one, whose ``pose()`` is the truth).

    The machine goes to the centre first (where the ball is set, off by the bar's
    placement error), then round the circle point by point at ``feed``, stopping
    where the bar leaves its range (the points not reached read over range).
    ``label`` names the commanding model in the trace's header (default its name);
    ``centre`` (3,) mm and ``orientation`` (3,) rad place the circle (default: about
    the tool at home, level: :func:`calib.checks.ballbar.circle_poses`).
    """
    bar = bar or VirtualBallbar()
    rng = np.random.default_rng(rng)
    angles = iso.circle_angles(direction, points)
    poses, centre = iso.circle_poses(model, plane, radius, angles, centre, orientation)
    centre_pose, _ = iso.circle_poses(model, plane, 0.0, np.zeros(1), centre, orientation)
    feed_rate = feed / 60.0  # mm/s of the tool; the legs move at most as fast
    machine.move_legs(inverse_kinematics(model, centre_pose), feed_rate=max(feed_rate, 1.0))
    ball = point_positions(machine.pose()[None], truth.probe_ball)[0] + rng.normal(0.0, bar.placement, 3)
    tools = np.full((len(angles), 3), np.nan)
    for k, legs in enumerate(inverse_kinematics(model, poses)):
        machine.move_legs(legs[None], feed_rate=max(feed_rate, 1.0))
        tools[k] = point_positions(machine.pose()[None], truth.probe_ball)[0]
        if abs(np.linalg.norm(tools[k] - ball) - radius) > bar.measuring_range:
            break  # as a ballbar program does: the test stops where the bar leaves its range
    label = label or model.name
    readings = bar.read(np.linalg.norm(tools - ball, axis=1), radius, rng)
    trace = iso.BallbarTrace(plane, radius, centre, direction, feed, label, angles, readings, bar.measuring_range)
    ideal = dataclasses.replace(trace, deviations=iso.radial_deviations(tools, ball, radius), measuring_range=math.inf)
    return BallbarRun(trace, ideal, tools, ball)


class PlayCompensated:
    """A machine commanded through a controller's play compensation (LinuxCNC's ``[JOINT_n] BACKLASH``): a leg
    whose target is below its last one is commanded its calibrated lost motion shorter until it extends again
    (:mod:`testbed.lab.at_use`'s rule). Wraps any :class:`calib.acquisition.hardware.Machine`; the legs are
    taken to arrive extending before the first move (the calibration's approach, the statement's datum).
    """

    #: A target this close to the last one (mm) keeps the leg's direction.
    STILL = 1e-9

    def __init__(self, machine, play: np.ndarray) -> None:
        self.machine, self.play = machine, np.asarray(play, dtype=float)
        self.last: np.ndarray | None = None
        self.retracting = np.zeros(6)

    def move_legs(self, path: np.ndarray, feed_rate: float | None = None):
        path = np.atleast_2d(np.asarray(path, dtype=float))
        last = self.machine.read_encoders() if self.last is None else self.last
        commanded = np.empty_like(path)
        for k, target in enumerate(path):
            step = target - last
            self.retracting = np.where(step < -self.STILL, 1.0, np.where(step > self.STILL, 0.0, self.retracting))
            commanded[k], last = target - self.play * self.retracting, target
        self.last = last
        return self.machine.move_legs(commanded) if feed_rate is None else self.machine.move_legs(commanded, feed_rate)

    def __getattr__(self, name: str):
        return getattr(self.machine, name)


def run_plan(
    plan: BallbarPlan,
    machine: Machine,
    truth: Geometry,
    model: Geometry,
    bar: VirtualBallbar | None = None,
    rng: np.random.Generator | int | None = None,
    points: int = iso.DEFAULT_POINTS,
    screws: ScrewCompensation | None = None,
) -> dict[str, BallbarRun]:
    """A plan's circles (:mod:`calib.checks.ballbar_plan`) on ``machine``, one after the other as in a shop,
    commanded with the calibrated ``model`` through the controller's compensations: the play the model holds
    (:class:`PlayCompensated`) and ``screws``, each leg's screw as calibrated (:class:`ScrewCompensated`).

    Returns each circle's run by its plan name (a circle the machine refused is left out: the verdict names it
    as not measured); ``run.trace`` is what a real bar writes (``trace.save``), read back the same way.
    """
    rng = np.random.default_rng(rng)
    controlled = machine if screws is None else ScrewCompensated(machine, screws)
    if model.play_compensation is not None:
        controlled = PlayCompensated(controlled, model.play_compensation)
    runs = {}
    for planned in plan.circles:
        c, feed = planned.circle, plan.feed_mm_per_min
        where = {"radius": c.radius, "points": points, "feed": feed, "centre": c.centre, "orientation": c.orientation}
        try:
            runs[planned.name] = run_circle(controlled, truth, model, c.plane, c.direction, bar, rng, **where)
        except MoveRefused:
            continue
    return runs


#: Points per circle on the physics testbed (each is a simulated move; the twin takes the default).
PHYSICS_POINTS = 72
#: ``{model}-model.toml`` in the run's ``ballbar/`` (:data:`calib.run.layout.BALLBAR_FOLDER`): the machine model
#: that commanded the circles, which their header names.
MODEL_SUFFIX = "-model.toml"


def commanding_models(truth: Geometry, design: Geometry, identification) -> dict[str, Geometry]:
    """The models a run's ballbar test commands: the design's, and the calibration's where it converged.

    Under C3, which does not identify the tool point, the calibrated model commands
    with the true probe ball (a preset tool), as in the accuracy check.
    """
    calibrated = commanding_model(truth, identification)
    return {"design": design} if calibrated is None else {"design": design, "calibrated": calibrated}


def _circular_deviation(trace: iso.BallbarTrace) -> float | None:
    """G of ``trace``, µm (None: it cannot be evaluated)."""
    result = iso.evaluate_trace(trace)
    return None if result is None else result.circular_deviation_um


def ballbar_check(
    truth: Geometry,
    models: dict[str, Geometry],
    machine: Callable[[], Machine],
    folder: Path,
    bar: VirtualBallbar | None = None,
    rng: np.random.Generator | int | None = None,
    points: int = iso.DEFAULT_POINTS,
    screws: ScrewCompensation | None = None,
) -> dict[str, BallbarCircles]:
    """Circles in every plane, both directions, commanded with each model on a fresh virtual machine each.

    ``screws``: each leg's screw as a calibration with the lead or periodic model estimated it; the controller
    compensates it when it commands the ``calibrated`` model (:class:`testbed.lab.references.ScrewCompensated`).
    Returns per plane its :class:`calib.run.statement.BallbarCircles`.

    Writes each trace to ``folder/ballbar/{model}-{plane}-{direction}.csv``, the model
    that commanded it beside them (``{model}-model.toml``, the header's ``model``: a
    copied run folder, or its ballbar folder alone, still names it), and returns, per
    plane, ``{model}_um`` (G, the larger direction; None where the bar went over range
    or a move was refused) and ``calibrated_truth_um`` (:class:`BallbarRun`).
    """
    rng = np.random.default_rng(rng)
    (folder / BALLBAR_FOLDER).mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, float | None]] = {plane: {} for plane in iso.PLANES}
    for label, model in models.items():
        # the model as it commanded, beside its traces: the run's calibrated.toml is not it under C3 (the tool
        # preset) nor written when the fit was refused, and a path out of the folder breaks when it is copied
        header = model.save(folder / BALLBAR_FOLDER / f"{label}{MODEL_SUFFIX}").name
        with machine() as made:  # one test session per model: circle after circle, as in a shop
            fresh = ScrewCompensated(made, screws) if screws is not None and label == "calibrated" else made
            for plane in iso.PLANES:
                measured, true = [], []
                for direction in iso.DIRECTIONS:
                    try:
                        run = run_circle(fresh, truth, model, plane, direction, bar, rng, points=points, label=header)
                    except MoveRefused:
                        measured.append(None)
                        continue
                    run.trace.save(folder / BALLBAR_FOLDER / f"{label}-{plane}-{direction}.csv")
                    measured.append(_circular_deviation(run.trace))
                    true.append(_circular_deviation(run.truth))  # None where the circle stopped early
                results[plane][f"{label}_um"] = None if None in measured else max(measured)
                if label == "calibrated":
                    complete = len(true) == len(iso.DIRECTIONS) and None not in true
                    results[plane]["calibrated_truth_um"] = max(true) if complete else None
    return {plane: BallbarCircles.from_dict(circles) for plane, circles in results.items()}
