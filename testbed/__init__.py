"""hexcal testbed: the virtual PMC — MuJoCo machine, emulated servos, table and indicators.

Two implementations of the hardware protocol (:class:`calib.hardware.Machine`):
:class:`PhysicsMachine` (MuJoCo) and :class:`KinematicTwin` (the same sensor and
backlash models over the core's analytic kinematics). The model files ship as
``testbed.mjcf`` (the repository's top-level ``mjcf/``).
"""

from .emulation import HardwareOptions, IndicatorModel, LegDrive, TableSurface
from .machine import VirtualMachine
from .physics import PhysicsMachine
from .recording import Recorder
from .truth import draw_true_machine
from .twin import KinematicTwin

__all__ = [
    "HardwareOptions",
    "IndicatorModel",
    "KinematicTwin",
    "LegDrive",
    "PhysicsMachine",
    "Recorder",
    "TableSurface",
    "VirtualMachine",
    "draw_true_machine",
]
