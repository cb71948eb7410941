"""hexcal testbed: the virtual PMC (MuJoCo machine, emulated servos, table and indicators).

The model files ship as ``testbed.mjcf`` (the repository's top-level ``mjcf/``).
"""
