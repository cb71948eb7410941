"""What the benches share: the load average, the ``hexcal`` script, a baseline commit in a git worktree."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load() -> str:
    """The load average (1, 5, 15 min), printed beside every figure."""
    return ", ".join(f"{v:.2f}" for v in os.getloadavg())


def hexcal_script() -> str:
    """The ``hexcal`` console script of this environment (it installs the Ctrl-C hook, as a user's call does)."""
    beside = Path(sys.executable).with_name("hexcal")
    return str(beside) if beside.exists() else shutil.which("hexcal") or "hexcal"


def add_worktree(revision: str, scratch: str, without: str) -> Path | None:
    """A git worktree of ``revision`` in ``scratch`` (:func:`remove_worktree` it after), or None — said with
    ``without``, what stands in — where it cannot be made."""
    path = Path(scratch) / "baseline"
    done = subprocess.run(
        ["git", "worktree", "add", "--detach", str(path), revision], cwd=ROOT, capture_output=True, text=True
    )
    if done.returncode:
        print(f"no baseline worktree of {revision} ({done.stderr.strip()}): {without}")
        return None
    return path


def remove_worktree(path: Path | None) -> None:
    if path is not None:
        subprocess.run(["git", "worktree", "remove", "--force", str(path)], cwd=ROOT, capture_output=True)
