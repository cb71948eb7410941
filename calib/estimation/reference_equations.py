"""The equations over a set-up (conventions §19): its rows, their exact Jacobian and held values, and poses.

A set-up's configurations (:class:`SetupRows`: touch, level and pose per row) hold
h = n · contact at each touch's reference and level (:mod:`calib.setup.references`).
This module computes, for any such set-up, the held quantities
(:func:`reference_values`), their exact Jacobian in every unknown — the machine's
parameters, the leads, the mountings' balls, the squares, the held values
(:func:`reference_jacobian`, :func:`unknown_names`) — candidate configurations that
touch a reference (:func:`touching_poses`, :func:`setup_rows`) and the side each is approached
from (:func:`approach_sides`), and what the error
model makes of the equations: their covariance (:func:`equation_covariance`, each
reference's map :func:`reference_field`), the certificates' map under the contacts
(:func:`certified_map`) and the priors' rows (:func:`prior_rows`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from calib.errors import HexcalError
from calib.estimation.accuracy import LEAD_SCALES, PERIODIC_TERMS, leg_error_columns
from calib.estimation.equations import point_jacobian, pose_parameter_jacobian
from calib.estimation.use import LEAD_PITCH
from calib.machine.geometry import Geometry
from calib.machine.kinematics import inverse_kinematics, within_stroke
from calib.machine.rotation import rotation_matrix
from calib.setup.budget import TABLE_PV_SIGMAS, ErrorBudget, surface_covariance
from calib.setup.references import PROBE, Reference, ReferenceSetup

_Z = np.array([0.0, 0.0, 1.0])


@dataclasses.dataclass(frozen=True)
class SetupRows:
    """Configurations of a set-up: which touch and level each row is, and its pose.

    Attributes
    ----------
    touch : (n,) ndarray of int
        Index into ``setup.touches``.
    level : (n,) ndarray of int
        Index into that touch's levels.
    poses : (n, 6) ndarray, rad and mm
    offsets : (n,) ndarray, mm, optional
        Each contact's offset along its plunger from the ball, r − r_ref (default 0).
    """

    touch: np.ndarray
    level: np.ndarray
    poses: np.ndarray
    offsets: np.ndarray | None = None


def unknown_names(setup: ReferenceSetup, parameters: Sequence[str]) -> tuple[str, ...]:
    """The columns of :func:`reference_jacobian`: parameters, mounting balls, squares, held values."""
    balls = [name for touch in setup.touches for name in setup.mounting(touch.mounting).parameters]
    squares = [f"{square.name}.{what}" for square in setup.squares for what in ("turn", "squareness")]
    held = [f"{t.reference}@{level:g}" for t in setup.touches for level in t.levels]
    return (*parameters, *screw_terms(setup), *dict.fromkeys(balls), *squares, *dict.fromkeys(held))


def screw_terms(setup: ReferenceSetup) -> tuple[str, ...]:
    """The screws' unknowns of a set-up: each leg's lead scale (its lead model), its periodic error (its periodic
    model)."""
    return (*(LEAD_SCALES if setup.lead_model else ()), *(PERIODIC_TERMS if setup.periodic_model else ()))


#: A set-up's drift model's unknowns: each leg's thermal drift rate over the session, mm/h.
DRIFT_RATES = tuple(f"drift{leg}" for leg in range(1, 7))


def unknown_unit(name: str) -> str:
    """The unit of a set-up's unknown (:func:`unknown_names`, :data:`DRIFT_RATES`): ``rad`` for a square's turn and
    squareness, ``1`` for a lead scale, ``mm/h`` for a drift rate, ``mm`` for every other (the machine's
    parameters, mounting balls, held values)."""
    if name.endswith((".turn", ".squareness")):
        return "rad"
    if name in DRIFT_RATES:
        return "mm/h"
    return "1" if name in LEAD_SCALES else "mm"  # a periodic term is an amplitude, mm


def contacts(geometry: Geometry, setup: ReferenceSetup, rows: SetupRows) -> tuple[np.ndarray, np.ndarray]:
    """Contact points in {P} (n, 3) (the balls, moved along the plunger by the offsets) and in {W} (n, 3)."""
    mountings = [setup.mounting(setup.touches[t].mounting) for t in rows.touch]
    balls = np.array([m.ball_in(geometry) for m in mountings])
    if rows.offsets is not None:
        balls = balls + np.asarray(rows.offsets, dtype=float)[:, None] * np.array([m.axis for m in mountings])
    return balls, rows.poses[:, 3:] + np.einsum("nij,nj->ni", rotation_matrix(rows.poses[:, :3]), balls)


def reference_jacobian(
    geometry: Geometry,
    setup: ReferenceSetup,
    rows: SetupRows,
    parameters: Sequence[str] | None = None,
    motor: np.ndarray | None = None,
    pitch: float = LEAD_PITCH,
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Exact ∂h/∂(unknowns) (n, u) of the held quantities, the encoder readings held, and the columns' names.

    At the set-up's references as given (:func:`calib.setup.references.with_unknowns` puts a fit's square
    turn and squareness into their normals); ``parameters`` are the machine's (any of the 39). The screws'
    terms (:func:`screw_terms`) are taken at the motors' positions ``motor`` (n, 6) mm from encoder zero (default
    the legs' extensions at the rows' poses), the periodic ones at the screws' lead ``pitch`` (mm).
    """
    parameters = geometry.parameter_names if parameters is None else tuple(parameters)
    names = unknown_names(setup, parameters)
    column = {name: j for j, name in enumerate(names)}
    normals = np.array([setup.reference(setup.touches[t].reference).normal for t in rows.touch])
    balls, world = contacts(geometry, setup, rows)
    ball_jacobian = point_jacobian(rows.poses, pose_parameter_jacobian(geometry, rows.poses, parameters), balls)
    R = rotation_matrix(rows.poses[:, :3])
    out = np.zeros((len(rows.poses), len(names)))
    out[:, : len(parameters)] = np.einsum("ni,nip->np", normals, ball_jacobian)
    for k, t in enumerate(rows.touch):
        touch = setup.touches[t]
        mounting, reference = setup.mounting(touch.mounting), setup.reference(touch.reference)
        across = normals[k] @ R[k]  # ∂h/∂b for a ball fixed in {P}
        if mounting.name == PROBE:
            for j, name in enumerate(parameters):
                if name.startswith("PE"):
                    out[k, j] += across["xyz".index(name[2])]
        else:
            for axis, name in enumerate(mounting.parameters):
                out[k, column[name]] = across[axis]
        if reference.square is not None:
            out[k, column[f"{reference.square}.turn"]] = np.cross(_Z, normals[k]) @ world[k]
            if reference.second_face:
                first = next(r for r in setup.references if r.square == reference.square and not r.second_face)
                out[k, column[f"{reference.square}.squareness"]] = first.normal @ world[k]
        out[k, column[f"{touch.reference}@{touch.levels[rows.level[k]]:g}"]] = -1.0
    screws = screw_terms(setup)
    if screws:  # a leg's length error moves h as its offset does, times the term's (s·m; a sine of m)
        offsets = pose_parameter_jacobian(geometry, rows.poses, [f"q_off{leg}" for leg in range(1, 7)])
        legs = np.einsum("ni,nip->np", normals, point_jacobian(rows.poses, offsets, balls))
        motor = inverse_kinematics(geometry, rows.poses) if motor is None else np.asarray(motor, dtype=float)
        legs_of = [int(name[-1]) - 1 for name in screws]
        out[:, [column[name] for name in screws]] = legs[:, legs_of] * leg_error_columns(motor, screws, pitch)
    return out, names


