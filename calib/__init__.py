"""hexcal calibration core: geometry, kinematics, constraint operators, calibration equations.

The core is the controller's side of a calibration: what a real controller
needs, from machine files to the measuring session, identification, reports
and the command line. It may import numpy, scipy, numba and (for plots,
lazily) matplotlib — never ``testbed``, MuJoCo or rerun, except the command
line's virtual-commands entry (:mod:`calib.cli.virtual`), inside its commands.
It drives a machine only through the hardware protocol.

Its subpackages are the stages of a calibration, each importing only the ones
before it (``tests/test_project.py`` holds the order, lazy imports included):
the base modules here (errors, files, defaults, sources, plots), then
:mod:`~calib.machine`, :mod:`~calib.setup`, :mod:`~calib.acquisition`,
:mod:`~calib.estimation`, :mod:`~calib.design`, :mod:`~calib.checks`,
:mod:`~calib.run` and :mod:`~calib.cli`.

``import calib`` loads no module of its own but :mod:`calib._startup`: each public
name below is loaded from its module on first use (PEP 562 ``__getattr__``), and
numba only where a compiled kernel is first called, so a command pays only for
what it uses (``tests/test_project.py`` checks what ``import calib`` leaves out).

Units: mm and rad. Poses x = (Ω_x, Ω_y, Ω_z [rad], P_x, P_y, P_z [mm]) of {P}
in {W} with R = Rz(Ω_z)·Ry(Ω_y)·Rx(Ω_x) (conventions §4).

Conventions are those of ``docs/conventions.md``, cited as *conventions §N*.
"""

# _startup first, before any other import: Ctrl-C while the command line loads prints one line
from calib import _startup  # noqa: F401, I001

import importlib
import importlib.util
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the names below are loaded on first use (:func:`__getattr__`); type checkers see them here
    from calib.estimation.equations import CalibrationEquations as CalibrationEquations
    from calib.estimation.equations import KinematicsError as KinematicsError
    from calib.estimation.equations import ObservationMatrix as ObservationMatrix
    from calib.estimation.equations import observable_jacobian as observable_jacobian
    from calib.estimation.equations import observation_matrix as observation_matrix
    from calib.estimation.equations import pose_parameter_jacobian as pose_parameter_jacobian
    from calib.machine.geometry import Geometry as Geometry
    from calib.machine.kinematics import ForwardKinematicsResult as ForwardKinematicsResult
    from calib.machine.kinematics import follow_path as follow_path
    from calib.machine.kinematics import forward_kinematics as forward_kinematics
    from calib.machine.kinematics import home_pose as home_pose
    from calib.machine.kinematics import indicator_positions as indicator_positions
    from calib.machine.kinematics import inverse_kinematics as inverse_kinematics
    from calib.machine.kinematics import leg_jacobian as leg_jacobian
    from calib.machine.kinematics import leg_lengths as leg_lengths
    from calib.machine.kinematics import point_positions as point_positions
    from calib.machine.kinematics import probe_position as probe_position
    from calib.machine.kinematics import within_stroke as within_stroke
    from calib.machine.legs import FKStatus as FKStatus
    from calib.machine.machine_file import MachineFileError as MachineFileError
    from calib.machine.machine_file import available_machines as available_machines
    from calib.machine.parameters import KINEMATIC_PARAMETERS as KINEMATIC_PARAMETERS
    from calib.machine.parameters import PARAMETER_NAMES as PARAMETER_NAMES
    from calib.machine.parameters import PROBE_PARAMETERS as PROBE_PARAMETERS
    from calib.machine.rotation import TWIST_COORDINATES as TWIST_COORDINATES
    from calib.machine.rotation import angles_from_matrix as angles_from_matrix
    from calib.machine.rotation import rotation_matrix as rotation_matrix
    from calib.setup.constraints import C1 as C1
    from calib.setup.constraints import C3 as C3
    from calib.setup.constraints import ConstraintOperator as ConstraintOperator

__version__ = "0.1.0"


#: Where each public name lives: loaded on first use, so ``import calib`` (and every ``hexcal`` call) pays only
#: for the modules a command uses — numba, scipy and matplotlib are not imported with the package.
_EXPORTS = {
    name: module
    for module, names in {
        "setup.constraints": "C1 C3 ConstraintOperator",
        "estimation.equations": "CalibrationEquations KinematicsError ObservationMatrix observable_jacobian "
        "observation_matrix pose_parameter_jacobian",
        "machine.parameters": "KINEMATIC_PARAMETERS PARAMETER_NAMES PROBE_PARAMETERS",
        "machine.geometry": "Geometry",
        "machine.machine_file": "MachineFileError available_machines",
        "machine.legs": "FKStatus",
        "machine.kinematics": "ForwardKinematicsResult follow_path forward_kinematics home_pose indicator_positions "
        "inverse_kinematics leg_jacobian leg_lengths point_positions probe_position within_stroke",
        "machine.rotation": "TWIST_COORDINATES angles_from_matrix rotation_matrix",
    }.items()
    for name in names.split()
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> object:
    """A public name (from its module, kept here) or a submodule (``calib.machine.kinematics``), loaded on first use."""
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value  # the next access is a plain attribute
        return value
    if not name.startswith("__") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
