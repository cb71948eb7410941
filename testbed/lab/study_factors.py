"""What a Monte Carlo study is: its factors, their values, runs per cell, and the seed of every run.

A study is a grid of factors (constraint, planes, configurations per plane,
indicator noise and resolution, table flatness, backlash, parameter-error
magnitudes, physics testbed or kinematic twin, any key of a profile) × a number
of runs per cell. Each run draws its true machine and every noise from a seed
derived with :class:`numpy.random.SeedSequence` from the study's seed, the cell
and the run, so a run is the same wherever and whenever it executes
(:mod:`testbed.lab.study` runs it, :mod:`testbed.lab.study_summary` sums it up).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from collections.abc import Callable

import numpy as np

from calib import defaults
from calib.errors import HexcalError
from calib.setup.planes import DEFAULT_PER_PLANE, DEFAULT_PLANES, by_constraint, design_size

from ..profiles import DEFAULT_PROFILE, KEYS, Profile


def factors() -> dict[str, tuple[type, object, str]]:
    """Factors a study can vary: their types, defaults (the default sensing's, µm) and units.

    Besides these, any key of a profile, ``table.key`` (e.g. ``lead.scale_sd_ppm``),
    is a factor: it overrides the profile's value (:func:`is_profile_key`).
    """
    sensing = defaults.sensing()
    return {
        "constraint": (str, "C1", ""),
        "planes": (int, 0, f"0: the default for the constraint ({by_constraint(DEFAULT_PLANES)})"),
        "per_plane": (int, 0, f"0: the default for the constraint ({by_constraint(DEFAULT_PER_PLANE)})"),
        "noise_um": (float, sensing.indicator_noise * 1e3, "µm"),
        "resolution_um": (float, sensing.indicator_resolution * 1e3, "µm"),
        "flatness_um": (float, sensing.flatness * 1e3, "µm"),
        "backlash_um": (float, None, "µm; default: the profile's"),
        "profile": (str, DEFAULT_PROFILE, "an embedded profile or a profile file"),
        "offset_error_mm": (float, 5.0, "mm"),
        "other_error_mm": (float, 3.0, "mm"),
        "testbed": (str, "twin", "twin or physics"),
        "approach": (str, "paper", "paper or unidirectional"),
        "tolerance_um": (float, sensing.tolerance * 1e3, "µm: the accuracy a calibration must reach"),
        "lead_ppm": (float, None, "ppm: the declared lead accuracy of the screws; default: the profile's class"),
        "setup": (str, "", "a set-up (hexcal setup: name or file), measured by its procedure; empty: the plate"),
    }


#: The design a cell took by default before a study recorded it (C3's was the paper's 3 × 20 until issue 27).
DESIGNS_BEFORE = {"C1": (3, 60), "C3": (3, 20)}
#: The factors that name something, and the names each takes.
CHOICES = {"constraint": ("C1", "C3"), "testbed": ("twin", "physics"), "approach": ("paper", "unidirectional")}


def parse_factor(text: str) -> tuple[str, list[object]]:
    """``name=v1,v2,…`` → (name, values), typed; a clear error for anything else."""
    table = factors()
    if "=" not in text:
        raise HexcalError(f"--factor {text!r}: expected name=value1,value2,… with name one of {sorted(table)}")
    name, values = text.split("=", 1)
    name = name.strip()
    if name not in table and not is_profile_key(name):
        raise HexcalError(
            f"--factor {text!r}: unknown factor {name!r}; expected one of {sorted(table)} or a profile key "
            "table.key (docs/conventions.md §15)"
        )
    kind = table[name][0] if name in table else _profile_key_type(name)
    if kind is None:
        raise HexcalError(f"--factor {text!r}: {name} is a vector, not a study factor; put it in a profile file")
    items = [v.strip() for v in values.split(",") if v.strip()]
    if not items:
        raise HexcalError(f"--factor {text!r}: no values")
    try:
        typed = [kind(v) for v in items]
    except ValueError:
        expected = "true or false" if kind is _boolean else kind.__name__
        raise HexcalError(f"--factor {text!r}: expected {expected} values") from None
    if name == "constraint":
        typed = [v.upper() for v in typed]
    if name in CHOICES and set(typed) - set(CHOICES[name]):
        raise HexcalError(f"--factor {text!r}: {name} is {' or '.join(CHOICES[name])}")
    if name == "profile":
        for value in typed:
            Profile.load(value)  # a profile that cannot be read is an error now, not in every run
    return name, typed


def _boolean(text: str) -> bool:
    if text.lower() not in ("true", "false"):
        raise ValueError(text)
    return text.lower() == "true"


def _profile_key_type(name: str) -> Callable[[str], object] | None:
    """How a profile key's factor values are read: numbers, true/false, or (vectors) not at all."""
    table, _, key = name.partition(".")
    kind = KEYS[table][key][0]
    return {"bool": _boolean, "vector3": None}.get(kind, float)


def is_profile_key(name: str) -> bool:
    """``table.key`` of a profile (:data:`testbed.profiles.KEYS`)."""
    table, _, key = name.partition(".")
    return key in KEYS.get(table, {})


@dataclasses.dataclass(frozen=True)
class Study:
    """The factors, their values, runs per cell, seed, machine and time limit of a study.

    ``plain_seeds``: run k of every cell has seed ``seed`` + k (by default 0 … runs − 1: the
    same true machines in every cell, numbered as a user would); otherwise seeds are derived
    from ``seed``, the cell and the run (:func:`run_seed`).
    """

    factors: dict[str, list[object]]
    runs: int
    seed: int = 0
    machine: str = "pmc-design"
    timeout: float = 600.0
    plain_seeds: bool = False

    def seed_of(self, cell: int, run: int) -> int:
        """The seed of run ``run`` of cell ``cell``."""
        return self.seed + run if self.plain_seeds else run_seed(self.seed, cell, run)

    def __post_init__(self) -> None:
        if self.runs < 1:
            raise HexcalError(f"--runs: expected at least 1, got {self.runs}")
        table = factors()
        unknown = {name for name in self.factors if name not in table and not is_profile_key(name)}
        if unknown:
            raise HexcalError(f"factors: unknown {sorted(unknown)}; expected some of {sorted(table)}")

    def cells(self) -> list[dict[str, object]]:
        """Every combination of the factors' values, the others at their defaults."""
        table = factors()
        names = list(table) + sorted(name for name in self.factors if name not in table)
        values = [self.factors.get(name, [table[name][1]] if name in table else [None]) for name in names]
        return [dict(zip(names, combination, strict=True)) for combination in itertools.product(*values)]

    def to_dict(self) -> dict[str, object]:
        data = dataclasses.asdict(self)
        if not self.plain_seeds:  # the studies of before: the same identity
            del data["plain_seeds"]
        designs = self.default_designs()
        if designs:
            data["default_designs"] = designs
        return data

    def default_designs(self) -> dict[str, list[int]]:
        """The design, [planes, per plane], that the cells of each constraint take by default, where it is not the
        one studies took before they recorded it (:data:`DESIGNS_BEFORE`): part of the study's identity, so that
        a folder made before never resumes with another design."""
        taken = {}
        for cell in self.cells():
            constraint, planes, per_plane = str(cell["constraint"]), int(cell["planes"]), int(cell["per_plane"])
            size = design_size(constraint, planes, per_plane)
            if not (planes and per_plane) and size != DESIGNS_BEFORE[constraint]:
                taken[constraint] = list(size)
        return taken

    @property
    def digest(self) -> str:
        """A short digest of everything the study's results depend on: its identity.

        It names the study's tasks on a shared Dask cluster (two studies never
        share a task key) and is written into every row.
        """
        text = json.dumps(self.to_dict(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> Study:
        return cls(**{name: value for name, value in data.items() if name != "default_designs"})  # derived


def run_seed(study_seed: int, cell: int, run: int) -> int:
    """The run's seed, derived with SeedSequence from the study's seed, the cell and the run."""
    return int(np.random.SeedSequence([study_seed, cell, run]).generate_state(1, np.uint32)[0])
