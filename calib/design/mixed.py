"""One design over a set-up of several references: greedy QR, then condition-number augmentation, across all.

conventions §19. The plate design of :mod:`calib.design.search` chooses each
configuration by an optimiser over a plane's free vector; a set-up mixes
references of any orientation touched by different mountings, each with its
own unknowns (its held values, its mounting's ball, its square's turn and
squareness), so its design chooses among drawn candidates instead, by the same
two phases (:class:`calib.design.selection.Pool`):

1. **Candidates**: for every touch and level, ``candidates`` × its planned count
   of poses that touch the reference within the stroke
   (:func:`calib.estimation.reference_equations.touching_poses`).
2. **Greedy QR** (the paper's eqs. 8–10 over rows): the rows of the whitened,
   column-scaled Jacobian of every unknown are taken one at a time, each the
   candidate whose row is most independent of those so far (the largest new
   diagonal entry of R relative to the row's norm), from the touches and levels
   not yet full, until no candidate adds rank. The squares' squareness priors
   and the length standards are rows from the start; each touch's held values
   are unknowns of their own, not eliminated.
3. **Augmentation** (eq. 11): until every touch and level holds its planned
   count, the candidate that minimises the condition number of the stacked
   rows over the determined directions (exactly, among the few with the largest
   leverage on the weakest directions).

Rows are whitened by each equation's independent σ (the reference maps'
correlation is left to the assessment, :func:`calib.estimation.setup_fit.assess_setup`), the
backlash term out: a set-up approached both ways (its procedure's paper approach) has each leg's
lost motion estimated. Those lost motions are unknowns the poses do not choose — the approach's
alternation from below and from above determines them — so the search leaves them out and the
assessment counts them, as the plate's design does (``design.toml``'s ``unknowns``, ``rank``,
``unknown_names`` and ``lost_motions``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from calib import _toml
from calib.design.folder import CONFIGURATIONS_FILE, DESIGN_FILE, MACHINE_FILE, csv_text, read_design_toml, read_table
from calib.design.record import DesignError
from calib.design.selection import Pool
from calib.errors import HexcalError
from calib.estimation.accuracy import PERIODIC_TERMS
from calib.estimation.observability import numerical_rank, structural_gauge_of
from calib.estimation.reference_equations import (
    SetupRows,
    prior_rows,
    reference_jacobian,
    touching_poses,
    unknown_names,
)
from calib.estimation.setup_fit import SetupAssessment, modelled
from calib.files import json_text, make_folder_atomic, write_text_atomic
from calib.machine.geometry import Geometry
from calib.machine.kinematics import inverse_kinematics
from calib.machine.rotation import TWIST_COORDINATES
from calib.setup.budget import ErrorBudget
from calib.setup.references import PROBE, SETUPS, ReferenceSetup, embedded_setup_text

#: Candidates drawn per planned configuration of each touch and level.
CANDIDATES_PER_ROW = 4
#: Candidates whose condition number is computed exactly at each augmentation step.
SHORTLIST = 8
#: A candidate adds rank when its new diagonal entry is above this fraction of its row's norm.
RANK_FRACTION = 1e-6
#: A progress line every this many configurations.
PROGRESS_EVERY = 20


@dataclasses.dataclass(frozen=True)
class SetupDesignStep:
    """One chosen configuration: its phase (``greedy`` or ``augment``), touch, level and score."""

    phase: str
    touch: int
    level: int
    score: float


@dataclasses.dataclass(frozen=True)
class SetupDesign:
    """The configurations of a set-up, chosen across all its references (greedy QR, then augmentation).

    Attributes
    ----------
    setup : ReferenceSetup
    rows : SetupRows
        The chosen configurations, grouped by touch and level (the operator's order).
    history : tuple of SetupDesignStep
        In the order they were chosen.
    rank : int
        Of the chosen rows over every unknown (``unknowns`` when the set-up determines them all).
    unknowns : int
        The set-up's unknowns the poses determine (its assessment adds each leg's lost motion where the
        rows are approached both ways: :func:`calib.estimation.setup_fit.assess_setup`).
    condition_number : float
        Of the whitened, column-scaled rows over the determined directions.
    wall : float, s
    """

    setup: ReferenceSetup
    rows: SetupRows
    history: tuple[SetupDesignStep, ...]
    rank: int
    unknowns: int
    condition_number: float
    wall: float


def _plate_design(geometry: Geometry, setup: ReferenceSetup, t: int) -> dict[int, np.ndarray]:
    """The C1 design's configurations per level, for a probe touching a level plate at C1's heights (else none).

    The plate's optimiser (:mod:`calib.design.search`) spans the plane's whole
    reachable set; its configurations join the candidates, so a set-up's design
    is never worse on the plate than the plate's own.
    """
    from calib.design.cache import cached_design  # the plate design search, loaded where a plate is planned

    block = setup.touches[t]
    if block.mounting != PROBE or not np.allclose(setup.reference(block.reference).normal, (0.0, 0.0, 1.0)):
        return {}
    design = cached_design(geometry, "C1", len(block.levels), block.per_level)
    if not np.allclose([plane.table_height for plane in design.planes], block.levels):
        return {}
    return {lv: design.poses[design.plane_of == lv] for lv in range(len(block.levels))}


def _candidates(
    geometry: Geometry, setup: ReferenceSetup, per_row: int, rng: np.random.Generator
) -> tuple[SetupRows, np.ndarray, dict[tuple[int, int], int]]:
    """Every touch's and level's candidates, in the operator's order; each one's group (its index in the quotas
    by (touch, level)); the quotas."""
    group_of, poses, quota = [], [], {}
    for t, block in enumerate(setup.touches):
        planned = _plate_design(geometry, setup, t)
        for lv in range(len(block.levels)):
            drawn = touching_poses(geometry, setup, t, lv, per_row * block.per_level, rng)
            if lv in planned:
                drawn = np.vstack([planned[lv], drawn])
            group_of += [len(quota)] * len(drawn)
            poses.append(drawn)
            quota[(t, lv)] = block.per_level
    touch, level = np.array(list(quota), dtype=int).reshape(-1, 2)[group_of].T.copy()
    return SetupRows(touch, level, np.vstack(poses)), np.array(group_of, dtype=int), quota


def _free(geometry: Geometry) -> tuple[str, ...]:
    """The design model's parameters a set-up design is chosen for: all but the structural gauge."""
    gauge = structural_gauge_of(geometry)
    return tuple(name for name in geometry.parameter_names if name not in gauge)


