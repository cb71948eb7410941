"""Replay a run's recording: the rerun viewer where there is a display, a summary where there is none."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from calib.errors import HexcalError

from ..recording import CONFIGURATION_TIMELINE, TIMELINE


def _batches(path: Path):
    """Each chunk of the recording ``path``: its entity path and its record batch."""
    from rerun.chunk import RrdReader

    for chunk in RrdReader(path).stream().to_chunks():
        yield chunk.entity_path, chunk.to_record_batch()


@dataclasses.dataclass(frozen=True)
class EntityRows:
    """One component of one entity of a recording, read back in time order.

    ``times`` (n,) s on ``sim_time``; ``values`` (n, ...) the component's rows as floats;
    ``configurations`` (n,) the ``configuration`` timeline (-1 where a row is not on it).
    """

    times: np.ndarray
    values: np.ndarray
    configurations: np.ndarray


def entity_rows(path: Path, entity: str, component: str) -> EntityRows:
    """The temporal rows of ``component`` (e.g. ``"Scalars:scalars"``) of ``entity`` in the recording ``path``."""
    import pyarrow as pa

    name = "/" + entity.strip("/")
    times, values, configurations = [], [], []
    for entity_path, batch in _batches(path):
        if entity_path != name or TIMELINE not in batch.schema.names or component not in batch.schema.names:
            continue
        times.append(batch.column(TIMELINE).cast(pa.int64()).to_numpy(zero_copy_only=False) / 1e9)
        values += batch.column(component).to_pylist()
        configurations.append(
            batch.column(CONFIGURATION_TIMELINE).to_numpy(zero_copy_only=False)
            if CONFIGURATION_TIMELINE in batch.schema.names
            else np.full(batch.num_rows, -1)
        )
    if not times:
        raise HexcalError(f"{path}: no {component} on {entity}")
    seconds = np.concatenate(times)
    order = np.argsort(seconds, kind="stable")
    return EntityRows(seconds[order], np.array(values, dtype=float)[order], np.concatenate(configurations)[order])


def static_rows(path: Path, entity: str, component: str) -> np.ndarray:
    """The static value of ``component`` of ``entity`` in the recording ``path``."""
    name = "/" + entity.strip("/")
    for entity_path, batch in _batches(path):
        if entity_path == name and TIMELINE not in batch.schema.names and component in batch.schema.names:
            return np.array(batch.column(component).to_pylist()[-1], dtype=float)
    raise HexcalError(f"{path}: no static {component} on {entity}")


def summary(path: Path) -> str:
    """Entities, samples per entity and the time span of a recording."""
    import pyarrow as pa

    rows: dict[str, int] = {}
    low, high = float("inf"), float("-inf")
    for entity_path, batch in _batches(path):
        rows[entity_path] = rows.get(entity_path, 0) + batch.num_rows
        if TIMELINE in batch.schema.names:
            column = batch.column(TIMELINE).drop_null()
            if len(column):
                nanoseconds = column.cast(pa.int64()).to_numpy(zero_copy_only=False)
                low, high = min(low, nanoseconds.min() / 1e9), max(high, nanoseconds.max() / 1e9)
    lines = [f"recording {path} ({path.stat().st_size / 1e6:.1f} MB)"]
    if high >= low:
        lines.append(f"  time span ({TIMELINE}): {low:.3f} s … {high:.3f} s")
    lines += [f"  {len(rows)} entities:", *(f"    {name}: {count} samples" for name, count in sorted(rows.items()))]
    return "\n".join(lines)


def viewer() -> str | None:
    """The rerun viewer of hexcal's own environment (beside its Python, whether or not it is activated), else PATH's."""
    folder = Path(sys.executable).parent
    for name in ("rerun", "rerun.exe"):
        if (folder / name).is_file() and os.access(folder / name, os.X_OK):
            return str(folder / name)
    return shutil.which("rerun")


def replay(run: Path) -> int:
    """Open the recording of ``run`` (a run folder or a ``.rrd`` file) in the viewer, or print its summary."""
    path = run / "run.rrd" if run.is_dir() else run
    if not path.is_file():
        raise HexcalError(f"{run}: no recording (expected a run folder with run.rrd, or a .rrd file)")
    program = viewer()
    graphical = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    display = bool(graphical) or sys.platform in ("darwin", "win32")
    if display and program:
        return subprocess.call([program, str(path)])
    reason = "no display" if not display else "the rerun viewer is neither beside hexcal's Python nor on PATH"
    print(f"{reason}: cannot open the viewer; the recording holds:")
    print(summary(path))
    print(f"open it where there is a display with: rerun {path}")
    return 0
