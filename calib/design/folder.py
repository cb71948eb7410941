"""Design folders: what a design writes, and reads back the same, for a user to keep and a run to use.

| file | what |
|---|---|
| ``design.toml`` | machine, constraint, free vector, set-up, planes, gauge (with why each is fixed), rank, indices |
| ``configurations.csv`` | ``plane,config,wx,wy,wz,px,py,pz,dq1..dq6``: commanded poses and encoder targets |
| ``machine.toml`` | the design model |
| ``history.csv`` | rank and score after each configuration, in the order they were chosen |
| ``condition-number.png`` | N(F) against equations ÷ parameters (paper Fig. 4) |

A design read back from its folder is the design that was saved: same
configurations, history and gauge, whether it was just computed or came from a cache.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import os
import shutil
import tomllib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from calib import _toml
from calib.design.record import Design, DesignError, DesignStep
from calib.estimation.observability import Gauge, analyse
from calib.files import make_folder_atomic, write_text_atomic
from calib.machine.geometry import Geometry
from calib.machine.rotation import TWIST_COORDINATES
from calib.setup.constraints import ConstraintOperator
from calib.setup.planes import CalibrationSetup, ConstraintPlane, frame_coordinates, set_readings

DESIGN_FILE = "design.toml"
CONFIGURATIONS_FILE = "configurations.csv"
MACHINE_FILE = "machine.toml"
HISTORY_FILE = "history.csv"
PLOT_FILE = "condition-number.png"
CONFIGURATION_COLUMNS = ("plane", "config", *TWIST_COORDINATES, *(f"dq{i}" for i in range(1, 7)))


def save_design(design: Design, folder: str | os.PathLike[str], *, plot: bool = True) -> Path:
    """Write the design folder: ``design.toml``, ``configurations.csv``, ``machine.toml``,
    ``history.csv`` and (``plot``) ``condition-number.png``.

    The folder is written next to its destination and renamed into place,
    so an interrupted save leaves no half-written design.
    """
    return make_folder_atomic(folder, lambda staging: _fill_folder(design, staging, plot))


def _fill_folder(design: Design, staging: Path, plot: bool) -> None:
    design.machine.save(staging / MACHINE_FILE)
    write_text_atomic(staging / DESIGN_FILE, design_toml(design))
    rows = [CONFIGURATION_COLUMNS]
    last: dict[int, int] = {}  # each plane's last configuration so far
    for plane, pose, dq in zip(design.plane_of, design.poses, design.dq, strict=True):
        config = last[int(plane)] = last.get(int(plane), -1) + 1
        rows.append([int(plane), config, *map(repr, pose.tolist()), *map(repr, dq.tolist())])
    write_text_atomic(staging / CONFIGURATIONS_FILE, csv_text(rows))
    history = ""
    if design.history:
        rows = [["step", "phase", "plane", "rank", "score", "equations"]]
        rows += [
            [step, entry.phase, entry.plane, entry.rank, repr(entry.score), entry.equations]
            for step, entry in enumerate(design.history)
        ]
        write_text_atomic(staging / HISTORY_FILE, history := csv_text(rows))
    if plot and not _copy_plot(design, history, staging) and any(step.phase == "augment" for step in design.history):
        from calib.plots import plot_condition_numbers

        plot_condition_numbers([design], [design.operator.name], staging / PLOT_FILE)


def _copy_plot(design: Design, history: str, staging: Path) -> bool:
    """Copy the plot of the folder ``design`` was read from, where that folder drew it from the same ``history``
    (the text of its ``history.csv``)."""
    if design.folder is None or not history:
        return False
    try:
        if (design.folder / HISTORY_FILE).read_text(encoding="utf-8") == history and (
            design.folder / PLOT_FILE
        ).is_file():
            shutil.copyfile(design.folder / PLOT_FILE, staging / PLOT_FILE)
            return True
    except OSError:  # the folder went away meanwhile: drawn again
        pass
    return False


def design_toml(design: Design) -> str:
    """The text of ``design.toml``."""
    indices = design.indices()
    planes = []
    for index, plane in enumerate(design.planes):
        reference = design.poses[design.plane_of == index][0]
        held = frame_coordinates(design.machine, design.operator, reference)[design.operator.held_indices]
        readings = set_readings(design.machine, design.operator, plane, design.setup, reference)
        planes.append(
            {
                "index": index,
                "table_height": plane.table_height,
                "held_tilt": list(plane.held_tilt),
                "held": dict(zip(design.operator.held_coordinates, held.tolist(), strict=True)),
                "set_readings": readings.tolist(),
                "configurations": int(np.sum(design.plane_of == index)),
            }
        )
    data = {
        "format": 1,
        "machine": MACHINE_FILE,
        "machine_name": design.machine.name,
        "constraint": design.operator.name,
        "free": list(design.free),
        "configurations": int(design.plane_of.size),
        "seed": -1 if design.seed is None else int(design.seed),
        "setup": design.setup.to_dict(),
        "planes": planes,
        "gauge": design.report.gauge.to_dict(),
        "result": {
            "rank": design.report.rank,
            "parameters": len(design.report.parameters),
            "identifiable": list(design.report.identifiable),
            "estimated": list(design.report.estimated),
            "greedy_configurations": sum(1 for s in design.history if s.phase != "augment"),
            "equations": design.operator.n_equations * (design.plane_of.size - len(design.planes)),
            "sigma_mm": design.sigma.tolist(),
            "condition_number": indices.condition_number,
            "observability": {key: v for key, v in indices.to_dict().items() if key.startswith("O")},
        },
    }
    header = (
        f"hexcal calibration design: {design.operator.name} on {len(design.planes)} plane(s), "
        f"{design.plane_of.size} configurations.\n"
        f"Configurations (commanded poses, encoder targets): {CONFIGURATIONS_FILE}, per plane in\n"
        "visiting order from the plane centre. Units mm and rad."
    )
    return _toml.dumps(data, header=header)


def read_design_toml(folder: Path) -> tuple[Path, dict[str, object]]:
    """A design folder's ``design.toml``: its path and contents.

    Raises
    ------
    DesignError
        If the folder has none, or it is not TOML.
    """
    path = folder / DESIGN_FILE
    try:
        return path, tomllib.loads(path.read_text(encoding="utf-8"))
    except (FileNotFoundError, NotADirectoryError):
        raise DesignError(f"{folder}: not a design folder (no {DESIGN_FILE})") from None
    except tomllib.TOMLDecodeError as error:
        raise DesignError(f"{path}: not a valid TOML file ({error})") from None


def load_design(folder: str | os.PathLike[str]) -> Design:
    """Read a design folder written by :func:`save_design`.

    Raises
    ------
    DesignError
        If a file is missing or malformed.
    """
    folder = Path(folder)
    path, data = read_design_toml(folder)
    if data.get("kind") == "setup":
        raise DesignError(
            f"{folder}: a set-up design ({data.get('setup_name')}; hexcal design --setup): its configurations touch "
            "references other than the plate, which this command does not measure; hexcal commission --driver "
            "SPEC --design measures it, hexcal observe --setup and hexcal setup assess it"
        )
    try:
        machine = Geometry.load(folder / data["machine"])
        operator = ConstraintOperator.from_name(data["constraint"])
        pairs = ("table_size", "table_centre")  # TOML's arrays, the set-up's tuples
        setup = CalibrationSetup(**{key: tuple(v) if key in pairs else v for key, v in dict(data["setup"]).items()})
        planes = tuple(ConstraintPlane(float(p["table_height"]), tuple(p["held_tilt"])) for p in data["planes"])
        free = tuple(data["free"])
        gauge = Gauge.from_dict(data["gauge"])
        seed = int(data.get("seed", -1))
    except (KeyError, TypeError, ValueError) as error:
        raise DesignError(f"{path}: missing or malformed entry ({error})") from None
    plane_of, poses, dq = read_configurations(folder / CONFIGURATIONS_FILE)
    if plane_of.max(initial=-1) >= len(planes):
        raise DesignError(f"{folder / CONFIGURATIONS_FILE}: plane {plane_of.max()} is not in {path}")
    design = Design(machine, operator, setup, planes, free, plane_of, poses, dq, None, (), None if seed < 0 else seed)
    report = analyse(design.matrix(), operator.parameters_for(machine), machine, fixed=gauge.fixed)
    report = dataclasses.replace(report, gauge=gauge)  # why each is fixed: as the design said, not "by the user"
    history = read_history(folder / HISTORY_FILE)
    return dataclasses.replace(design, report=report, history=history, folder=folder.resolve())


def csv_text(rows: Sequence[Sequence[object]]) -> str:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(rows)
    return buffer.getvalue()


def read_history(path: Path) -> tuple[DesignStep, ...]:
    """``history.csv`` (the order configurations were chosen in); empty if the folder has none."""
    if not path.is_file():
        return ()
    try:
        with open(path, newline="", encoding="utf-8") as stream:
            rows = list(csv.DictReader(stream))
        return tuple(
            DesignStep(row["phase"], int(row["plane"]), int(row["rank"]), float(row["score"]), int(row["equations"]))
            for row in rows
        )
    except (KeyError, TypeError, ValueError) as error:
        raise DesignError(f"{path}: malformed design history ({error})") from None


def read_configurations(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``configurations.csv``: plane (n,), poses (n, 6), encoder targets (n, 6)."""
    rows = read_table(path, CONFIGURATION_COLUMNS)
    try:
        values = np.array([[float(v) for v in row] for row in rows], dtype=float)
    except ValueError as error:
        raise DesignError(f"{path}: non-numeric value ({error})") from None
    if values.ndim != 2 or values.shape[1] != len(CONFIGURATION_COLUMNS) or not np.all(np.isfinite(values)):
        raise DesignError(f"{path}: expected {len(CONFIGURATION_COLUMNS)} finite numbers per row")
    return values[:, 0].astype(int), values[:, 2:8], values[:, 8:14]


def read_table(path: Path, columns: tuple[str, ...]) -> list[list[str]]:
    """The rows of a CSV file below its header, which must be ``columns``."""
    try:
        with open(path, newline="", encoding="utf-8") as stream:
            rows = list(csv.reader(stream))
    except FileNotFoundError:
        raise DesignError(f"{path}: missing") from None
    if not rows or tuple(rows[0]) != columns:
        raise DesignError(f"{path}: expected the header {','.join(columns)}")
    return rows[1:]
