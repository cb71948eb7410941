"""Designs computed once per set of settings and kept in the user's cache (``HEXCAL_CACHE``).

A design takes seconds to minutes; a study or a repeated run asks for the same
one again and again. The cache key is a digest of everything the design
depends on, so a cached design is the design those settings compute. A plate
design is kept as a design folder; a set-up design
(:func:`calib.design.mixed.cached_setup_design`) as the search's result.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TypeVar

from calib.design.folder import DESIGN_FILE, load_design, save_design
from calib.design.record import Design
from calib.design.search import design_configurations
from calib.machine.geometry import Geometry
from calib.setup.constraints import ConstraintOperator
from calib.setup.planes import CalibrationSetup, ConstraintPlane, default_planes

logger = logging.getLogger(__name__)

#: Changes whenever a design, or its folder, would come out differently for the same settings.
CACHE_VERSION = "design-v3"

T = TypeVar("T")


def cache_dir() -> Path:
    """``$HEXCAL_CACHE/designs``, or ``~/.cache/hexcal/designs`` (``XDG_CACHE_HOME`` respected)."""
    root = os.environ.get("HEXCAL_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "hexcal"
    )
    return Path(root) / "designs"


def design_key(
    model: Geometry,
    constraint: str,
    planes: int,
    per_plane: int,
    seed: int,
    options: dict[str, object] | None = None,
) -> str:
    """A digest of everything a design depends on: ``options``, the search's inputs beyond the constraint's default
    planes (``planes``, their count, and the default set-up, free vector and gauge), as :func:`search_options` gives
    them (None: the defaults, the key the cache has always had for them)."""
    fields = [model.to_toml(), constraint.upper(), planes, per_plane, seed, CACHE_VERSION]
    text = json.dumps(fields + ([options] if options else []))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def search_options(
    operator: ConstraintOperator,
    planes: Sequence[ConstraintPlane],
    setup: CalibrationSetup | None = None,
    free: Sequence[str] | None = None,
    fixed: Sequence[str] | None = None,
) -> dict[str, object]:
    """What a search takes beyond the defaults, as the key holds it (empty: the defaults)."""
    options: dict[str, object] = {}
    if list(planes) != default_planes(operator, len(planes)):
        options["planes"] = [plane.to_dict() for plane in planes]
    if setup is not None and setup != CalibrationSetup():
        options["setup"] = setup.to_dict()
    if free is not None:
        options["free"] = list(free)
    if fixed is not None:
        options["fixed"] = list(fixed)
    return options


def cached_design(
    model: Geometry,
    constraint: str,
    planes: int | Sequence[ConstraintPlane],
    per_plane: int,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
    *,
    setup: CalibrationSetup | None = None,
    free: Sequence[str] | None = None,
    fixed: Sequence[str] | None = None,
) -> Design:
    """The design for these settings: from the cache, or computed and cached.

    ``planes``: their count (the constraint's default planes) or the planes; ``setup``, ``free`` and ``fixed`` as
    :func:`calib.design.design_configurations` takes them (None: the defaults).
    """
    operator = ConstraintOperator.from_name(constraint)
    planes = default_planes(operator, planes) if isinstance(planes, int) else list(planes)
    search = functools.partial(
        design_configurations,
        model,
        operator,
        planes,
        per_plane,
        free=free,
        setup=setup,
        fixed=fixed,
        rng=seed,
        progress=progress,
    )
    options = search_options(operator, planes, setup, free, fixed)
    folder = cache_dir() / design_key(model, constraint, len(planes), per_plane, seed, options)
    # drawn once, here: a run folder's copy of the design takes the plot from the cache (Design.folder)
    found = cached_search(folder, _cached, search, save_design, "design")
    if found.folder is None and (folder / DESIGN_FILE).is_file():  # searched here and cached: its copies take the plot
        found = dataclasses.replace(found, folder=folder.resolve())
    return found


def _cached(folder: Path) -> Design | None:
    """The design cached in ``folder``, or None (none there, or a broken one, which is searched again)."""
    return read_cached(folder, DESIGN_FILE, load_design, "design")


def read_cached(
    folder: Path, file: str, load: Callable[[Path], T], what: str, broken: tuple[type[Exception], ...] = (ValueError,)
) -> T | None:
    """``load(folder)`` where ``folder`` holds ``file``; None where it does not, or is ``broken`` (searched again)."""
    if (folder / file).is_file():
        try:
            return load(folder)
        except broken as error:
            logger.warning("ignoring a broken cached %s %s: %s", what, folder, error)
    return None


def cached_search(
    folder: Path, read: Callable[[Path], T | None], search: Callable[[], T], write: Callable[[T, Path], None], what: str
) -> T:
    """What ``read`` finds in ``folder``, or else what ``search`` finds, which ``write`` caches there.

    Searched under :func:`searching`, and read again once its lock is held: another run may have searched
    it while this one waited. A cache that cannot be written is not a reason to fail the run.
    """
    found = read(folder)
    if found is not None:
        return found
    with searching(folder):
        found = read(folder)
        if found is None:
            found = search()
            try:
                write(found, folder)
            except OSError as error:
                logger.warning("could not cache the %s in %s: %s", what, folder, error)
    return found


@contextlib.contextmanager
def searching(folder: Path) -> Iterator[None]:
    """Held while the design for ``folder`` is searched, so that runs asking for it at once search it once.

    An advisory lock on ``{folder}.lock``; where there is none (no ``fcntl``, a read-only cache), each run
    searches for itself, as before.
    """
    try:
        import fcntl

        folder.parent.mkdir(parents=True, exist_ok=True)
        handle = open(folder.with_name(folder.name + ".lock"), "a")
    except (ImportError, OSError):
        yield
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
