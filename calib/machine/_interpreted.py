"""The compiled kernels' own Python source, run by the interpreter: for one-off calls, without numba.

Loading numba and a compiled kernel costs a process ~0.5–0.7 s; a command that needs one small result (a
machine's home pose, for ``hexcal machine show``) and nothing else compiled would spend most of its time there.
:func:`kernel` runs the source of :mod:`calib.machine._kernels` with numba's decorators as the identity, ``prange`` as
``range``: the same operations in the same order, so the same bits (``tests/test_kernels.py``), at interpreter
speed.
"""

from __future__ import annotations

import builtins
import functools
import importlib.util
import types


def _njit(*args, **options):
    """numba's ``njit`` as the identity: a function, decorated with options or without, is left as it is."""
    if args and callable(args[0]):
        return args[0]
    return lambda function: function


@functools.cache
def _namespace() -> dict:
    spec = importlib.util.find_spec("calib.machine._kernels")
    # what the kernels' source uses of numba, doing nothing
    stub = types.SimpleNamespace(njit=_njit, prange=range, get_num_threads=lambda: 1)

    def importing(name, *args, **kwargs):
        return stub if name == "numba" else builtins.__import__(name, *args, **kwargs)

    namespace = {
        "__name__": "calib.machine._kernels(interpreted)",
        "__file__": spec.origin,
        "__builtins__": {**vars(builtins), "__import__": importing},
    }
    exec(compile(spec.loader.get_source(spec.name), spec.origin, "exec"), namespace)
    return namespace


def kernel(name: str) -> types.FunctionType:
    """The kernel ``name`` of :mod:`calib.machine._kernels`, and every kernel it calls, as interpreted Python."""
    return _namespace()[name]
