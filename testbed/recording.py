"""Recording a virtual run to a rerun ``.rrd`` file, for replay in the viewer.

Entity paths mirror the body tree of the MJCF model, in mm in {W}:

- ``world/base`` (static: joint centres), ``world/table`` (its pose over time) with
  ``world/table/surface`` (static: the top, coloured by the height map),
  ``world/platform`` (its pose at every logged path sample) with
  ``world/platform/joints``, ``world/platform/probe`` and ``world/platform/fixture``
  (static, in {P});
- ``world/legs``: the six legs at every logged path sample — drawn from base
  joint to platform joint (arrows from the static base joints) and, as named
  time series, their commanded (motor path) and actual (after backlash)
  extensions, mm: one row per sample holds both, which keeps the file small;
- ``encoders`` (every encoder reading, mm), ``indicators/{probe|fixture}`` (every
  indicator reading, mm), and ``pose/position`` (mm) and ``pose/orientation``
  (rad), the exact platform pose at every encoder reading (between readings the
  platform's transform holds the pose, in float32);
- ``events``: configuration reached, accepted, rejected, operator steps.

Two timelines: ``sim_time`` (machine time) and ``configuration`` (the row of
``measurements.csv`` being measured, from 0; set by :meth:`Recorder.mark_configurations`,
so the viewer can jump to configuration N). Moves are logged every
``PATH_DECIMATION``-th path sample and at every waypoint; idle and dwell time
is not sampled (nothing moves).

Everything temporal is buffered and written in bulk with ``send_columns``, in
chunks of at most :data:`CHUNK_ROWS` rows, so the file is stored as rerun's
optimiser would store it; static geometry is logged once; the viewer blueprint
is embedded. The file is finished (footer written) by :meth:`Recorder.close`,
which every exit path calls.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import os
import re
import uuid
from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from scipy.spatial.transform import Rotation

from calib import TWIST_COORDINATES, point_positions, rotation_matrix
from calib.files import write_text_atomic

if TYPE_CHECKING:
    from .emulation import TableSurface
    from .machine import PathSamples, VirtualMachine

TIMELINE = "sim_time"
#: The sequence timeline of measurement rows.
CONFIGURATION_TIMELINE = "configuration"
#: Height-map exaggeration in the 3D view (5 µm would be invisible).
SURFACE_EXAGGERATION = 2000.0
#: Rows per chunk written: 16 384 rows of six scalars are ≈ 1.2 MB, under rerun's 2 MiB chunk target.
CHUNK_ROWS = 16384
LEG_NAMES = [f"leg{i}" for i in range(1, 7)]
#: Names of the time series entities' series.
SERIES = {
    "world/legs": [f"{leg} commanded" for leg in LEG_NAMES] + [f"{leg} actual" for leg in LEG_NAMES],
    "encoders": LEG_NAMES,
    "pose/position": list(TWIST_COORDINATES[3:]),
    "pose/orientation": list(TWIST_COORDINATES[:3]),
    "indicators/probe": ["probe"],
    "indicators/fixture": ["1", "2", "3"],
}


#: A run folder's recording id (one line), drawn when its first recording starts.
RECORDING_ID_FILE = "recording-id"
_RECORDING_ID = re.compile(r"hexcal-[0-9a-f]{32}")


def run_recording_id(folder: str | os.PathLike[str]) -> str:
    """The recording id of the run in ``folder``: its ``recording-id`` file's, or drawn at random and written there.

    rerun merges recordings that share an id. The id is the run folder's identity, not its settings':
    every session of a resumed run (``run.rrd``, ``run-2.rrd``, …) carries the folder's, so the viewer
    shows them as one run, and a run in any other folder — the same settings in another ``--out``, or
    a run that replaced this one (``--force`` starts a new folder) — draws its own.
    """
    path = Path(folder) / RECORDING_ID_FILE
    with contextlib.suppress(FileNotFoundError, UnicodeDecodeError):
        if _RECORDING_ID.fullmatch(recorded := path.read_text(encoding="utf-8").strip()):
            return recorded
    drawn = f"hexcal-{uuid.uuid4().hex}"  # a missing or damaged file: this run's sessions from now on
    write_text_atomic(path, drawn + "\n")
    return drawn


def _legs_view(name: str, commanded: bool) -> rrb.TimeSeriesView:
    """The legs' commanded or actual extensions: one half of ``world/legs``' series."""
    half = rr.SeriesLines.from_fields(visible_series=[commanded] * 6 + [not commanded] * 6)
    return rrb.TimeSeriesView(origin="world/legs", name=name, overrides={"world/legs": half})


def blueprint() -> rrb.Blueprint:
    """The machine in 3D beside the leg commands and actual legs, encoders, pose, readings and events."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="machine"),
            rrb.Tabs(
                rrb.Vertical(
                    _legs_view("leg commands (mm)", commanded=True),
                    _legs_view("actual legs (mm)", commanded=False),
                    rrb.TimeSeriesView(origin="encoders", name="encoders (mm)"),
                    name="legs",
                ),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="pose/position", name="platform position (mm)"),
                    rrb.TimeSeriesView(origin="pose/orientation", name="platform orientation (rad)"),
                    name="pose",
                ),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="indicators", name="indicator readings (mm)"),
                    rrb.TextLogView(origin="events", name="events"),
                    name="readings",
                ),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=True,
    )