def _whitened_rows(
    geometry: Geometry, setup: ReferenceSetup, rows: SetupRows, budget: ErrorBudget
) -> tuple[np.ndarray, np.ndarray]:
    """Each candidate's row of the Jacobian over every unknown, whitened and column-scaled; the prior rows."""
    jacobian, names = reference_jacobian(geometry, setup, rows, _free(geometry))
    legs = jacobian[:, [names.index(f"q_off{i}") for i in range(1, 7)]]
    sigma = budget.independent_sigmas(legs[:, None, :]).reshape(-1)  # the maps' correlation: the assessment's
    whitened = jacobian / sigma[:, None]
    prior = prior_rows(setup, names)[0]
    scale = np.linalg.norm(np.vstack([whitened, prior]), axis=0)
    scale[scale == 0.0] = 1.0
    return whitened / scale, prior / scale


def design_setup(
    geometry: Geometry,
    setup: ReferenceSetup,
    rng: np.random.Generator | int | None = 0,
    *,
    candidates: int = CANDIDATES_PER_ROW,
    budget: ErrorBudget | None = None,
    progress: Callable[[str], None] | None = None,
) -> SetupDesign:
    """Choose every touch's configurations of ``setup`` at once (greedy QR, then condition-number augmentation).

    Parameters
    ----------
    geometry : Geometry
        The design model.
    setup : ReferenceSetup
        Its touches' ``per_level`` are the counts chosen.
    rng : numpy.random.Generator, int or None
        Draws the candidates.
    candidates : int
        Candidates per planned configuration (a whole number ≥ 1).
    budget : ErrorBudget, optional
        The rows' independent σ (default: the default sensing's, backlash estimated).
    """
    started = time.perf_counter()
    say = progress or (lambda line: None)
    if isinstance(candidates, bool) or not isinstance(candidates, int | np.integer) or candidates < 1:
        raise HexcalError(f"candidates: expected a whole number ≥ 1 per configuration, got {candidates!r}")
    setup.check_on(geometry)  # a ball the platform cannot carry is refused before any candidate is drawn
    rng = np.random.default_rng(rng)
    budget = modelled(setup, budget or ErrorBudget(lost_motion=0.0))  # the equations' budget, as identify's
    drawn, group_of, quota = _candidates(geometry, setup, int(candidates), rng)
    say(f"set-up {setup.name}: {len(drawn.poses)} candidate configurations over {len(setup.touches)} touch(es)")
    full, full_prior = _whitened_rows(geometry, setup, drawn, budget)
    # chosen for the geometry and the set-up's unknowns: the screws' periodic terms swing with every mm of a leg, and
    # QR would spend the rows on them; any spread of configurations over the screws' turns determines them (the
    # rank below is over every unknown)
    searched = [k for k, name in enumerate(unknown_names(setup, _free(geometry))) if name not in PERIODIC_TERMS]
    rows, prior = full[:, searched], full_prior[:, searched]
    groups = list(quota)
    selection = Pool(
        rows[:, None, :],
        group_of,
        list(quota.values()),
        step=lambda phase, group, score: SetupDesignStep(phase, *groups[group], score),
        label=lambda group: "touch {}, level {}".format(*groups[group]),
        shortlist=SHORTLIST,
        priors=prior,
        tolerance=RANK_FRACTION,
        relative=True,  # a candidate is new by its direction, whatever the size of its row
        every=PROGRESS_EVERY,
        say=say,
    )
    rank = selection.greedy()
    say(f"greedy phase: rank {rank} of {rows.shape[1]} unknowns with {len(selection.rows)} configurations")
    columns = np.arange(rows.shape[1])
    selection.augment(columns, rank)
    order = sorted(selection.items, key=lambda i: group_of[i])
    designed = SetupRows(drawn.touch[order], drawn.level[order], drawn.poses[order])
    rank, singular = numerical_rank(np.vstack([full[order], full_prior]))
    condition = float(singular[0] / singular[rank - 1]) if rank else float("inf")
    wall = time.perf_counter() - started
    say(f"set-up design: {len(order)} configurations, rank {rank}, condition number {condition:.4g} ({wall:.1f} s)")
    return SetupDesign(setup, designed, tuple(selection.history), rank, full.shape[1], condition, wall)


