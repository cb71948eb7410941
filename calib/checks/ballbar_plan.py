"""Ballbar circles planned where a calibration's statement is least sure, and the verdict on their traces.

A calibration's accuracy statement (:func:`calib.estimation.accuracy.predict_accuracy`) is taken of draws of the
calibrated machine's errors (:func:`calib.estimation.accuracy.statement_draws`: the covariance, the declared lead and
how it shifted the fit, and every source at use). The same draws at a circle's poses say what a ballbar would read
there: the centre ball is set where the machine puts the tool at the circle's centre (the centre pose is the draws'
reference), so the bar reads d(θ) = u(θ)·(e(θ) − e(centre)) at the probe ball, u the radial direction, plus each
draw's lost motion where a leg arrives retracting along the path in the circle's direction (from the legs' velocity
signs; the centre's own approach drops out: a constant shift is the trace's first harmonic). Per draw the circle's G
and radius error follow (:func:`circle_statistics`), with the bar's own noise and length uncertainty
(:data:`BAR_NOISE`, :data:`BAR_LENGTH`). Bars are length-calibrated: the radius error is a reading, and it is what a
screw's lead scale shows most.

**G of the smooth trace.** The plan's G is the span of the trace's harmonics 2 to :data:`HARMONICS` about the
least-squares circle, not ISO 230-4's span of every reading (reported beside it). What the statement is made of is
smooth in the pose — the geometry, the leads' scales, the joints, the load, the heat — and over a circle it is nearly
a polynomial of low degree in the position: harmonics up to 4. The screws' periodic error (at a 10 mm lead, 20 or more
undulations per revolution) and the bar's sampling of it are above: ISO's G holds them in full where the statement's
3-D error hardly does, so that a trace would fail for a ripple the statement is right to make little of, and its G
would depend on how finely the bar samples.

**Where** (:func:`plan_ballbar`): candidates over the statement's working volume — its lowest, middle and highest
heights and a few centres (each circle inside the volume's box where its radius allows, else centred on that axis),
the three planes, level and tilted by ± the volume's tilt about X and about Y, both directions — are drawn at
:data:`SEARCH_POINTS` per circle; the plan keeps the ``count`` whose bands are largest (the 95th percentiles of G and
of |radius error| added: where the statement is least sure, a wrong calibration has the most room to show), the
largest of each plane first, no two at one plane and centre (a trace names its circle by plane, centre, radius and
direction: :func:`match_trace`).

**Bands**: the kept circles are drawn again at :data:`PLAN_POINTS` per circle, all from the same :data:`PLAN_DRAWS`
draws. Each circle's 95th percentiles q_G and q_r standardise its draws; per draw the largest of G/q_G and |r|/q_r over
every circle is the plan's exceedance, and its 95th percentile k (≥ 1) makes each band k·q. A calibration whose errors
are as its statement draws them then passes with probability 0.95 over the whole plan, however many circles — a
Bonferroni level per circle would ask less of each circle only by assuming them independent, when one lead or one joint
error moves them all. Only the calibrated model, its covariance, its declared conditions and the traces enter; never a
truth.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from calib.checks.ballbar import (
    DEFAULT_FEED,
    DEFAULT_RADIUS,
    DIRECTIONS,
    PLANES,
    BallbarTrace,
    check_plane,
    check_radius,
    circle_angles,
    circle_gcode,
    circle_poses,
    evaluate_trace,
)
from calib.errors import HexcalError
from calib.estimation.accuracy import LEAD_SCALES, PERIODIC_TERMS, MeasurementBias, predict_accuracy, statement_draws
from calib.estimation.result import IdentificationResult
from calib.estimation.setup_fit import tables_left
from calib.estimation.use import LEG_OFFSETS, UseConditions
from calib.files import json_text, write_text_atomic
from calib.machine.geometry import Geometry
from calib.machine.kinematics import inverse_kinematics, point_positions, within_stroke
from calib.machine.rotation import angles_from_matrix, rotation_matrix
from calib.machine.statics import leg_deflections
from calib.machine.workspace import VOLUME_MARGIN, Workspace, workspace_summary
from calib.setup.budget import ErrorBudget

PLAN_FILE = "ballbar-plan.json"
#: Circles a plan holds by default.
DEFAULT_CIRCLES = 6
#: Points per circle of the candidates (5°) and of the kept circles' bands (2°: no screw's ripple aliases below
#: :data:`HARMONICS`; a trace's own sampling is its own).
SEARCH_POINTS, PLAN_POINTS = 72, 180
#: Draws of the candidates (enough to rank them), and of the kept circles' joint band.
SEARCH_DRAWS, PLAN_DRAWS = 200, 1000
#: The plan's joint level: a calibration as its statement draws it passes every circle this often.
LEVEL = 95.0
#: The harmonics up to which a trace's G is taken (:func:`circle_statistics`; module docstring).
HARMONICS = 4
#: A ballbar's own 1σ per reading (a telescoping bar's transducer) and of its calibrated length, mm.
BAR_NOISE, BAR_LENGTH = 0.1e-3, 0.5e-3
#: A trace's header matches a plan's circle within these, mm (the centre as a bar's software may round it).
CENTRE_TOLERANCE, RADIUS_TOLERANCE = 1.0, 0.5
#: Poses per call of the statement's draws (bounds memory: draws × poses × 2 points × 3).
CHUNK_POSES = 1500


# ---------------------------------------------------------------------- the statement behind a plan
@dataclasses.dataclass(frozen=True)
class Statement:
    """What a calibration's accuracy statement is drawn from (:func:`calib.estimation.accuracy.statement_draws`).

    ``max_um``: the statement as the identification recorded it; ``notes``: what of it could not be
    drawn again (said in the plan); ``commanded``: the controller's model where it is not ``model`` (under a
    declared payload, the rigid estimate's point-joint equivalent).
    """

    model: Geometry
    covariance: np.ndarray
    names: tuple[str, ...]
    lead_sigma: float
    bias: MeasurementBias | None
    use: UseConditions | None
    budget: ErrorBudget
    workspace: Workspace
    max_um: float | None
    notes: tuple[str, ...] = ()
    commanded: Geometry | None = None

    @classmethod
    def of(cls, result: IdentificationResult, model: Geometry | None = None) -> Statement:
        """The statement of an identification (its ``geometry``, or ``model``: the calibrated machine file; under a
        declared payload, the rigid estimate behind it, from the identification's values).

        A set-up's fit holds the mountings' unknowns too: the statement is of the machine's and the screws' alone.
        """
        model, commanded = model or result.geometry, None
        if model is None or result.covariance is None or not len(result.parameters):
            raise HexcalError(f"the identification ({result.status.label}) has no solved machine and covariance")
        if result.use is not None and result.use.payload is not None:  # the statement is the rigid estimate's: the
            # controller's file is its point-joint equivalent under the load, whose draws are not the statement's
            free = [k for k, n in enumerate(result.parameters) if n in model.parameter_names]
            rigid = Geometry.from_parameters(result.values[free], model, [result.parameters[k] for k in free])
            commanded, model = model, dataclasses.replace(rigid, name=model.name)
            model = model.with_play_compensation(commanded.play_compensation)
        names, covariance, notes = list(result.parameters), np.asarray(result.covariance), []
        bias, budget, lead_sigma = result.bias, result.budget, result.budget.lead_sigma
        if result.setup is not None:
            screws = (*LEAD_SCALES, *PERIODIC_TERMS)
            keep = [k for k, n in enumerate(names) if n in model.parameter_names or n in screws]
            names, covariance = [names[k] for k in keep], covariance[np.ix_(keep, keep)]
            if bias is not None and bias.lead.shape[0] == len(result.parameters):  # the statement's rows of it
                bias = bias.rows(keep)
            lead_sigma = 0.0 if set(LEAD_SCALES) <= set(names) else lead_sigma  # estimated: none declared
            if set(screws) & set(names):
                notes.append("the screws were estimated: run the circles with the controller's screw compensation")
            if set(PERIODIC_TERMS) <= set(names) and result.use is not None:  # what the tables leave of it
                budget = tables_left(budget, commanded or model, result.use.lead_pitch)
        bias = None if bias is None or bias.lead.shape[0] != len(names) else bias
        if bias is None and set(LEG_OFFSETS) <= set(names) and lead_sigma > 0.0:
            notes.append(
                "the identification file does not hold how the lead during the measurement shifted the fit (its "
                "'bias', MeasurementBias: a file written before hexcal recorded it): the bands draw the declared lead "
                "at use alone, wider than the statement's, and the statement drawn again is not the recorded one"
            )
        max_um = None if result.accuracy is None else result.accuracy.max_um
        given = (model, covariance, tuple(names), lead_sigma, bias, result.use, budget, result.workspace)
        return cls(*given, max_um, tuple(notes), commanded)

    def _keywords(self) -> dict[str, object]:
        return {"bias": self.bias, "use": self.use, "budget": self.budget}

    def draws(self, poses: np.ndarray, draws: int, seed: int):
        """:func:`statement_draws` at poses: the same ``seed`` and ``draws`` give the same draws at any poses
        (nothing of them depends on the poses), so that circles drawn apart share them. Under a declared payload
        the load the controller's point-joint equivalent (``commanded``, fitted over the working volume) leaves
        is its own at these poses, not an equivalent fitted to them."""
        given, keywords = (self.model, self.covariance, self.names, poses, self.lead_sigma), self._keywords()
        payload = None if self.use is None else self.use.payload
        if payload is None or self.commanded is None:
            return statement_draws(*given, draws, seed, **keywords)
        drawn = statement_draws(*given, draws, seed, **{**keywords, "use": dataclasses.replace(self.use, payload=None)})
        needed = inverse_kinematics(self.model, poses) + leg_deflections(self.model, poses, payload)
        load = np.einsum("Pnai,ni->Pna", drawn.play_maps, inverse_kinematics(self.commanded, poses) - needed)
        return dataclasses.replace(drawn, errors=drawn.errors + (load - load[:, :1])[None])

    def recomputed_um(self) -> float:
        """The statement drawn again from these inputs over its working volume (the recorded one's draws)."""
        poses = self.workspace.poses(self.model)
        given = (self.model, self.covariance, self.names, poses, self.lead_sigma)
        return predict_accuracy(*given, **self._keywords()).max_um


# ---------------------------------------------------------------------- circles
@dataclasses.dataclass(frozen=True)
class Circle:
    """A circular test: plane, centre (3,) mm in {W}, radius mm, direction, the platform's orientation (3,) rad
    held along it (a pose's angles) and its name in words (``tilt``)."""

    plane: str
    centre: np.ndarray
    radius: float
    direction: str
    orientation: np.ndarray
    tilt: str = "level"

    def __post_init__(self) -> None:
        check_plane(self.plane)
        check_radius(self.radius)
        if self.direction not in DIRECTIONS:
            raise HexcalError(f"direction: expected ccw or cw, got {self.direction!r}")
        for name in ("centre", "orientation"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (3,) or not np.all(np.isfinite(value)):
                raise HexcalError(f"circle {name}: expected 3 finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)

    def poses(self, model: Geometry, points: int) -> tuple[np.ndarray, np.ndarray]:
        """The centre's pose (6,) and the circle's poses (points + 1, 6), from θ = 0 in its direction."""
        angles = circle_angles(self.direction, points)
        poses, _ = circle_poses(model, self.plane, self.radius, angles, self.centre, self.orientation)
        centre, _ = circle_poses(model, self.plane, 0.0, np.zeros(1), self.centre, self.orientation)
        return centre[0], poses


def circle_statistics(
    angles: np.ndarray, deviations: np.ndarray, harmonics: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """G and the radius error (...,), mm, of traces (..., n) at ``angles`` (n,), for many traces at once.

    ``harmonics`` None: :func:`evaluate_trace`'s G, the span about the least-squares centre. An order H: the
    trace fitted by its harmonics up to H, G the span of orders 2…H over a uniform 1° grid — the trace's
    smooth part, whatever its sampling (module docstring).
    """
    order = 1 if harmonics is None else int(harmonics)
    basis = np.column_stack(
        [np.ones_like(angles), *(f(k * angles) for k in range(1, order + 1) for f in (np.cos, np.sin))]
    )
    coefficients = deviations @ np.linalg.pinv(basis).T  # (..., 1 + 2·order)
    if harmonics is None:
        return np.ptp(deviations - coefficients[..., 1:3] @ basis[:, 1:3].T, axis=-1), coefficients[..., 0]
    grid = np.linspace(0.0, 2.0 * np.pi, 360, endpoint=False)
    shape = np.column_stack([f(k * grid) for k in range(2, order + 1) for f in (np.cos, np.sin)])
    return np.ptp(coefficients[..., 3:] @ shape.T, axis=-1), coefficients[..., 0]


def _retracting(model: Geometry, centre: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(n, 6) 1 where a leg arrives at each pose retracting along the path from the centre."""
    legs = inverse_kinematics(model, np.vstack([centre, poses]))
    return (np.diff(legs, axis=0) < 0.0).astype(float)


def predicted_traces(
    statement: Statement, circles: Sequence[Circle], points: int, draws: int, seed: int = 0
) -> np.ndarray:
    """Each draw's trace (draws, k, points + 1), mm, of the circles, all from the same draws, before the bar's own
    errors (module docstring)."""
    model = statement.model
    paths = [circle.poses(model, points) for circle in circles]
    traces = np.empty((draws, len(circles), points + 1))
    per_call = max(1, CHUNK_POSES // (points + 2))
    for start in range(0, len(circles), per_call):
        chunk = range(start, min(start + per_call, len(circles)))
        drawn = statement.draws(np.vstack([np.vstack([paths[k][0], paths[k][1]]) for k in chunk]), draws, seed)
        errors, offset = drawn.errors[:, 0], 0
        for k in chunk:
            circle, (centre, poses) = circles[k], paths[k]
            rows = slice(offset + 1, offset + 1 + len(poses))
            error = errors[:, rows] - errors[:, offset : offset + 1]  # (draws, n, 3): about the centre ball
            if drawn.lost is not None and drawn.play_maps is not None:
                retracting = _retracting(model, centre, poses)  # (n, 6)
                error = error + np.einsum("nai,di->dna", drawn.play_maps[0, rows] * retracting[:, None], drawn.lost)
            first, second = PLANES[circle.plane]
            angles = circle_angles(circle.direction, points)
            radial = np.zeros((len(angles), 3))
            radial[:, first], radial[:, second] = np.cos(angles), np.sin(angles)
            traces[:, k] = np.einsum("dna,na->dn", error, radial)
            offset += len(poses) + 1
    return traces


def predicted_statistics(
    statement: Statement,
    circles: Sequence[Circle],
    points: int,
    draws: int,
    seed: int = 0,
    harmonics: int | None = None,
    bar: tuple[float, float] = (BAR_NOISE, BAR_LENGTH),
) -> tuple[np.ndarray, np.ndarray]:
    """Each draw's G and radius error (draws, k), mm, of the circles (:func:`circle_statistics` of
    :func:`predicted_traces`, the bar's noise per reading and length error ``bar`` (σ, mm) added)."""
    traces = predicted_traces(statement, circles, points, draws, seed)
    noise = np.random.default_rng([seed, 1])
    traces = traces + noise.normal(0.0, bar[0], traces.shape)
    G, r = np.empty(traces.shape[:2]), np.empty(traces.shape[:2])
    for k, circle in enumerate(circles):
        G[:, k], r[:, k] = circle_statistics(circle_angles(circle.direction, points), traces[:, k], harmonics)
    return G, r + noise.normal(0.0, bar[1], r.shape)


def _levels(low: float, high: float, inside: float) -> list[float]:
    """The lowest, middle and highest centre along an axis the circle spans ±``inside`` of (middle: 0)."""
    low, high = low + inside, high - inside
    if high < low:
        return [0.0]
    return sorted({round(v, 6) for v in (low, 0.5 * (low + high), high)})


def candidate_circles(model: Geometry, workspace: Workspace, radius: float) -> list[Circle]:
    """Every candidate (module docstring) whose poses are within the stroke (the volume's margin kept)."""
    home = np.asarray(model.home_pose, dtype=float)
    tool_home = point_positions(home[None], model.probe_ball)[0]
    reach = workspace_summary(model).reach[3:]
    extent = np.asarray(workspace.half_extent)
    low, high = np.maximum(reach[:, 0], -extent), np.minimum(reach[:, 1], extent)
    c, s, R_home, tilt = math.cos(workspace.tilt), math.sin(workspace.tilt), rotation_matrix(home[:3]), workspace.tilt
    orientations = [("level", home[:3])]
    if tilt > 0.0:
        for sign in (1.0, -1.0):
            about_x = np.array([[1, 0, 0], [0, c, -sign * s], [0, sign * s, c]])
            about_y = np.array([[c, 0, sign * s], [0, 1, 0], [-sign * s, 0, c]])
            for axis, R in (("X", about_x), ("Y", about_y)):
                orientations.append((f"tilted {sign * tilt:+g} rad about {axis}", angles_from_matrix(R @ R_home)))
    found = []
    for plane, axes in PLANES.items():
        levels = [_levels(low[a], high[a], radius if a in axes else 0.0) for a in range(3)]
        centres = [np.array([x, y, z]) for x in levels[0] for y in levels[1] for z in levels[2]]
        for tilt_name, orientation in orientations:
            for offset in centres:
                circle = Circle(plane, tool_home + offset, radius, "ccw", orientation, tilt_name)
                centre, poses = circle.poses(model, SEARCH_POINTS)
                if within_stroke(model, inverse_kinematics(model, np.vstack([centre, poses])), VOLUME_MARGIN).all():
                    found += [circle, dataclasses.replace(circle, direction="cw")]
    return found


# ---------------------------------------------------------------------- the plan
#: What a plan says of each circle, µm: the statement's median and 95th percentile of G and of the radius
#: error (|r|'s), and the bands (module docstring).
PREDICTED = ("g_median_um", "g95_um", "radius_error_median_um", "radius_error95_um", "g_band_um", "radius_band_um")


@dataclasses.dataclass(frozen=True)
class PlannedCircle:
    """A circle of a plan, what the statement predicts of it and its band (µm, :data:`PREDICTED`)."""

    name: str
    circle: Circle
    g_median_um: float
    g95_um: float
    radius_error_median_um: float
    radius_error95_um: float
    g_band_um: float
    radius_band_um: float

    def to_dict(self) -> dict[str, object]:
        c = self.circle
        where = {"plane": c.plane, "centre_mm": c.centre.tolist(), "radius_mm": c.radius, "direction": c.direction}
        turned = {"orientation_rad": c.orientation.tolist(), "tilt": c.tilt}
        return {"name": self.name, **where, **turned, **{key: getattr(self, key) for key in PREDICTED}}

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> PlannedCircle:
        where = (str(data["plane"]), np.array(data["centre_mm"], dtype=float), float(data["radius_mm"]))
        turned = (str(data["direction"]), np.array(data["orientation_rad"], dtype=float), str(data["tilt"]))
        return cls(str(data["name"]), Circle(*where, *turned), *(float(data[key]) for key in PREDICTED))


@dataclasses.dataclass(frozen=True)
class BallbarPlan:
    """Circles to run with a ballbar on a calibrated machine, each with its predicted deviation and band.

    Attributes
    ----------
    machine : str
        The calibrated machine's name (the model the controller runs the circles with).
    statement_max_um : float or None
        The calibration's accuracy statement (as recorded); ``recomputed_max_um`` the same drawn again from
        what the plan is drawn from (they differ where ``notes`` say what could not be drawn again).
    circles : tuple of PlannedCircle
    joint_factor : float
        k: every band is k × its circle's 95th percentiles (module docstring), at ``level_percent``.
    radius_mm, feed_mm_per_min : float
        Of every circle; ``points`` per circle and ``draws`` of the bands.
    bar_noise_um, bar_length_um : float
        The bar's 1σ per reading and of its calibrated length, as the bands hold them (bars are
        length-calibrated: the radius error is checked as well as G).
    """

    machine: str
    statement_max_um: float | None
    recomputed_max_um: float | None
    circles: tuple[PlannedCircle, ...]
    joint_factor: float
    radius_mm: float = DEFAULT_RADIUS
    feed_mm_per_min: float = DEFAULT_FEED
    points: int = PLAN_POINTS
    draws: int = PLAN_DRAWS
    level_percent: float = LEVEL
    bar_noise_um: float = BAR_NOISE * 1e3
    bar_length_um: float = BAR_LENGTH * 1e3
    harmonics: int = HARMONICS
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, object]:
        data = {field.name: getattr(self, field.name) for field in dataclasses.fields(self)}
        return {**data, "notes": list(self.notes), "circles": [c.to_dict() for c in self.circles]}

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> BallbarPlan:
        names = {field.name for field in dataclasses.fields(cls)}
        missing = sorted(names - set(data) - {"notes"})
        if missing:
            raise KeyError(", ".join(missing))
        circles = tuple(PlannedCircle.from_dict(c) for c in data["circles"])
        given = {key: value for key, value in data.items() if key in names}
        return cls(**{**given, "circles": circles, "notes": tuple(data.get("notes") or ())})

    def save(self, folder: str | os.PathLike[str]) -> Path:
        return write_text_atomic(Path(folder) / PLAN_FILE, json_text(self.to_dict()))

    @classmethod
    def load(cls, where: str | os.PathLike[str]) -> BallbarPlan:
        """The plan in a folder (its :data:`PLAN_FILE`) or a plan file; what is missing or malformed is named."""
        path = Path(where)
        path = path / PLAN_FILE if path.is_dir() else path
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise HexcalError(
                f"{path}: no ballbar plan (write one with hexcal validate --plan-ballbar CALIBRATED.toml --out DIR)"
            ) from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise HexcalError(f"{path}: cannot read the ballbar plan ({error})") from None
        try:
            return cls.from_dict(data)
        except (KeyError, TypeError, ValueError) as error:
            raise HexcalError(f"{path}: not a ballbar plan of this hexcal ({type(error).__name__}: {error})") from None
        except HexcalError as error:
            raise HexcalError(f"{path}: {error}") from None


def _name(index: int, circle: Circle) -> str:
    return f"{index}-{circle.plane}-{circle.direction}"


def _select(circles: Sequence[Circle], score: np.ndarray, count: int) -> list[int]:
    """The ``count`` largest scores, the largest of each plane first, at most one per plane and centre."""
    order = [int(k) for k in np.argsort(-score, kind="stable")]
    chosen: list[int] = []
    taken: set[tuple[str, tuple[float, ...]]] = set()

    def take(k: int) -> None:
        key = (circles[k].plane, tuple(np.round(circles[k].centre, 3)))
        if key not in taken and len(chosen) < count:
            taken.add(key)
            chosen.append(k)

    for k in [*(next((k for k in order if circles[k].plane == plane), order[0]) for plane in PLANES), *order]:
        take(k)
    return chosen


def plan_ballbar(
    statement: Statement,
    count: int = DEFAULT_CIRCLES,
    radius: float = DEFAULT_RADIUS,
    feed: float = DEFAULT_FEED,
    seed: int = 0,
    points: int = PLAN_POINTS,
    draws: int = PLAN_DRAWS,
    recompute: bool = True,
) -> BallbarPlan:
    """The plan of ``count`` circles for a calibration's ``statement`` (module docstring); ``recompute``: draw
    the statement again over its working volume too (the plan's ``recomputed_max_um``; else None)."""
    check_radius(radius)
    if int(count) != count or count < 1:
        raise HexcalError(f"circles: expected a whole number ≥ 1, got {count!r}")
    if not (math.isfinite(feed) and feed > 0.0):
        raise HexcalError(f"feed: expected a positive feed in mm/min, got {feed!r}")
    candidates = candidate_circles(statement.model, statement.workspace, radius)
    if not candidates:
        raise HexcalError(
            f"no circle of radius {radius:g} mm fits the working volume within the stroke of {statement.model.name}"
        )
    G, r = predicted_statistics(statement, candidates, SEARCH_POINTS, SEARCH_DRAWS, seed, HARMONICS)
    score = np.percentile(G, LEVEL, axis=0) + np.percentile(np.abs(r), LEVEL, axis=0)
    chosen = [candidates[k] for k in _select(candidates, score, int(count))]
    G, r = predicted_statistics(statement, chosen, points, draws, seed, HARMONICS)
    g95, r95 = np.percentile(G, LEVEL, axis=0), np.percentile(np.abs(r), LEVEL, axis=0)
    exceedance = np.maximum(G / g95, np.abs(r) / r95).max(axis=1)
    factor = max(1.0, float(np.percentile(exceedance, LEVEL)))
    g50, r50 = np.median(G, axis=0), np.median(r, axis=0)
    planned = tuple(
        PlannedCircle(
            _name(k + 1, c),
            c,
            *(float(v) * 1e3 for v in (g50[k], g95[k], r50[k], r95[k])),
            float(factor * g95[k] * 1e3),
            float(factor * r95[k] * 1e3),
        )
        for k, c in enumerate(chosen)
    )
    notes = (*statement.notes, "bars are length-calibrated: the radius error is checked as well as G")
    recomputed = statement.recomputed_um() if recompute else None
    given = (statement.model.name, statement.max_um, recomputed, planned, factor, radius, feed, points, draws)
    return BallbarPlan(*given, harmonics=HARMONICS, notes=notes)


# ---------------------------------------------------------------------- the verdict on a plan's traces
class BallbarStatus(enum.IntEnum):
    """What a plan's traces say of the calibration; :attr:`label` is how files and outputs say it."""

    PASSED = 0
    FAILED = 1
    INCOMPLETE = 2

    @property
    def label(self) -> str:
        return self.name.lower()


#: Each :class:`BallbarStatus` in words.
STATUS_TEXT = {
    BallbarStatus.PASSED: "every circle of the plan is within its band: the traces agree with the statement",
    BallbarStatus.FAILED: "a circle is outside its band: the machine is not as its calibration and statement say",
    BallbarStatus.INCOMPLETE: "the circles measured are within their bands, but the plan's others were not measured",
}


@dataclasses.dataclass(frozen=True)
class CircleResult:
    """One measured circle against its band (µm): ``g_um`` the plan's G (its harmonics up to the plan's order),
    ``iso_g_um`` ISO 230-4's (every harmonic); ``ratio`` the larger of G ÷ band and |radius error| ÷ band
    (None: the bar went over its range, far outside any band)."""

    name: str
    trace: str
    g_um: float | None
    radius_error_um: float | None
    iso_g_um: float | None
    g_band_um: float
    radius_band_um: float
    ratio: float | None

    @property
    def within(self) -> bool:
        return self.ratio is not None and self.ratio <= 1.0

    def describe(self) -> str:
        if self.ratio is None:
            return f"{self.name} ({self.trace}): the bar went over its range: far outside the band"
        words = "within" if self.within else f"OUTSIDE ({self.ratio:.2f}× its band)"
        return (
            f"{self.name} ({self.trace}): G {self.g_um:.2f} µm (band {self.g_band_um:.2f}; ISO's {self.iso_g_um:.2f}), "
            f"radius error {self.radius_error_um:+.2f} µm (band ±{self.radius_band_um:.2f}): {words}"
        )

    def to_dict(self) -> dict[str, object]:
        return {**dataclasses.asdict(self), "within": self.within}


@dataclasses.dataclass(frozen=True)
class BallbarVerdict:
    """The verdict of a plan's traces (:func:`check_traces`): ``worst_ratio`` is the largest circle's ratio
    (inf where a bar went over range), ``missing`` the plan's circles no trace measured."""

    status: BallbarStatus
    message: str
    circles: tuple[CircleResult, ...]
    missing: tuple[str, ...]
    worst_ratio: float | None
    notes: tuple[str, ...] = ()

    @property
    def passed(self) -> bool:
        return self.status == BallbarStatus.PASSED

    def to_dict(self) -> dict[str, object]:
        return {
            "status": self.status.label,
            "message": self.message,
            "worst_ratio": self.worst_ratio,
            "missing": list(self.missing),
            "notes": list(self.notes),
            "circles": [c.to_dict() for c in self.circles],
        }


def match_trace(plan: BallbarPlan, label: str, trace: BallbarTrace) -> PlannedCircle:
    """The plan's circle a trace's header names (plane, centre, radius, direction); an error naming the trace
    if none or several match."""
    found = [
        c
        for c in plan.circles
        if c.circle.plane == trace.plane
        and c.circle.direction == trace.direction
        and abs(c.circle.radius - trace.radius) <= RADIUS_TOLERANCE
        and np.abs(c.circle.centre - trace.centre).max() <= CENTRE_TOLERANCE
    ]
    if len(found) == 1:
        return found[0]
    header = (
        f"plane {trace.plane}, centre {' '.join(f'{v:.3f}' for v in trace.centre)} mm, radius {trace.radius:g} mm, "
        f"{trace.direction}"
    )
    listed = "; ".join(f"{c.name} at {' '.join(f'{v:.3f}' for v in c.circle.centre)}" for c in plan.circles)
    if not found:
        raise HexcalError(f"{label}: no circle of the plan is {header} (the plan's: {listed})")
    raise HexcalError(f"{label}: {header} is every one of the plan's circles {', '.join(c.name for c in found)}")


def check_traces(plan: BallbarPlan, traces: Mapping[str, BallbarTrace]) -> BallbarVerdict:
    """Each trace (by its label, a file's path) against its plan circle's band; the plan's verdict."""
    results, seen, notes = [], {}, []
    for label, trace in traces.items():
        planned = match_trace(plan, label, trace)
        if planned.name in seen:
            raise HexcalError(f"{label}: circle {planned.name} is measured by {seen[planned.name]} already")
        seen[planned.name] = label
        bands = (planned.g_band_um, planned.radius_band_um)
        if trace.model != plan.machine and Path(trace.model).stem != plan.machine:
            notes.append(f"{label}: commanded with {trace.model!r}, the plan is for {plan.machine!r}")
        measured = evaluate_trace(trace)
        if measured is None:
            results.append(CircleResult(planned.name, label, None, None, None, *bands, None))
            continue
        g, radius = (v * 1e3 for v in circle_statistics(trace.angles, trace.deviations, plan.harmonics))
        ratio = max(g / planned.g_band_um, abs(radius) / planned.radius_band_um)
        results.append(CircleResult(planned.name, label, g, radius, measured.circular_deviation_um, *bands, ratio))
    missing = tuple(c.name for c in plan.circles if c.name not in seen)
    outside = [r for r in results if not r.within]
    worst = None if not results else max(math.inf if r.ratio is None else r.ratio for r in results)
    if outside:
        status = BallbarStatus.FAILED
        detail = "; ".join(r.describe() for r in outside)
    elif missing:
        status = BallbarStatus.INCOMPLETE
        detail = f"not measured: {', '.join(missing)}"
    else:
        status = BallbarStatus.PASSED
        detail = f"the largest is {worst:.2f}× its band" if worst is not None else ""
    message = STATUS_TEXT[status] + (f" ({detail})" if detail else "")
    if outside and missing:
        message += f"; not measured: {', '.join(missing)}"
    return BallbarVerdict(status, message, tuple(results), missing, worst, tuple(notes))


# ---------------------------------------------------------------------- the plan's files
def gcode(plan: BallbarPlan, planned: PlannedCircle, model: Geometry) -> str:
    """LinuxCNC G-code of one circle of the plan (:func:`calib.checks.ballbar.circle_gcode`), its prediction and
    band in the comments."""
    c = planned.circle
    comments = [
        f"hexcal ballbar plan: circle {planned.name} of machine {plan.machine}, platform {c.tilt}",
        f"predicted: G [harmonics 2-{plan.harmonics}] median {planned.g_median_um:.2f} um, 95th percentile "
        f"{planned.g95_um:.2f} um",
        f"band: G <= {planned.g_band_um:.2f} um, radius error within +-{planned.radius_band_um:.2f} um",
        "bars are length-calibrated: the radius error is checked as well as G",
    ]
    return circle_gcode(model, c.plane, c.centre, c.radius, c.direction, c.orientation, plan.feed_mm_per_min, comments)


def summary_text(plan: BallbarPlan) -> str:
    """A markdown page of the plan's circles and their bands."""
    statement = "not recorded" if plan.statement_max_um is None else f"{plan.statement_max_um:.1f} µm"
    again = "not drawn" if plan.recomputed_max_um is None else f"{plan.recomputed_max_um:.1f} µm"
    lines = [
        f"# Ballbar plan for {plan.machine}",
        "",
        f"The calibration's statement: {statement} (drawn again for the plan: {again}). "
        f"{len(plan.circles)} circles of R {plan.radius_mm:g} mm at F {plan.feed_mm_per_min:g} mm/min, where the "
        f"statement is least sure. Each band is {plan.joint_factor:.3f} × the circle's 95th percentile, so that a "
        f"calibration as its statement says passes every circle {plan.level_percent:g} % of the time "
        f"({plan.draws} draws, {plan.points} points per circle; the bar's noise {plan.bar_noise_um:g} µm and length "
        f"{plan.bar_length_um:g} µm, 1σ).",
        "",
        "| circle | plane | centre (mm) | direction | platform | G median (µm) | G band (µm) | radius error (µm) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for p in plan.circles:
        c = p.circle
        lines.append(
            f"| {p.name} | {c.plane} | {' '.join(f'{v:.1f}' for v in c.centre)} | {c.direction} | {c.tilt} | "
            f"{p.g_median_um:.2f} | {p.g_band_um:.2f} | ±{p.radius_band_um:.2f} |"
        )
    lines += [
        "",
        "Run each `circle-NAME.ngc` (the machine exported with `--controlled-point probe`), save each trace with the",
        "header its comments give, then `hexcal validate --ballbar TRACE.csv … --plan DIR`.",
        "",
    ]
    lines += [f"- {note}" for note in plan.notes]
    return "\n".join(lines) + "\n"


def plan_files(plan: BallbarPlan) -> list[str]:
    """The files a plan folder holds (:func:`write_plan`)."""
    return [PLAN_FILE, "README.md", *(f"circle-{c.name}.ngc" for c in plan.circles)]


def write_plan(plan: BallbarPlan, model: Geometry, folder: str | os.PathLike[str]) -> list[Path]:
    """The plan folder: ``ballbar-plan.json``, ``README.md`` (its summary), ``circle-NAME.ngc`` per circle; each
    file written atomically (a caller checks first that none is there: :func:`calib.files.check_output`)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = [write_text_atomic(folder / f"circle-{c.name}.ngc", gcode(plan, c, model)) for c in plan.circles]
    written.append(write_text_atomic(folder / "README.md", summary_text(plan)))
    written.append(plan.save(folder))  # last: a folder with its plan file is complete
    return written
