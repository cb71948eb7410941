"""hexcal calibration core: geometry, kinematics, constraint operators, calibration equations.

The core is the controller's side of a calibration: what a real controller
needs, from machine files to the measuring session, identification, reports
and the command line. It may import numpy, scipy, numba and (for plots,
lazily) matplotlib — never ``testbed``, MuJoCo or rerun, except the command
line's virtual-commands entry (:mod:`calib.cli.virtual`), inside its commands.
It drives a machine only through the hardware protocol.

Units: mm and rad. Poses x = (Ω_x, Ω_y, Ω_z [rad], P_x, P_y, P_z [mm]) of {P}
in {W} with R = Rz(Ω_z)·Ry(Ω_y)·Rx(Ω_x) (conventions §4).

Conventions are those of ``docs/conventions.md``, cited as *conventions §N*.
"""

from . import _startup  # noqa: F401  (first: Ctrl-C while the command line loads prints one line)
from .constraints import C1, C3, TWIST_COORDINATES, ConstraintOperator
from .equations import (
    CalibrationEquations,
    KinematicsError,
    ObservationMatrix,
    observable_jacobian,
    observation_matrix,
    pose_parameter_jacobian,
)
from .geometry import (
    KINEMATIC_PARAMETERS,
    PARAMETER_NAMES,
    PROBE_PARAMETERS,
    Geometry,
    MachineFileError,
    available_machines,
)
from .kinematics import (
    FKStatus,
    ForwardKinematicsResult,
    follow_path,
    forward_kinematics,
    home_pose,
    indicator_positions,
    inverse_kinematics,
    leg_jacobian,
    leg_lengths,
    point_positions,
    probe_position,
    within_stroke,
)
from .rotation import angles_from_matrix, rotation_matrix

__version__ = "0.1.0"

__all__ = [
    "C1",
    "C3",
    "KINEMATIC_PARAMETERS",
    "PARAMETER_NAMES",
    "PROBE_PARAMETERS",
    "TWIST_COORDINATES",
    "CalibrationEquations",
    "ConstraintOperator",
    "FKStatus",
    "ForwardKinematicsResult",
    "Geometry",
    "KinematicsError",
    "MachineFileError",
    "ObservationMatrix",
    "angles_from_matrix",
    "available_machines",
    "follow_path",
    "forward_kinematics",
    "home_pose",
    "indicator_positions",
    "inverse_kinematics",
    "leg_jacobian",
    "leg_lengths",
    "observable_jacobian",
    "observation_matrix",
    "point_positions",
    "pose_parameter_jacobian",
    "probe_position",
    "rotation_matrix",
    "within_stroke",
]
