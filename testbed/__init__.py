"""hexcal testbed: the virtual PMC — MuJoCo machine, emulated servos, table and indicators.

Two implementations of the hardware protocol (:class:`calib.acquisition.hardware.Machine`):
:class:`PhysicsMachine` (MuJoCo) and :class:`KinematicTwin` (the same sensor and
backlash models over the core's analytic kinematics). The model files ship as
``testbed.mjcf`` (the repository's top-level ``mjcf/``).

MuJoCo and rerun load when :class:`PhysicsMachine` or :class:`Recorder` is
first used, so a study on the twin starts its workers quickly. The virtual
lab built on them — commissioning runs, evaluation against the truth, studies,
replay — is :mod:`testbed.lab`.

May import the calibration core (:mod:`calib`), MuJoCo and rerun; the core
never imports the testbed.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Each name of the package's façade, by the module that holds it.
_MODULES = {
    "emulation": ("HardwareOptions", "IndicatorModel", "LegDrive", "TableSurface"),
    "machine": ("VirtualMachine",),
    "physics": ("PhysicsMachine",),
    "recording": ("Recorder",),
    "truth": ("draw_true_machine",),
    "twin": ("KinematicTwin",),
}
_EXPORTS = {name: module for module, names in _MODULES.items() for name in names}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module 'testbed' has no attribute {name!r}")
