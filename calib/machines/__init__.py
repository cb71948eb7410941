"""The embedded machine files (``pmc-design``, ``pmc-paper-table2``): data for :mod:`calib.machine.geometry`."""
