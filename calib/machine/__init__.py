"""The machine: what a hexapod is, before any calibration set-up touches it.

- :mod:`~calib.machine.rotation` — rotation matrices, pose coordinates (conventions §4);
- :mod:`~calib.machine.parameters` — the parameter vector's names, their order and the coordinates they name;
- :mod:`~calib.machine.machine_file` — machine files (TOML) read with every problem named and written, the checks
  and canonical frames of their joints, the embedded machines (:mod:`calib.machines`);
- :mod:`~calib.machine.legs` — the legs on plain arrays: leg vectors, the home pose, leg Jacobians, the forward
  kinematics' settings and status codes (what :class:`~calib.machine.geometry.Geometry` needs of the kinematics);
- :mod:`~calib.machine.geometry` — :class:`Geometry`, one machine's joints and frames, its parameter vector, shared
  joints;
- :mod:`~calib.machine.kinematics` — inverse and forward kinematics, leg Jacobians of a Geometry; its compiled
  kernels (:mod:`~calib.machine._kernels`, numba on first use) and their interpreted twin
  (:mod:`~calib.machine._interpreted`);
- :mod:`~calib.machine.workspace` — the working volume within the leg stroke;
- :mod:`~calib.machine.screws` — what a controller compensates of each leg's ball screw: its lead and periodic error;
- :mod:`~calib.machine.statics` — the payload's weight on the legs: each leg's force and how far it gives;
- :mod:`~calib.machine.linuxcnc` — the machine as LinuxCNC's genhexkins sees it (INI/HAL in and out).

Layer 1 of the core (``tests/test_project.py`` fixes the order): may import the base modules
(:mod:`calib.errors`, :mod:`calib.files`, :mod:`calib.defaults`, …), numpy, scipy and numba.
"""