def reference_values(geometry: Geometry, setup: ReferenceSetup, rows: SetupRows) -> np.ndarray:
    """The held quantities h (n,) mm at the rows' poses: n · contact, at the nominal references."""
    normals = np.array([setup.reference(setup.touches[t].reference).normal for t in rows.touch])
    return np.einsum("ni,ni->n", normals, contacts(geometry, setup, rows)[1])


# ---------------------------------------------------------------------- configurations
def touching_poses(
    geometry: Geometry,
    setup: ReferenceSetup,
    touch_index: int,
    level_index: int,
    count: int,
    rng: np.random.Generator | int | None = None,
    tilt: float = 0.1,
    margin: float = 1.0,
) -> np.ndarray:
    """``count`` poses (count, 6) in the stroke whose mounting touches the reference at the level, within its side.

    Poses are drawn around home (turns within ±``tilt`` about every axis, the
    contact over the reference's ±side/2), then moved along the normal onto it.
    """
    rng = np.random.default_rng(rng)
    touch = setup.touches[touch_index]
    reference, mounting = setup.reference(touch.reference), setup.mounting(touch.mounting)
    ball = mounting.ball_in(geometry)
    home = np.asarray(geometry.home_pose, dtype=float)
    home_contact = home[3:] + rotation_matrix(home[:3]) @ ball
    target = reference.normal @ home_contact + touch.levels[level_index]
    found: list[np.ndarray] = []
    for _ in range(200):
        poses = np.tile(home, (4 * count, 1))
        poses[:, :3] += rng.uniform(-tilt, tilt, (4 * count, 3))
        contacts = home_contact + rng.uniform(-0.5, 0.5, (4 * count, 2)) * reference.side @ reference.plane_axes()
        poses[:, 3:] = contacts - np.einsum("nij,j->ni", rotation_matrix(poses[:, :3]), ball)
        # onto the reference: move along its normal until n·contact is the level's
        poses[:, 3:] += (target - contacts @ reference.normal)[:, None] * reference.normal
        found += list(poses[within_stroke(geometry, inverse_kinematics(geometry, poses), margin)])
        if len(found) >= count:
            return np.array(found[:count])
    raise HexcalError(
        f"set-up {setup.name!r}: {touch.mounting} cannot touch {touch.reference} at level "
        f"{touch.levels[level_index]:g} mm within the stroke: move the reference or the mounting"
    )


