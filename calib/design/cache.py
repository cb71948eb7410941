"""Designs computed once per set of settings and kept in the user's cache (``HEXCAL_CACHE``).

A design takes seconds to minutes; a study or a repeated run asks for the same
one again and again. The cache key is a digest of everything the design
depends on, so a cached design is the design those settings compute. A plate
design is kept as a design folder; a set-up design
(:func:`calib.design.mixed.cached_setup_design`) as the search's result.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
from collections.abc import Callable, Iterator
from pathlib import Path

from calib.design.folder import DESIGN_FILE, load_design, save_design
from calib.design.record import Design
from calib.design.search import design_configurations
from calib.machine.geometry import Geometry
from calib.setup.constraints import ConstraintOperator
from calib.setup.planes import default_planes

logger = logging.getLogger(__name__)

#: Changes whenever a design, or its folder, would come out differently for the same settings.
CACHE_VERSION = "design-v2"


def cache_dir() -> Path:
    """``$HEXCAL_CACHE/designs``, or ``~/.cache/hexcal/designs`` (``XDG_CACHE_HOME`` respected)."""
    root = os.environ.get("HEXCAL_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "hexcal"
    )
    return Path(root) / "designs"


def design_key(model: Geometry, constraint: str, planes: int, per_plane: int, seed: int) -> str:
    """A digest of everything a design depends on."""
    text = json.dumps([model.to_toml(), constraint.upper(), planes, per_plane, seed, CACHE_VERSION])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def cached_design(
    model: Geometry,
    constraint: str,
    planes: int,
    per_plane: int,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> Design:
    """The design for these settings: from the cache, or computed and cached."""
    folder = cache_dir() / design_key(model, constraint, planes, per_plane, seed)
    design = _cached(folder)
    if design is not None:
        return design
    with searching(folder):
        design = _cached(folder)  # another run may have searched it while this one waited
        if design is not None:
            return design
        operator = ConstraintOperator.from_name(constraint)
        design = design_configurations(
            model, operator, default_planes(operator, planes), per_plane, rng=seed, progress=progress
        )
        try:
            save_design(design, folder, plot=False)  # a run folder's copy draws its plot from the history
        except OSError as error:  # a read-only cache is not a reason to fail the run
            logger.warning("could not cache the design in %s: %s", folder, error)
    return design


def _cached(folder: Path) -> Design | None:
    """The design cached in ``folder``, or None (none there, or a broken one, which is searched again)."""
    if (folder / DESIGN_FILE).is_file():
        try:
            return load_design(folder)
        except ValueError as error:
            logger.warning("ignoring a broken cached design %s: %s", folder, error)
    return None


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
