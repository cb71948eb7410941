"""The parameter vector ρ's names: which coordinate of a machine each one names, and in what order.

ρ has 36 kinematic entries and the probe ball's 3 (conventions §3)::

    q_off1..q_off6, B2x, B2y, B2z, ..., B6z, P2x, P3x, P3y, P3z, ..., P5z,
    P6x, P6y, W_B1x, W_B1y, W_B1z, PEx, PEy, PEz

The platform joints' zeros are those of the canonical {P}, which the machine's frame joints define (P2 and P6
by default); with shared joints tied, a follower joint's coordinates are its leader's and have no names.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np

from calib.errors import HexcalError

N_LEGS = 6

#: The platform joints that define {P} by default (0-based): X_P from P1 toward P2, P6 in the X_P–Y_P plane.
DEFAULT_FRAME_JOINTS = (1, 5)

# (name, field, flat index into the field's array) of every coordinate a parameter can name
_SLOTS: list[tuple[str, str, int]] = []
_SLOTS += [(f"q_off{i + 1}", "leg_offsets", i) for i in range(N_LEGS)]
_SLOTS += [(f"B{i + 1}{a}", "base_joints", 3 * i + k) for i in range(1, 6) for k, a in enumerate("xyz")]
_SLOTS += [(f"P{i + 1}{a}", "platform_joints", 3 * i + k) for i in range(6) for k, a in enumerate("xyz")]
_SLOTS += [(f"W_B1{a}", "base_origin", k) for k, a in enumerate("xyz")]
_SLOTS += [(f"PE{a}", "probe_ball", k) for k, a in enumerate("xyz")]
#: Every name a parameter can have (the platform's coordinates all: which are the frame's zeros depends on
#: the machine's frame joints), in a fixed order.
ALL_PARAMETER_NAMES: tuple[str, ...] = tuple(name for name, _, _ in _SLOTS)
#: Where each name of :data:`ALL_PARAMETER_NAMES` lives: the :class:`~calib.machine.geometry.Geometry` field and the
#: flat index into its array.
PARAMETER_SLOTS: dict[str, tuple[str, int]] = {name: (field, index) for name, field, index in _SLOTS}


@functools.cache
def parameter_names_for(frame_joints: tuple[int, int] = DEFAULT_FRAME_JOINTS) -> tuple[str, ...]:
    """The 39 parameter names of a machine whose {P} is defined by P1 and the joints ``frame_joints``
    (0-based: X_P toward the first, the second in the X_P–Y_P plane): their zeros left out."""
    toward, plane = frame_joints
    zeros = {"P1x", "P1y", "P1z", f"P{toward + 1}y", f"P{toward + 1}z", f"P{plane + 1}z"}
    return tuple(name for name in ALL_PARAMETER_NAMES if name not in zeros)


#: Names of the 39 parameters of a machine with the default frame joints, in the order of ρ (the first 36 are
#: the kinematic ones).
PARAMETER_NAMES: tuple[str, ...] = parameter_names_for()
#: The 36 kinematic parameters (conventions §3), without the probe ball.
KINEMATIC_PARAMETERS: tuple[str, ...] = PARAMETER_NAMES[:36]
#: The probe ball's position in {P}: parameters only under the single-indicator set-up (C1).
PROBE_PARAMETERS: tuple[str, ...] = PARAMETER_NAMES[36:]

_INDEX_OF = {name: k for k, name in enumerate(ALL_PARAMETER_NAMES)}


def parameter_index(names: Sequence[str]) -> np.ndarray:
    """Indices of parameter ``names`` in :data:`ALL_PARAMETER_NAMES`.

    Raises
    ------
    ValueError
        If a name is unknown.
    """
    unknown = [name for name in names if name not in _INDEX_OF]
    if unknown:
        raise HexcalError(
            f"unknown parameter name(s) {unknown}; expected names from {PARAMETER_NAMES[0]}, "
            f"{PARAMETER_NAMES[1]}, …, {PARAMETER_NAMES[-1]}"
        )
    return np.array([_INDEX_OF[name] for name in names], dtype=int)


@functools.cache
def _tied_names_cached(names: tuple[str, ...], base: tuple, platform: tuple) -> tuple[str, ...]:
    out = set(names)
    for letter, follows in (("B", dict(base)), ("P", dict(platform))):
        for follower, leader in follows.items():
            for axis in "xyz":
                # a group is one point: a coordinate is free only where every member's is (a frame joint's zero
                # holds for the whole group), and only the leader names it
                if f"{letter}{follower + 1}{axis}" not in names:
                    out.discard(f"{letter}{leader + 1}{axis}")
                out.discard(f"{letter}{follower + 1}{axis}")
    return tuple(n for n in names if n in out)


def tied_parameter_names(names: tuple[str, ...], base: dict[int, int], platform: dict[int, int]) -> tuple[str, ...]:
    """``names`` of a machine with shared joints tied: ``base`` and ``platform`` map each follower joint (0-based)
    to the joint it follows (see :attr:`~calib.machine.geometry.Geometry.parameter_names`)."""
    return _tied_names_cached(names, tuple(sorted(base.items())), tuple(sorted(platform.items())))
