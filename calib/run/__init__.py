"""A run: the procedure on a machine, the session, the run folder and what is written in it.

- :mod:`~calib.run.procedure` — the measuring procedure through the hardware protocol;
- :mod:`~calib.run.folder` — the run folder's lifecycle (created once checked, replaced once measured);
- :mod:`~calib.run.record` — :class:`RunRecord`, written as ``summary.json``;
- :mod:`~calib.run.session` — a measuring session on any machine, and the run folder it fills;
- :mod:`~calib.run.report` — the report and its figures, rebuilt from a run folder.

Layer 7: may import :mod:`calib.checks` and every layer below it; only :mod:`calib.cli` above it.
"""
