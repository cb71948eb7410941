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


class _NumbaAsPython(types.ModuleType):
    """What the kernels' source uses of numba, doing nothing: ``njit`` leaves a function as it is."""

    def __init__(self) -> None:
        super().__init__("numba")
        self.prange = range

    @staticmethod
    def njit(*args, **options):
        if args and callable(args[0]):
            return args[0]
        return lambda function: function

    @staticmethod
    def get_num_threads() -> int:
        return 1


@functools.cache
def _namespace() -> dict:
    spec = importlib.util.find_spec("calib.machine._kernels")
    source = spec.loader.get_source(spec.name)
    stub = _NumbaAsPython()

    def importing(name, *args, **kwargs):
        return stub if name == "numba" else builtins.__import__(name, *args, **kwargs)

    namespace = {
        "__name__": "calib.machine._kernels(interpreted)",
        "__file__": spec.origin,
        "__builtins__": {**vars(builtins), "__import__": importing},
    }
    exec(compile(source, spec.origin, "exec"), namespace)
    return namespace


def kernel(name: str) -> types.FunctionType:
    """The kernel ``name`` of :mod:`calib.machine._kernels`, and every kernel it calls, as interpreted Python."""
    return _namespace()[name]
