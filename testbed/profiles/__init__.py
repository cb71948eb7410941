"""Profiles of imperfections: named sets (``ideal``, ``precision``, ``paper-hardware``, ``worn``) and user files.

A profile file holds one table per source of :mod:`testbed.imperfections`, every
key optional. A list gives one value per leg, a scalar the same for every leg;
a key ``<name>_sd_<unit>`` (e.g. ``scale_sd_ppm``) is the standard deviation of
a per-leg draw around ``<name>_<unit>`` (non-negative quantities take the
draw's magnitude). A profile is *resolved* with a seed into one machine's
:class:`~testbed.imperfections.Imperfections`; the resolved profile, written as
``profile.toml`` into a run folder, reads back as the same machine.

The keys, their units and where the embedded profiles' numbers come from are in
``docs/conventions.md`` §15.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path

import numpy as np

from calib import _toml
from calib.errors import HexcalError
from calib.files import resolve_name

from ..imperfections import N_LEGS, Imperfections

#: Every key a profile may hold: table → key → (kind, non-negative). kind: "legs" (list or scalar), "stiffness"
#: (legs, where inf is a rigid leg), "scalar", "bool" or "vector3".
KEYS: dict[str, dict[str, tuple[str, bool]]] = {
    "lead": {
        "scale_ppm": ("legs", False),
        "scale_sd_ppm": ("scalar", True),
        "periodic_um": ("legs", True),
        "periodic_sd_um": ("scalar", True),
        "period_mm": ("scalar", True),
        "phase_rad": ("legs", False),
    },
    "thermal": {
        "drift_um_per_hour": ("legs", False),
        "drift_sd_um_per_hour": ("scalar", True),
        "ambient_k_per_hour": ("scalar", False),
        "cte_ppm_per_k": ("scalar", True),
        "heating_um_per_mm_s": ("legs", True),
        "heating_sd_um_per_mm_s": ("scalar", True),
        "time_constant_s": ("scalar", True),
    },
    "joints": {
        "axis_offset_um": ("legs", False),
        "axis_offset_sd_um": ("scalar", True),
        "eccentricity_um": ("legs", True),
        "eccentricity_sd_um": ("scalar", True),
    },
    "backlash": {"lost_motion_um": ("legs", True), "lost_motion_sd_um": ("scalar", True)},
    "timing": {"dwell_s": ("scalar", True), "table_change_s": ("scalar", True), "mount_s": ("scalar", True)},
    "compliance": {
        "gravity": ("bool", False),
        "leg_stiffness_n_per_um": ("stiffness", True),
        "leg_stiffness_sd_n_per_um": ("scalar", True),
        "platform_mass_kg": ("scalar", True),
        "platform_com_mm": ("vector3", False),
        "spindle_mass_kg": ("scalar", True),
        "spindle_com_mm": ("vector3", False),
    },
}
#: Keys whose value must be above 0, not only ≥ 0: a screw's lead, a time constant, a leg's stiffness.
POSITIVE = {("lead", "period_mm"), ("thermal", "time_constant_s"), ("compliance", "leg_stiffness_n_per_um")}
#: Drawn keys: value key → its standard deviation's key (``<name>_sd_<unit>`` for ``<name>_<unit>``).
DRAWS = {(table, key.replace("_sd_", "_", 1)): key for table, keys in KEYS.items() for key in keys if "_sd_" in key}
#: The profile virtual runs use unless told otherwise.
DEFAULT_PROFILE = "precision"
#: A stream of the run's seed of its own: imperfections do not shift when other draws change.
PROFILE_STREAM = 0x1A7E


class ProfileError(HexcalError):
    """A profile that cannot be read: the file, table and key at fault, and what was expected."""


def available_profiles() -> list[str]:
    """Names of the embedded profiles."""
    folder = resources.files("testbed.profiles")
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def _check_value(value: object, where: str, kind: str, non_negative: bool, positive: bool = False) -> object:
    if kind == "bool":
        if not isinstance(value, bool):
            raise ProfileError(f"{where}: expected true or false, got {value!r}")
        return value
    if kind == "vector3" and (not isinstance(value, list) or len(value) != 3):
        raise ProfileError(f"{where}: expected [x, y, z] (mm, in the platform frame), got {value!r}")
    values = value if isinstance(value, list) else [value]
    if kind == "scalar" and isinstance(value, list):
        raise ProfileError(f"{where}: expected one number, got a list")
    if kind in ("legs", "stiffness") and isinstance(value, list) and len(value) != N_LEGS:
        raise ProfileError(f"{where}: expected one number or a list of {N_LEGS} (one per leg), got {len(value)}")
    for item in values:
        finite = isinstance(item, int | float) and (math.isfinite(item) or (kind == "stiffness" and item == math.inf))
        if isinstance(item, bool) or not finite:  # an infinite stiffness is a rigid leg
            raise ProfileError(f"{where}: expected finite numbers, got {item!r}")
        if non_negative and item < 0.0:
            raise ProfileError(f"{where}: expected a value ≥ 0, got {item!r}")
        if positive and item <= 0.0:
            raise ProfileError(f"{where}: expected a value > 0, got {item!r}")
    return [float(v) for v in value] if isinstance(value, list) else float(value)


def check_data(data: Mapping[str, object], source: str) -> dict[str, dict[str, object]]:
    """The tables of a profile, checked: unknown tables or keys, and malformed values, are errors."""
    problems, checked = [], {}
    for table, entries in data.items():
        if table in ("name", "description"):
            continue
        if table not in KEYS:
            problems.append(f"{source}: unknown table [{table}]; expected some of {sorted(KEYS)}")
            continue
        if not isinstance(entries, dict):
            problems.append(f"{source}: [{table}] must be a table")
            continue
        checked[table] = {}
        for key, value in entries.items():
            if key not in KEYS[table]:
                problems.append(f"{source}: [{table}] unknown key {key!r}; expected some of {sorted(KEYS[table])}")
                continue
            try:
                where, positive = f"{source}: {table}.{key}", (table, key) in POSITIVE
                checked[table][key] = _check_value(value, where, *KEYS[table][key], positive)
            except ProfileError as error:
                problems.append(str(error))
    if problems:
        raise ProfileError("\n".join(problems))
    return checked


@dataclasses.dataclass(frozen=True)
class Profile:
    """A profile as written (distributions, not yet a machine): its name, where it came from, its tables."""

    name: str
    source: str
    tables: dict[str, dict[str, object]]
    description: str = ""

    @classmethod
    def load(cls, name_or_path: str | os.PathLike[str]) -> Profile:
        """An embedded profile by name, or a profile file (TOML)."""
        text = str(name_or_path)
        try:
            named = resolve_name(name_or_path, available_profiles(), "profile")
        except HexcalError as error:
            raise ProfileError(str(error)) from None
        if isinstance(named, str):
            source = f"embedded profile '{text}'"
            content = resources.files("testbed.profiles").joinpath(f"{text}.toml").read_text(encoding="utf-8")
        else:
            source, content = str(named), named.read_text(encoding="utf-8")
        try:
            data = tomllib.loads(content)
        except tomllib.TOMLDecodeError as error:
            raise ProfileError(f"{source}: not a valid TOML file ({error})") from None
        if not isinstance(named, str) and not set(data) & set(KEYS):
            # an empty or misspelt file would silently run the ideal machine
            raise ProfileError(
                f"{source}: no imperfection table ({', '.join(f'[{table}]' for table in KEYS)}): the machine would "
                "be ideal; for that say --profile ideal, otherwise write the tables (docs/conventions.md §15)"
            )
        name = data.get("name", Path(text).stem)
        if not isinstance(name, str) or not name:
            raise ProfileError(f"{source}: name must be a non-empty string")
        return cls(name, source, check_data(data, source), str(data.get("description", "")))

    def with_overrides(self, overrides: Mapping[str, object]) -> Profile:
        """The profile with ``{"lead.scale_sd_ppm": 20, …}`` replacing its values (an option, a study factor)."""
        if not overrides:
            return self
        tables = {table: dict(entries) for table, entries in self.tables.items()}
        for dotted, value in overrides.items():
            table, _, key = dotted.partition(".")
            if table not in KEYS or key not in KEYS[table]:
                raise ProfileError(f"{dotted}: not a profile key; expected table.key with {sorted(KEYS)} tables")
            tables.setdefault(table, {})[key] = _check_value(value, dotted, *KEYS[table][key], (table, key) in POSITIVE)
        described = ", ".join(f"{k}={v}" for k, v in overrides.items())
        return dataclasses.replace(self, tables=tables, description=f"{self.description} (overridden: {described})")

    def resolve(self, seed: int | None) -> Imperfections:
        """One machine of this profile: every draw made, per leg, from the run's seed.

        Every drawn key is drawn whether its standard deviation is 0 or not, in a
        fixed order, so that changing one source's spread leaves the others' draws.
        """
        rng = np.random.default_rng(np.random.SeedSequence([0 if seed is None else int(seed), PROFILE_STREAM]))
        values: dict[str, dict[str, object]] = {}
        for table, keys in KEYS.items():
            given, resolved = self.tables.get(table, {}), values.setdefault(table, {})
            for key, (kind, non_negative) in keys.items():
                if "_sd_" in key:  # a drawn key's spread, not a value of its own
                    continue
                if (table, key) in DRAWS:
                    unset = math.inf if kind == "stiffness" else 0.0  # a leg of unstated stiffness is rigid
                    base = np.broadcast_to(np.asarray(given.get(key, unset), dtype=float), (N_LEGS,))
                    value = base + rng.standard_normal(N_LEGS) * float(given.get(DRAWS[(table, key)], 0.0))
                    resolved[key] = np.abs(value) if non_negative else value
                elif key == "phase_rad":
                    drawn = rng.uniform(0.0, 2.0 * np.pi, N_LEGS)
                    resolved[key] = np.broadcast_to(np.asarray(given.get(key, drawn), dtype=float), (N_LEGS,))
                elif key in given:
                    resolved[key] = np.asarray(given[key], dtype=float) if kind in ("legs", "stiffness") else given[key]
        try:
            return Imperfections.from_tables(self.name, values)
        except HexcalError as error:  # a drawn value the machine cannot have: the profile's, by its key
            raise ProfileError(f"{self.source}: {error}") from None


def resolved_toml(imperfections: Imperfections, profile: Profile) -> str:
    """``profile.toml`` of a run: the resolved machine, which :meth:`Profile.load` reads back as the same."""
    data = imperfections.to_dict()
    data["description"] = f"{profile.description} — resolved for this run from {profile.source}".strip(" —")
    header = (
        "hexcal profile, resolved: the imperfections of this run's virtual machine, per leg "
        "(docs/conventions.md §15).\nLoad it with --profile to run the same machine again."
    )
    return _toml.dumps(data, header=header)
