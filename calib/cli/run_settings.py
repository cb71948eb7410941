"""A ``hexcal commission`` run's settings, by :mod:`calib.sources`' rule: what the options give, then a design
or a resumed run's ``settings.json`` (binding where it fixes what is measured), then the defaults.

:func:`virtual_settings` for a run on the virtual PMC (:mod:`calib.cli.virtual` runs it), :func:`driver_settings`
for a run behind a driver (:mod:`calib.cli.commission`). Both command modules import them from here, so neither
imports the other.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from calib.errors import HexcalError
from calib.sources import Given, resolve_many

#: Options of a virtual run and the settings they give: option → (field, conversion of the given value).
VIRTUAL_OPTIONS = {
    "machine": ("machine", str),
    "constraint": ("constraint", str.upper),
    "planes": ("planes", int),
    "per_plane": ("per_plane", int),
    "seed": ("seed", int),
    "twin": ("physics", lambda given: not given),
    "backlash": ("backlash", lambda um: um * 1e-3),
    "no_backlash": ("backlash", lambda given: 0.0),
    "ideal": ("ideal", bool),
    "approach": ("approach", str),
    "design": ("design", str),
    "no_recording": ("recording", lambda given: False),
    "profile": ("profile", str),
    "tolerance_um": ("tolerance", lambda um: um * 1e-3),
    "lead_ppm": ("lead_ppm", float),
    "lead_periodic_um": ("lead_periodic", lambda um: um * 1e-3),
    "drift_um_per_hour": ("thermal_drift", lambda um: um * 1e-3),
    "workspace": ("workspace", tuple),
    "working_period_h": ("working_period_h", float),
    "tool_length_mm": ("tool_length", float),
    "no_play_compensation": ("compensate_play", lambda given: not given),
    "accept": ("accept", bool),
    "setup": ("setup", str),
    "compare_approaches": ("compare_approaches", bool),
}
#: The options of an accuracy statement (:func:`~calib.cli.common.add_accuracy_options`): what a resumed run may
#: change, with the recording and what is only compared (they do not change what is measured).
ACCURACY_OPTIONS = (
    *("tolerance_um", "lead_ppm", "lead_periodic_um", "drift_um_per_hour", "workspace", "accept"),
    *("working_period_h", "tool_length_mm", "no_play_compensation"),
)
#: What is declared of a real machine beyond its sensing (a virtual run declares its profile's class instead).
DECLARED_OPTIONS = ("joint_offset_um", "lead_pitch_mm", "payload_kg", "payload_com_mm", "leg_stiffness_n_per_um")
#: Settings a resumed virtual run may change.
VIRTUAL_RESUMABLE = {"recording", "compare_approaches", *(VIRTUAL_OPTIONS[option][0] for option in ACCURACY_OPTIONS)}


def given_options(
    args: argparse.Namespace, options: dict[str, tuple[str, Callable]] = VIRTUAL_OPTIONS, said: dict | None = None
) -> dict[str, Given]:
    """Settings fields the user set on the command line (``options``: option → (field, conversion)), with the
    option that set them; ``said``: how a field is named where two options set it."""
    given: dict[str, Given] = {}
    for option, (field, convert) in options.items():
        value = getattr(args, option)
        if value is None or value is False:
            continue
        flag = f"--{option.replace('_', '-')}"
        if field in given:
            raise HexcalError(f"{given[field].source} and {flag} both set {(said or {}).get(field, field)}; give one")
        given[field] = Given(convert(value), flag)
    return given


def _recorded(folder: Path) -> tuple[Path, dict[str, object]]:
    """A resumed run's ``settings.json``: its path and what it holds."""
    path = folder / "settings.json"
    try:
        return path, json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise HexcalError(f"--resume {folder}: cannot read its settings ({path}: {error})") from None


def _resolved(defaults: dict[str, object], given: dict[str, Given], files: dict[str, list[Given]]) -> dict[str, object]:
    return resolve_many({name: (default, given.get(name), files.get(name, ())) for name, default in defaults.items()})


