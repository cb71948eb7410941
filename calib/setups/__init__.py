"""The embedded set-ups, as set-up files (conventions §19): :data:`calib.setup.references.SETUPS` reads them.

Copy one to start a set-up of your own: ``plate.toml`` is the paper's plate under the probe.
"""
