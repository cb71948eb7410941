"""Where a value comes from, when it can come from several places: one rule for all of hexcal.

A value of a run (the constraint, the seed, a sensing figure, …) may be given
by a command-line option, by a file the user gave (a design folder, a resumed
run's ``settings.json``, later a set-up or a profile), or not at all:

1. an option the user typed beats a file the user gave, which beats the
   embedded default;
2. two files the user gave that disagree are an error naming both;
3. a file that records a *fact* (``binding``: a design says what it holds, a
   resumed run says what it ran) cannot be overridden: an option that
   contradicts it is an error naming both.

Equal values never conflict.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence

from calib.errors import HexcalError


@dataclasses.dataclass(frozen=True)
class Given:
    """A value and where it came from (``source``: ``"--seed"``, ``"runs/x/settings.json"``)."""

    value: object
    source: str
    binding: bool = False


class ConflictError(HexcalError):
    """Two sources the user gave disagree about a value."""


def resolve(name: str, default: object, option: Given | None = None, files: Sequence[Given] = ()) -> object:
    """The value of ``name`` by the rule above.

    Raises
    ------
    ConflictError
        Naming the value and both sources.
    """
    files = [f for f in files if f is not None]
    for first, second in itertools.combinations(files, 2):
        if first.value != second.value:
            raise ConflictError(
                f"{name}: {first.source} says {first.value!r}, {second.source} says {second.value!r}; make them agree"
            )
    if option is not None:
        for file in files:
            if file.binding and file.value != option.value:
                raise ConflictError(
                    f"{option.source} {option.value!r} against {file.value!r} in {file.source}: {name} is what "
                    f"{file.source} holds; drop the option or use another file"
                )
        return option.value
    return files[0].value if files else default


def resolve_many(entries: dict[str, tuple[object, Given | None, Sequence[Given]]]) -> dict[str, object]:
    """:func:`resolve` for several values at once; every conflict is named in one error (one line each)."""
    values, conflicts = {}, []
    for name, (default, option, files) in entries.items():
        try:
            values[name] = resolve(name, default, option, files)
        except ConflictError as error:
            conflicts.append(str(error))
    if conflicts:
        raise ConflictError("\n".join(conflicts))
    return values
