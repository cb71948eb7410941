"""The machine: what a hexapod is, before any calibration set-up touches it.

- :mod:`~calib.machine.rotation` — rotation matrices, pose coordinates (conventions §4);
- :mod:`~calib.machine.geometry` — :class:`Geometry`, the kinematic parameters and their names,
  machine files (TOML) and the embedded machines (:mod:`calib.machines`);
- :mod:`~calib.machine.kinematics` — inverse and forward kinematics, leg Jacobians; its compiled
  kernels (:mod:`~calib.machine._kernels`, numba on first use) and their interpreted twin
  (:mod:`~calib.machine._interpreted`);
- :mod:`~calib.machine.workspace` — the working volume within the leg stroke;
- :mod:`~calib.machine.linuxcnc` — the machine as LinuxCNC's genhexkins sees it (INI/HAL in and out).

Layer 1 of the core (``tests/test_project.py`` fixes the order): may import the base modules
(:mod:`calib.errors`, :mod:`calib.files`, :mod:`calib.defaults`, …), numpy, scipy and numba.
"""
