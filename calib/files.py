"""Files a user keeps: written whole or not at all, never over an input, with the user's permissions.

Every output of hexcal goes through here:

- :func:`write_text_atomic` writes a file through a temporary file and a rename,
  so a reader never sees half of it; the file gets the permissions any other
  new file gets (``0666`` less the umask), not the temporary file's ``0600``.
- :func:`make_folder_atomic` does the same for a folder built in a staging
  directory.
- :func:`check_output` refuses, before anything is computed, an output that is
  one of the command's inputs, or that exists without ``--force``.
- :func:`csv_number` writes a number into a CSV file at its precision;
  :func:`json_text` writes JSON any reader parses (no ``NaN``: a number not known is ``null``).
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import tempfile
import threading
from collections.abc import Callable, Iterable
from pathlib import Path

from calib.errors import HexcalError

logger = logging.getLogger("hexcal")

_UMASK_LOCK = threading.Lock()


#: Significant digits of a float in a CSV file: a picometre at a metre, far below any
#: instrument's resolution, without the binary noise of repr (``1573.0000000000005``).
CSV_DIGITS = 12


def csv_number(value: object) -> object:
    """``value`` as a CSV file holds it: floats to :data:`CSV_DIGITS` significant digits, others unchanged."""
    if isinstance(value, float):
        return format(value, f".{CSV_DIGITS}g")
    return value


def json_safe(value: object) -> object:
    """``value`` as JSON holds it: numpy scalars and arrays as numbers and lists, non-finite floats as None."""
    if hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def json_number(value: object) -> float:
    """A number of a JSON file :func:`json_safe` wrote: ``null`` (a number not known, NaN when written) is NaN."""
    return math.nan if value is None else float(value)


def json_text(data: object, indent: int | None = 2) -> str:
    """``data`` as a JSON document (one line with ``indent=None``), ending in a newline; strict JSON."""
    return json.dumps(json_safe(data), indent=indent, allow_nan=False) + "\n"


class OutputError(HexcalError):
    """An output path that would overwrite an input or an existing file."""


def current_umask() -> int:
    """The process's umask (read by setting and restoring it, under a lock)."""
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file and a rename (no partial file on failure)."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename (no partial file on failure)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
            stream.flush()
            os.fchmod(stream.fileno(), 0o666 & ~current_umask())  # a new file's mode, not mkstemp's 0600
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def make_folder_atomic(folder: str | os.PathLike[str], fill: Callable[[Path], None]) -> Path:
    """Build a folder with ``fill(staging)`` next to ``folder``, then rename it into place.

    An existing ``folder`` is replaced only once the new one is complete; a
    failure leaves the old one (or nothing) in place.
    """
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}."))
    try:
        os.chmod(staging, 0o777 & ~current_umask())
        fill(staging)
        if folder.exists():
            retired = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.old."))
            os.replace(folder, retired / folder.name)
            os.replace(staging, folder)
            shutil.rmtree(retired, ignore_errors=True)
        else:
            os.replace(staging, folder)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return folder


_clashes_said: set[tuple[str, str]] = set()


def resolve_name(text: str | os.PathLike[str], embedded: Iterable[str], kind: str) -> Path | str:
    """What a machine, profile or set-up argument names, by one rule for all three.

    A name that is an existing *file* is that file; a folder is never one; otherwise
    an embedded name is the embedded ``kind``. Where a file and an embedded name
    clash (``./plate`` beside the embedded set-up ``plate``), the file is used and
    a warning says so (once per name).

    Returns
    -------
    Path or str
        The file, or the embedded name.

    Raises
    ------
    HexcalError
        Neither a file nor an embedded name (a folder says it is one).
    """
    names = list(embedded)
    path = Path(text)
    if path.is_file():
        if str(text) in names and (kind, str(text)) not in _clashes_said:
            _clashes_said.add((kind, str(text)))
            logger.warning(
                f"{text}: using the file {path.resolve()}, not the embedded {kind} of that name (write ./{text} or "
                "another file name to make it plain)"
            )
        return path
    if str(text) in names:
        return str(text)
    folder = " is a folder, not a" if path.is_dir() else ": no such"
    raise HexcalError(f"{text}{folder} {kind} file, and no embedded {kind} of that name (embedded: {', '.join(names)})")


def same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """True if two paths name the same file (or would, once created)."""
    a, b = Path(a), Path(b)
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    return a.resolve() == b.resolve()


def check_output(
    path: str | os.PathLike[str],
    *,
    option: str = "--out",
    inputs: Iterable[tuple[str, str | os.PathLike[str] | None]] = (),
    force: bool = False,
) -> Path:
    """Refuse an output file that is an input, or exists without ``force``; returns it as a Path.

    Parameters
    ----------
    path : path-like
        The output the command will write.
    option : str
        How the user named it (for the message).
    inputs : iterable of (option, path or None)
        The command's input files, by the option that gave them.
    force : bool
        Replace an existing output (never an input).

    Raises
    ------
    OutputError
    """
    path = Path(path)
    for name, given in inputs:
        if given is not None and Path(given).exists() and same_file(path, given):
            raise OutputError(f"{option} {path}: is the input {name} {given}; write the output to another file")
    if path.is_dir():
        raise OutputError(f"{option} {path}: is a folder; expected a file name")
    if path.exists() and not force:
        raise OutputError(f"{option} {path}: exists (use --force to replace it)")
    return path