def design_rows(
    geometry: Geometry,
    setup: ReferenceSetup,
    rng: np.random.Generator | int | None = 0,
    budget: ErrorBudget | None = None,
) -> SetupRows:
    """The configurations of a set-up: one design over all its references (:func:`design_setup`: greedy QR,
    then condition-number augmentation, among candidates that include the plate's C1 design), under ``budget``."""
    return design_setup(geometry, setup, rng, budget=budget).rows


# ---------------------------------------------------------------------- the folder
#: configurations.csv of a set-up design.
SETUP_CONFIGURATION_COLUMNS = (
    "touch",
    "reference",
    "mounting",
    "level_mm",
    *TWIST_COORDINATES,
    *(f"dq{leg}" for leg in range(1, 7)),
)


#: The same for a set-up design's search.
SETUP_CACHE_VERSION = "setup-design-v5"
#: A cached set-up design's file in its cache folder.
SETUP_DESIGN_FILE = "setup-design.json"
#: What makes a cached set-up design broken (it is searched again).
BROKEN = (ValueError, KeyError, TypeError)


def setup_design_key(model: Geometry, source: str, seed: int) -> str:
    """A digest of everything a set-up design depends on: the design model, the set-up as given, the seed.

    ``source`` is an embedded set-up's name, or a set-up file: either enters by its file's text (an embedded
    set-up changed by an update of hexcal is another design).
    """
    setup_text = embedded_setup_text(source) if source in SETUPS else Path(source).read_text(encoding="utf-8")
    text = json.dumps([model.to_toml(), setup_text, int(seed), SETUP_CACHE_VERSION])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def cached_setup_design(
    model: Geometry, setup: ReferenceSetup, source: str, seed: int = 0, progress: Callable[[str], None] | None = None
) -> SetupDesign:
    """The design over ``setup`` (given as ``source``) on ``model``: from the cache, or searched and cached.

    The same as :func:`calib.design.mixed.design_setup` with ``rng=seed`` (its default budget), to the bit:
    the poses are kept as JSON numbers, which read back as the same floats.
    """
    from calib.design.cache import cache_dir, cached_search, read_cached  # the plate's cache (its search: on use)

    def read(folder: Path) -> SetupDesign | None:
        return read_cached(folder, SETUP_DESIGN_FILE, lambda path: _cached_setup(path, setup), "set-up design", BROKEN)

    def write(design: SetupDesign, folder: Path) -> None:
        rows, history = design.rows, [dataclasses.astuple(step) for step in design.history]
        data = {"touch": rows.touch.tolist(), "level": rows.level.tolist(), "poses": rows.poses.tolist()}
        data |= {"history": history, "rank": design.rank, "unknowns": design.unknowns}
        data |= {"condition_number": design.condition_number, "wall_s": design.wall}
        write_text_atomic(folder / SETUP_DESIGN_FILE, json_text(data))

    folder = cache_dir() / f"setup-{setup_design_key(model, source, seed)}"
    return cached_search(
        folder, read, lambda: design_setup(model, setup, rng=seed, progress=progress), write, "set-up design"
    )


