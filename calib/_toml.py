"""A small TOML writer for hexcal's own files (reading is :mod:`tomllib`).

It writes what hexcal's files hold — strings, numbers, booleans, arrays of
those (nested), tables and arrays of tables — compactly, one array per line,
floats in full (``repr``) so that reading back is exact.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence

import numpy as np


def value(item: object) -> str:
    """One TOML value."""
    if isinstance(item, bool | np.bool_):
        return "true" if item else "false"
    if isinstance(item, int | np.integer):
        return str(int(item))
    if isinstance(item, float | np.floating):
        return repr(float(item))  # TOML's nan, inf and -inf too
    if isinstance(item, str):
        return json.dumps(item, ensure_ascii=False)
    if isinstance(item, np.ndarray):
        return value(item.tolist())
    if isinstance(item, Sequence):
        return "[" + ", ".join(value(v) for v in item) + "]"
    if isinstance(item, Mapping):
        return "{" + ", ".join(f"{_key(k)} = {value(v)}" for k, v in item.items()) + "}"
    raise TypeError(f"cannot write {type(item).__name__} to TOML")


def _key(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() else json.dumps(key)


def _is_table_array(item: object) -> bool:
    return isinstance(item, list) and bool(item) and all(isinstance(v, Mapping) for v in item)


def dumps(data: Mapping[str, object], header: str = "") -> str:
    """A TOML document: scalars first, then tables, then arrays of tables."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    _write_table(lines, data, prefix="")
    return "\n".join(lines).rstrip() + "\n"


def _write_table(lines: list[str], data: Mapping[str, object], prefix: str) -> None:
    for key, item in data.items():
        if not isinstance(item, Mapping) and not _is_table_array(item):
            lines.append(f"{_key(key)} = {value(item)}")
    for key, item in data.items():
        name = f"{prefix}{_key(key)}"
        if isinstance(item, Mapping):
            lines.extend(["", f"[{name}]"])
            _write_table(lines, item, prefix=f"{name}.")
        elif _is_table_array(item):
            for entry in item:
                lines.extend(["", f"[[{name}]]"])
                _write_table(lines, entry, prefix=f"{name}.")