def virtual_settings(args: argparse.Namespace, out: Path | None, fields: dict[str, object]):
    """The settings of a virtual run (fields: the settings' defaults), and the design the user gave, if any.

    Returns (settings as a dict, design or None).
    """
    from calib.design.folder import load_design

    given = given_options(args)
    for option in DECLARED_OPTIONS:
        if getattr(args, option, None) is not None:
            flag = f"--{option.replace('_', '-')}"
            raise HexcalError(
                f"{flag}: a virtual run declares its profile's class (joints, screws, payload); {flag} declares a "
                "real machine (hexcal commission --driver, hexcal identify)"
            )
    if "ideal" in given and "profile" in given:
        raise HexcalError("--ideal is the ideal profile with exact sensing: it excludes --profile")
    files: dict[str, list[Given]] = {}
    design = None
    if args.resume:
        path, recorded = _recorded(out)
        unknown = set(recorded) - set(fields)
        if unknown:
            raise HexcalError(f"--resume {out}: {path} holds unknown settings {sorted(unknown)}")
        for field, value in recorded.items():
            files[field] = [Given(value, str(path), binding=field not in VIRTUAL_RESUMABLE)]
    elif args.design:
        design = load_design(args.design)
        counts = np.bincount(design.plane_of, minlength=len(design.planes))
        fixed = {"constraint": design.operator.name, "planes": len(design.planes), "per_plane": int(counts.max())}
        files = {field: [Given(value, f"the design {args.design}", binding=True)] for field, value in fixed.items()}
        if "machine" in given:
            from calib.machine.geometry import Geometry

            machine = Geometry.load(given["machine"].value)
            if not np.array_equal(machine.parameters(), design.machine.parameters()):
                raise HexcalError(
                    f"--machine {given['machine'].value} is not the machine the design {args.design} was computed "
                    "on (its machine.toml); drop --machine"
                )
    return _resolved(fields, given, files), design


#: A driver run's settings (its ``settings.json``) by option: option → (field, conversion of the option's value).
DRIVER_OPTIONS = {
    "approach": ("approach", str),
    "backlash": ("lost_motion_um", float),
    "no_backlash": ("lost_motion_um", lambda given: 0.0),
    "tolerance_um": ("tolerance_um", float),
    "lead_ppm": ("lead_ppm", float),
    "lead_periodic_um": ("lead_periodic_um", float),
    "drift_um_per_hour": ("drift_um_per_hour", float),
    "workspace": ("workspace", list),
    "working_period_h": ("working_period_h", float),
    "tool_length_mm": ("tool_length_mm", float),
    "no_play_compensation": ("no_play_compensation", bool),
    **{option: (option, list if option == "payload_com_mm" else float) for option in DECLARED_OPTIONS},
    "accept": ("accept", bool),
    "no_validation": ("validation", lambda given: not given),
}
#: Settings a resumed driver run may change: they do not change what is measured (the approach and the lost
#: motion it leaves do).
DRIVER_RESUMABLE = {*ACCURACY_OPTIONS, *DECLARED_OPTIONS, "validation"}


def driver_defaults() -> dict[str, object]:
    """A driver run's settings when nothing is given (:mod:`calib.defaults`)."""
    from calib import defaults

    sensing = defaults.sensing()
    return {
        "approach": "paper",
        "lost_motion_um": sensing.lost_motion * 1e3,
        "tolerance_um": sensing.tolerance * 1e3,
        "lead_ppm": sensing.lead_ppm,
        "lead_periodic_um": sensing.lead_periodic * 1e3,
        "drift_um_per_hour": sensing.thermal_drift * 1e3,
        "workspace": None,
        "working_period_h": None,
        "tool_length_mm": None,
        "no_play_compensation": False,
        **dict.fromkeys(DECLARED_OPTIONS),
        "accept": False,
        "validation": True,
    }


def driver_settings(args: argparse.Namespace, resumed: Path | None = None) -> dict[str, object]:
    """A driver run's settings by :mod:`calib.sources`' rule: options, then the resumed run's ``settings.json``
    (binding where it records what was measured), then :func:`driver_defaults`."""
    given = given_options(args, DRIVER_OPTIONS, {"lost_motion_um": "the lost motion"})
    defaults, files = driver_defaults(), {}
    if resumed is not None:
        path, recorded = _recorded(resumed)
        for field in defaults.keys() & recorded.keys():
            files[field] = [Given(recorded[field], str(path), binding=field not in DRIVER_RESUMABLE)]
    return _resolved(defaults, given, files)