def _cached_setup(folder: Path, setup: ReferenceSetup) -> SetupDesign:
    """The set-up design cached in ``folder`` (:func:`cached_setup_design`)."""
    data = json.loads((folder / SETUP_DESIGN_FILE).read_text(encoding="utf-8"))
    touch, level = np.array(data["touch"], dtype=int), np.array(data["level"], dtype=int)
    history = tuple(SetupDesignStep(str(p), int(t), int(lv), float(v)) for p, t, lv, v in data["history"])
    numbers = int(data["rank"]), int(data["unknowns"]), float(data["condition_number"]), float(data["wall_s"])
    return SetupDesign(setup, SetupRows(touch, level, np.array(data["poses"], dtype=float)), history, *numbers)


def setup_design_toml(
    design: SetupDesign, geometry: Geometry, source: str, seed: int | None, assessment: SetupAssessment
) -> str:
    """The text of a set-up design's ``design.toml``."""
    setup = design.setup
    counts = np.bincount(design.rows.touch, minlength=len(setup.touches))
    data = {
        "format": 1,
        "kind": "setup",
        "machine": MACHINE_FILE,
        "machine_name": geometry.name,
        "setup": source,
        "setup_name": setup.name,
        "configurations": len(design.rows.poses),
        **({"seed": seed} if seed is not None else {}),
        "touches": [
            {
                "index": t,
                "reference": touch.reference,
                "mounting": touch.mounting,
                "levels": list(touch.levels),
                "configurations": int(counts[t]),
            }
            for t, touch in enumerate(setup.touches)
        ],
        "result": {
            "rank": assessment.rank,
            "unknowns": assessment.unknowns,
            "equations": assessment.equations,
            "greedy_configurations": sum(1 for step in design.history if step.phase == "greedy"),
            "condition_number": design.condition_number,
            "unknown_names": list(assessment.names),
            "lost_motions": assessment.lost_motions,
        },
    }
    if (accuracy := assessment.accuracy) is not None:
        data["result"] |= {"predicted_max_um": accuracy.max_um, "predicted_median_um": accuracy.median_um}
    header = (
        f"# hexcal set-up design: {setup.name} ({setup.description}), {len(design.rows.poses)} configurations.\n"
        "# Configurations (poses touching each reference, encoder targets): configurations.csv, grouped by\n"
        "# touch and level, the operator's order. Units mm and rad.\n"
    )
    return _toml.dumps(data, header=header)


def save_setup_design(
    design: SetupDesign,
    geometry: Geometry,
    folder: str | os.PathLike[str],
    *,
    source: str,
    seed: int | None,
    assessment: SetupAssessment,
) -> Path:
    """Write a set-up design folder (``design.toml``, ``machine.toml``, ``configurations.csv``), whole or not at all.

    ``source``: the set-up as given (an embedded name, or a file, recorded by its absolute path so that the
    folder can be measured from anywhere: :func:`load_setup_design`)."""
    if source not in SETUPS and Path(source).is_file():
        source = str(Path(source).resolve())
    rows = [SETUP_CONFIGURATION_COLUMNS]
    dq = inverse_kinematics(geometry, design.rows.poses)
    for t, level, pose, legs in zip(design.rows.touch, design.rows.level, design.rows.poses, dq, strict=True):
        touch = design.setup.touches[t]
        numbers = (repr(float(v)) for v in (*pose, *legs))
        rows.append([int(t), touch.reference, touch.mounting, touch.levels[int(level)], *numbers])

    def fill(staging: Path) -> None:
        geometry.save(staging / MACHINE_FILE)
        write_text_atomic(staging / DESIGN_FILE, setup_design_toml(design, geometry, source, seed, assessment))
        write_text_atomic(staging / CONFIGURATIONS_FILE, csv_text(rows))

    return make_folder_atomic(folder, fill)


