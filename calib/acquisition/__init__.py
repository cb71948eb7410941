"""Acquisition: how a machine is driven and what is read from it.

- :mod:`~calib.acquisition.hardware` — the hardware protocol a real controller or the testbed implements;
- :mod:`~calib.acquisition.measurements` — measurement files, one row per accepted configuration;
- :mod:`~calib.acquisition.setup_measurements` — what was measured over a set-up, and its measurement file;
- :mod:`~calib.acquisition.driver` — the protocol over line-delimited JSON (stdin/stdout, TCP);
- :mod:`~calib.acquisition.manual` — the operator-in-the-loop driver at a terminal.

Layer 3: may import :mod:`calib.setup`, :mod:`calib.machine` and the base modules.
"""