def _quaternions(angles: np.ndarray) -> np.ndarray:
    """(x, y, z, w) quaternions of fixed-axis X-Y-Z angles (n, 3), R = Rz·Ry·Rx."""
    return Rotation.from_matrix(rotation_matrix(np.atleast_2d(angles))).as_quat()


class Recorder:
    """A rerun recording of one virtual machine's run, written to ``path``.

    Parameters
    ----------
    path : path-like
        The ``.rrd`` file.
    recording_id : str, optional
        The recording's id: unique per run (rerun merges recordings that share one).
    name : str, optional
        The recording's name, shown by the viewer.
    """

    def __init__(self, path: str | os.PathLike[str], recording_id: str | None = None, name: str | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.stream = rr.RecordingStream("hexcal", recording_id=recording_id)
        self.stream.save(self.path, default_blueprint=blueprint())
        if name:
            self.stream.send_recording_name(name)
        self.samples_logged = 0
        # each entity's temporal rows, kept until the recording is written: (times s, rows) at a time
        self._buffers: defaultdict[str, list[tuple[np.ndarray, np.ndarray]]] = defaultdict(list)
        self.mark_configurations(np.zeros(0))  # none yet
        self._closed = False

    # ------------------------------------------------------------------ scene
    def start(self, machine: VirtualMachine) -> None:
        """The static scene: frames, base, platform points, table surface; the series' names."""
        truth = machine.truth
        self._base, self._platform_joints = truth.base_joints_world, truth.platform_joints
        joints = truth.platform_joints
        log = functools.partial(self.stream.log, static=True)
        log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP)
        for entity, points, name in (("world/base", self._base, "B"), ("world/platform/joints", joints, "P")):
            labels = [f"{name}{i}" for i in range(1, 7)]
            log(entity, rr.Points3D(points, radii=8.0, colors=[220, 80, 60], labels=labels))
        log("world/platform/disc", rr.LineStrips3D([np.vstack([joints, joints[:1]])], colors=[60, 110, 180]))
        log("world/platform/probe", rr.Points3D(truth.probe_ball[None], radii=5.0, colors=[255, 200, 0]))
        log("world/platform/fixture", rr.Points3D(truth.indicator_balls, radii=5.0, colors=[255, 140, 0]))
        legs = rr.Arrows3D.from_fields(origins=self._base, colors=[170, 170, 175], radii=2.0, labels=LEG_NAMES)
        log("world/legs", legs)
        for entity, names in SERIES.items():
            log(entity, rr.SeriesLines(names=names))
        xs, ys, deviation = machine.table.grid(41)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        vertices = np.column_stack([X.ravel(), Y.ravel(), SURFACE_EXAGGERATION * deviation.ravel()])
        n = len(xs)
        faces = [[i * n + j, (i + 1) * n + j, i * n + j + 1] for i in range(n - 1) for j in range(n - 1)]
        faces += [[(i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1] for i in range(n - 1) for j in range(n - 1)]
        span = float(np.ptp(deviation)) or 1.0
        shade = ((deviation.ravel() - deviation.min()) / span * 155 + 60).astype(np.uint8)
        colors = np.column_stack([shade, shade, np.full_like(shade, 90)])
        log("world/table/surface", rr.Mesh3D(vertex_positions=vertices, triangle_indices=faces, vertex_colors=colors))
        self.log_table(machine.time, machine.table)
        self._add("world/platform", machine.time, np.array(truth.home_pose)[None])

    def _add(self, entity: str, times: float | np.ndarray, rows: np.ndarray) -> None:
        self._buffers[entity].append((np.atleast_1d(np.asarray(times, dtype=float)), np.asarray(rows)))

    def log_table(self, time: float, table: TableSurface) -> None:
        self._add("world/table", time, np.array([[*table.centre, table.height]]))

    # ------------------------------------------------------------------ time series
    def log_path(self, samples: PathSamples, poses: np.ndarray) -> None:
        """One move: the commanded and actual legs and the platform's pose (n, 6) at each kept sample.

        Every ``PATH_DECIMATION``-th sample is kept, and every waypoint.
        """
        picks = samples.kept()
        platform = poses[picks] if len(poses) else np.full((len(picks), 6), np.nan)  # NaN rows: pose not known
        known = np.all(np.isfinite(platform), axis=1)
        self._add("world/legs", samples.times[picks], np.hstack([samples.motor[picks], samples.legs[picks], platform]))
        self.samples_logged += len(picks)
        if np.any(known):
            self._add("world/platform", samples.times[picks][known], platform[known])

    def log_pose(self, time: float, pose: np.ndarray) -> None:
        """The exact platform pose (6,) at ``time`` s (at every encoder reading)."""
        self._add("pose/position", time, np.asarray(pose, dtype=float)[None, 3:])
        self._add("pose/orientation", time, np.asarray(pose, dtype=float)[None, :3])

    def log_scalars(self, time: float, entity: str, values: np.ndarray) -> None:
        """One reading (``encoders`` or ``indicators/{mount}``) at ``time`` s."""
        self._add(entity, time, np.atleast_1d(np.asarray(values, dtype=float))[None])

    def log_event(self, time: float, text: str, level: str = "INFO") -> None:
        self._add("events", time, np.array([[text, level]], dtype=object))

    def mark_configurations(self, times: np.ndarray, first: int = 0) -> None:
        """Times (n,) s of this session's measurement rows, in file order, the first of them row ``first``.

        Row k is configuration k on its timeline: everything logged after row k-1
        up to row k belongs to it; what follows the last row (validation) is on
        ``sim_time`` only. ``first`` is the rows earlier sessions of a resumed run wrote.
        """
        self._configuration_times = np.asarray(times, dtype=float)
        self._first_configuration = int(first)

    # ------------------------------------------------------------------ writing
    def _write(self) -> None:
        """Each entity's rows in time order, in chunks of at most ``CHUNK_ROWS``, on both timelines where they have
        both."""
        for entity, buffer in self._buffers.items():
            times, rows = (np.concatenate(part) for part in zip(*buffer, strict=True))
            order = np.argsort(times, kind="stable")
            times, rows = times[order], rows[order]
            # a row's own reading belongs to it: times match to the microsecond (the CSV's time_s has 12 digits)
            configuration = np.searchsorted(self._configuration_times + 1e-6, times, side="left")
            measured = configuration < len(self._configuration_times)
            # legs without a pose (none on today's platforms) go in chunks of their own, without arrows
            posed = np.all(np.isfinite(rows[:, 12:]), axis=1) if entity == "world/legs" else np.ones(len(rows), bool)
            for group, on_configurations in itertools.product((posed, ~posed), (True, False)):
                chosen = np.flatnonzero(group & (measured if on_configurations else ~measured))
                for low in range(0, len(chosen), CHUNK_ROWS):
                    part = chosen[low : low + CHUNK_ROWS]
                    # whole nanoseconds, rounded: rerun truncates float seconds (3.242 s would be 3.241999999 s)
                    indexes = [rr.TimeColumn(TIMELINE, duration=np.round(times[part] * 1e9).astype("timedelta64[ns]"))]
                    if on_configurations:
                        sequence = configuration[part] + self._first_configuration
                        indexes.append(rr.TimeColumn(CONFIGURATION_TIMELINE, sequence=sequence))
                    self.stream.send_columns(entity, indexes=indexes, columns=self._columns(entity, rows[part]))
        self._buffers.clear()

    def _columns(self, entity: str, rows: np.ndarray) -> list:
        if entity == "world/platform":
            return rr.Transform3D.columns(translation=rows[:, 3:], quaternion=_quaternions(rows[:, :3]))
        if entity == "world/table":
            return rr.Transform3D.columns(translation=rows)
        if entity == "world/legs":  # commanded (6), actual (6), platform pose (6) or NaN where not known
            scalars = [*rr.Scalars.columns(scalars=rows[:, :12])]
            if np.all(np.isfinite(rows[:, 12:])):
                vectors = (point_positions(rows[:, 12:], self._platform_joints) - self._base).reshape(-1, 3)
                return [*rr.Arrows3D.columns(vectors=vectors).partition(np.full(len(rows), 6)), *scalars]
            return scalars
        if entity == "events":
            return rr.TextLog.columns(text=rows[:, 0].tolist(), level=rows[:, 1].tolist())
        return rr.Scalars.columns(scalars=rows.astype(float))

    def close(self) -> None:
        """Write the buffered rows, flush and finish the file (idempotent)."""
        if not self._closed:
            self._closed = True
            try:
                self._write()
            finally:
                self.stream.flush()
                self.stream.disconnect()