@dataclasses.dataclass(frozen=True)
class SavedSetupDesign:
    """A set-up design folder as read back: what a measuring session needs.

    Attributes
    ----------
    folder : Path
    setup : ReferenceSetup
        Loaded from the name or file the design recorded.
    machine : Geometry
        The design model (the folder's ``machine.toml``).
    rows : SetupRows
        The configurations in the operator's order.
    source : str
        The set-up as the design was given it (an embedded name or a file).
    condition_number : float or None
        Of the design (its ``design.toml``), where it says.
    """

    folder: Path
    setup: ReferenceSetup
    machine: Geometry
    rows: SetupRows
    source: str
    condition_number: float | None = None


def is_setup_design(folder: str | os.PathLike[str]) -> bool:
    """Whether ``folder`` holds a set-up design (``hexcal design --setup``) rather than a plate design."""
    try:
        return read_design_toml(Path(folder))[1].get("kind") == "setup"
    except (OSError, DesignError):
        return False


def load_setup_design(folder: str | os.PathLike[str]) -> SavedSetupDesign:
    """Read a set-up design folder written by :func:`save_setup_design`.

    Raises
    ------
    DesignError
        If a file is missing or malformed, the set-up it names cannot be loaded, or the
        configurations do not match that set-up's touches and levels.
    """
    folder = Path(folder)
    path, data = read_design_toml(folder)
    if data.get("kind") != "setup":
        raise DesignError(f"{folder}: a plate design (hexcal design), not a set-up design (hexcal design --setup)")
    try:
        source = str(data["setup"])
        machine = Geometry.load(folder / data["machine"])
    except KeyError as error:
        raise DesignError(f"{path}: missing entry {error}") from None
    except HexcalError as error:
        raise DesignError(f"{path}: {error}") from None
    try:
        setup = ReferenceSetup.load(source)
    except HexcalError as error:
        raise DesignError(f"{path}: the set-up it was designed for cannot be loaded: {error}") from None
    if setup.name != data.get("setup_name", setup.name):
        raise DesignError(f"{path}: designed for set-up {data['setup_name']!r}, but {source} is {setup.name!r}")
    try:
        setup.check_on(machine)
    except HexcalError as error:
        raise DesignError(f"{path}: {error}") from None
    configurations = folder / CONFIGURATIONS_FILE
    entries = []
    for number, row in enumerate(read_table(configurations, SETUP_CONFIGURATION_COLUMNS), start=2):
        try:
            t = int(row[0])
            planned = setup.touches[t]
            if (row[1], row[2]) != (planned.reference, planned.mounting):
                raise ValueError(f"touch {t} is {planned.reference} by {planned.mounting} in the set-up")
            at = float(row[3])
            if at not in planned.levels:
                raise ValueError(f"level {at:g} mm is not one of touch {t}'s levels {list(planned.levels)}")
            pose = [float(v) for v in row[4:10]]
        except IndexError:
            raise DesignError(f"{configurations}, line {number}: not a touch of set-up {setup.name!r}") from None
        except ValueError as error:
            raise DesignError(f"{configurations}, line {number}: {error}") from None
        if not np.all(np.isfinite(pose)):
            raise DesignError(f"{configurations}, line {number}: expected finite numbers for the pose")
        entries.append((t, planned.levels.index(at), pose))
    if not entries:
        raise DesignError(f"{configurations}: no configurations")
    touch, level, poses = zip(*entries, strict=True)
    rows = SetupRows(np.array(touch), np.array(level), np.array(poses, dtype=float))
    condition = (data.get("result") or {}).get("condition_number")
    return SavedSetupDesign(folder, setup, machine, rows, source, None if condition is None else float(condition))
