"""A set-up's measurements (conventions §19): what was measured over its touches, and its measurement file.

:class:`SetupData` holds per row its touch and level, encoder readings and contact
offset; a set-up's measurement file is a measurement file
(:mod:`calib.acquisition.measurements`) whose ``plane`` is the row's (touch, level)
group (:func:`setup_groups`), with each row's ``reference`` and ``mounting``
(:func:`save_setup_measurements`, :func:`read_setup_measurements`).
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path

import numpy as np

from calib.acquisition.measurements import Measurements, MeasurementWriter, read_measurements
from calib.errors import HexcalError
from calib.setup.references import ReferenceSetup


@dataclasses.dataclass(frozen=True)
class SetupData:
    """What was measured over a set-up: per row its touch and level, encoder readings and contact offset.

    Attributes
    ----------
    touch, level : (n,) ndarray of int
    dq : (n, 6) ndarray, mm
        Encoder readings.
    offsets : (n,) ndarray, mm
        The indicator's reading less its reference reading, r − r_ref.
    time : (n,) ndarray, s, optional
        Machine time of each row, where the measuring kept it.
    directions : (n, 6) ndarray of int, optional
        Each leg's last direction of motion at the row (+1 extending, −1 retracting, 0 unmoved),
        where the measuring recorded it (``dir1..dir6``).
    notes : tuple of str
        What reading the file noted (a last line cut short and dropped), for the fit's warnings.
    """

    touch: np.ndarray
    level: np.ndarray
    dq: np.ndarray
    offsets: np.ndarray
    time: np.ndarray | None = None
    directions: np.ndarray | None = None
    notes: tuple[str, ...] = ()


def setup_groups(setup: ReferenceSetup) -> list[tuple[int, int]]:
    """The (touch, level) groups of a set-up in its order: a set-up measurement file's ``plane`` column."""
    return [(t, lv) for t, touch in enumerate(setup.touches) for lv in range(len(touch.levels))]


def setup_row_labels(setup: ReferenceSetup, touch: np.ndarray, level: np.ndarray) -> list[str]:
    """Each set-up row (its touch and level, (n,) each) as a verdict names it: its mounting on its reference
    at its level (:func:`calib.estimation.result.worst_rows`)."""
    touches = [setup.touches[t] for t in np.asarray(touch).tolist()]
    levels = np.asarray(level).tolist()
    return [f"{t.mounting} on {t.reference} at {t.levels[lv]:g} mm" for t, lv in zip(touches, levels, strict=True)]


def save_setup_measurements(
    path: str | Path, setup: ReferenceSetup, data: SetupData, travel: float, time: np.ndarray | None = None
) -> Path:
    """A set-up's data as a measurement file (conventions §19): ``plane`` its (touch, level) group, the
    reading at mid-travel plus the offset, each row's ``reference`` and ``mounting``."""
    groups = setup_groups(setup)
    configs: Counter[int] = Counter()  # the rows of each group so far
    directions = data.directions
    with MeasurementWriter(path, 1, directions=directions is not None, time=time is not None, setup=True) as writer:
        for k, (t, lv) in enumerate(zip(data.touch.tolist(), data.level.tolist(), strict=True)):
            group = groups.index((t, lv))
            touch = setup.touches[t]
            writer.append(
                group,
                configs[group],
                data.dq[k],
                [0.5 * travel + data.offsets[k]],
                None if directions is None else directions[k],
                time=None if time is None else float(time[k]),
                reference=touch.reference,
                mounting=touch.mounting,
            )
            configs[group] += 1
    return Path(path)


def read_setup_measurements(path: str | Path, setup: ReferenceSetup, travel: float) -> SetupData:
    """A set-up measurement file's rows as :class:`SetupData` (offsets from mid-travel); errors name the row."""
    return setup_data(read_measurements(path), setup, travel, path)


def setup_data(measured: Measurements, setup: ReferenceSetup, travel: float, path: str | Path) -> SetupData:
    """The rows of a set-up's measurement file already read (``measured``, from ``path``) as :class:`SetupData`."""
    if measured.reference is None:
        raise HexcalError(
            f"{path}: no reference,mounting columns: a plate's measurement file (identify it without --setup)"
        )
    if measured.readings.shape[1] != 1:
        raise HexcalError(f"{path}: a set-up's rows hold one reading each (ind1), got {measured.readings.shape[1]}")
    groups = setup_groups(setup)
    touch, level = [], []
    rows = zip(measured.plane.tolist(), measured.reference, measured.mounting, strict=True)
    for row, (group, reference, mounting) in enumerate(rows, start=1):
        if not 0 <= group < len(groups):
            raise HexcalError(
                f"{path}: row {row}: plane {group} is not a (touch, level) group of set-up {setup.name!r} "
                f"(0..{len(groups) - 1})"
            )
        t, lv = groups[group]
        expected = setup.touches[t]
        if (reference, mounting) != (expected.reference, expected.mounting):
            raise HexcalError(
                f"{path}: row {row}: plane {group} of set-up {setup.name!r} is {expected.mounting} on "
                f"{expected.reference} at {expected.levels[lv]:g} mm, but the row says {mounting} on {reference}"
            )
        touch.append(t)
        level.append(lv)
    offsets = measured.readings[:, 0] - 0.5 * travel
    touch, level = np.array(touch, dtype=int), np.array(level, dtype=int)
    return SetupData(touch, level, measured.dq, offsets, measured.time, measured.directions, tuple(measured.notes))
