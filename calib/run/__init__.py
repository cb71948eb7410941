"""A run: the procedure on a machine, the session, the run folder and what is written in it.

- :mod:`~calib.run.layout` — the run folder's layout: the name of every file a run keeps, once;
- :mod:`~calib.run.procedure` — the one measuring procedure through the hardware protocol, and the plate's steps in it;
- :mod:`~calib.run.setup_procedure` — a set-up's steps in it: the operator's, touch-offs onto each reference;
- :mod:`~calib.run.resume` — a stopped run's state: the rows and skips its earlier sessions left;
- :mod:`~calib.run.plan` — what a session measures: a plate's design or a set-up's, behind one interface;
- :mod:`~calib.run.folder` — the run folder's lifecycle (created once checked, replaced once measured);
- :mod:`~calib.run.statement` — the accuracy statement as a run records it, and its truth, typed;
- :mod:`~calib.run.record` — :class:`RunRecord`, written as ``summary.json``, and the files beside it;
- :mod:`~calib.run.contents` — :class:`RunContents`, a run folder read back (what a report is made of);
- :mod:`~calib.run.figures` — the report's figures, each a PNG drawn from a run folder's contents;
- :mod:`~calib.run.advice` — what to do after a run: its next steps, each with the command for its folder;
- :mod:`~calib.run.report` — the report (``report.md``), rebuilt from a run folder;
- :mod:`~calib.run.session` — the one measuring session of every calibration, on any machine, and its run folder.

Layer 7: may import :mod:`calib.checks` and every layer below it; only :mod:`calib.cli` above it.
"""