def setup_rows(geometry: Geometry, setup: ReferenceSetup, rng: np.random.Generator | int | None = 0) -> SetupRows:
    """Every touch's configurations, drawn (:func:`touching_poses`); a design would choose among candidates."""
    rng = np.random.default_rng(rng)
    touch, level, poses = [], [], []
    for t, block in enumerate(setup.touches):
        for lv in range(len(block.levels)):
            drawn = touching_poses(geometry, setup, t, lv, block.per_level, rng)
            touch += [t] * len(drawn)
            level += [lv] * len(drawn)
            poses.append(drawn)
    return SetupRows(np.array(touch), np.array(level), np.vstack(poses))


def approach_sides(rows: SetupRows, both_ways: bool = True) -> np.ndarray:
    """The side (n,) each row is approached from: +1 from below (every leg ends extending), −1 from above.

    Approached both ways (a set-up's procedure with the paper's approach, conventions §19), the
    rows alternate within each (touch, level) group by their place among its rows: even from
    below, odd from above; one way, every row from below.
    """
    sides = np.ones(len(rows.touch), dtype=int)
    if both_ways:
        places: dict[tuple[int, int], int] = {}
        for k, group in enumerate(zip(np.asarray(rows.touch).tolist(), np.asarray(rows.level).tolist(), strict=True)):
            place = places.get(group, 0)
            places[group] = place + 1
            sides[k] = -1 if place % 2 else 1
    return sides


# ---------------------------------------------------------------------- the error model over the rows
def equation_covariance(
    setup: ReferenceSetup, rows: SetupRows, world: np.ndarray, legs: np.ndarray, budget: ErrorBudget
) -> np.ndarray:
    """The equations' covariance (n, n), mm²: independent parts, and each reference's map over its plane."""
    covariance = np.diag(budget.independent_sigmas(legs[:, None, :]).reshape(-1) ** 2)
    for reference in setup.references:  # a reference's map is the same under all its touches and levels
        touches = [t for t, touch in enumerate(setup.touches) if touch.reference == reference.name]
        mine = np.flatnonzero(np.isin(rows.touch, touches))
        covariance[np.ix_(mine, mine)] += reference_field(reference, world[mine] @ reference.plane_axes().T)
    return covariance


def reference_field(reference: Reference, points: np.ndarray) -> np.ndarray:
    """Covariance (n, n) mm² of what a reference's surface leaves in the readings at plane points (n, 2).

    Its map (flatness, side); with a certificate, what the survey leaves: σ = its
    uncertainty, correlated over a few grid spacings (the interpolation between nodes).
    """
    if reference.certificate is None:
        return surface_covariance(points, reference.flatness, reference.side)
    certificate = reference.certificate
    return surface_covariance(points, certificate.uncertainty * TABLE_PV_SIGMAS, certificate.spacing / 0.12)


def certified_map(setup: ReferenceSetup, rows: SetupRows, world: np.ndarray) -> np.ndarray:
    """The certificates' map (n,) mm under each row's contact (0 where its reference has none)."""
    values = np.zeros(len(world))
    for t, touch in enumerate(setup.touches):
        reference = setup.reference(touch.reference)
        if reference.certificate is not None:
            mine = rows.touch == t
            values[mine] = reference.certificate.at(world[mine] @ reference.plane_axes().T)
    return values


def prior_rows(setup: ReferenceSetup, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Whitened prior equations A·θ = b (rows, u) and (rows,): squares' squareness, length standards."""
    matrix = np.zeros((len(setup.squares) + len(setup.standards), len(names)))
    targets = np.zeros(len(matrix))
    for k, square in enumerate(setup.squares):
        matrix[k, names.index(f"{square.name}.squareness")] = 2.0 / square.squareness_rad  # certified value as 2σ
    for k, standard in enumerate(setup.standards, start=len(setup.squares)):
        lower, upper = (names.index(name) for name in standard.held_names())
        matrix[k, upper], matrix[k, lower] = 1.0 / standard.uncertainty, -1.0 / standard.uncertainty
        targets[k] = standard.separation / standard.uncertainty
    return matrix, targets
