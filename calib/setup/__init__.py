"""The calibration set-up: what is mounted on the machine and how its readings may be wrong.

- :mod:`~calib.setup.constraints` — constraint operators C1 and C3 (conventions §5);
- :mod:`~calib.setup.planes` — the sensing set-up and the constraint planes;
- :mod:`~calib.setup.references` — references (plate, square, length standards), their
  certificates, mountings, set-up files and the embedded set-ups;
- :mod:`~calib.setup.budget` — the error model: what limits the equations and how.

Layer 2: may import :mod:`calib.machine` and the base modules.
"""
