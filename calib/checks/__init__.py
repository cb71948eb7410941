"""Checks a user runs on a calibrated machine.

- :mod:`~calib.checks.validation` — the validation line (the paper's Fig. 10) and workspace moves;
- :mod:`~calib.checks.ballbar` — circular tests (ISO 230-4): traces, their evaluation, predicted traces;
- :mod:`~calib.checks.ballbar_plan` — circles where the statement is least sure, their bands, the verdict.

Layer 6: may import :mod:`calib.design` and every layer below it.
"""
