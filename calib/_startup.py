"""Ctrl-C while the ``hexcal`` command is still loading: one line, not a traceback.

:func:`calib.cli.main` handles interrupts once it runs; before that, Python is
still importing the command line, and an uncaught ``KeyboardInterrupt`` would
print its traceback. Only the ``hexcal`` console
script gets this hook: a program that imports ``calib`` keeps its own.
"""

from __future__ import annotations

import os
import sys


def _quiet_interrupt(kind, value, traceback) -> None:
    if issubclass(kind, KeyboardInterrupt):
        print("hexcal: interrupted", file=sys.stderr)
    else:
        sys.__excepthook__(kind, value, traceback)


def install() -> None:
    """Install the hook when this process is the ``hexcal`` console script (and no other hook is installed)."""
    if sys.argv and os.path.basename(sys.argv[0]) == "hexcal" and sys.excepthook is sys.__excepthook__:
        sys.excepthook = _quiet_interrupt


install()
