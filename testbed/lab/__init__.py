"""The virtual lab: what one does with the virtual machine that one cannot do with a real one.

- :mod:`~testbed.lab.commission` — a virtual commissioning run, over the plate or a set-up (the
  controller's session of :mod:`calib.run.session` on the virtual PMC, and its truth);
- :mod:`~testbed.lab.declaration` — what a virtual run declares of its machine: its profile's class;
- :mod:`~testbed.lab.at_use` — the truth at use: the calibrated model commanding the true machine as a part meets it;
- :mod:`~testbed.lab.evaluation` — a calibration against the truth;
- :mod:`~testbed.lab.study_factors` — what a Monte Carlo study is: its factors, cells and seeds;
- :mod:`~testbed.lab.study` — a study's many seeded runs (process pool or Dask) and its folder;
- :mod:`~testbed.lab.study_summary` — a study's per-cell statistics, results tables and plots;
- :mod:`~testbed.lab.replay` — a run's rerun recording, in the viewer or summarised.

May import the calibration core (:mod:`calib`), the testbed, and the lab's own
libraries (Dask, rerun, matplotlib), lazily where they are heavy.
"""
