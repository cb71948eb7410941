"""The test suite's wall time and its 15 slowest tests, against a baseline commit measured in the same run.

Targets (issue 25): the README's test command (ruff, then the whole suite) ≤ 2 minutes on this 2-core
machine with the package installed and the kernels compiled; the fast lane (``pytest -m "not slow"``)
≤ 60 s. The baseline is the same suite of another commit (``--baseline REV``, default e1cae5a), run
from a git worktree with its own code first on ``sys.path``, right after this tree's. Each suite computes
its designs itself (tests/conftest.py gives every session a private design cache); the numba kernels are
compiled before either is timed.

    python bench/bench_suite.py                       # this tree, then e1cae5a
    python bench/bench_suite.py --lane fast           # -m "not slow" only
    python bench/bench_suite.py --baseline none       # this tree alone
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _baseline import ROOT, add_worktree, load, remove_worktree

DURATION = re.compile(r"^\s*([\d.]+)s (call|setup|teardown)\s+(\S+)")


def compile_kernels(tree: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    warm = "import calib; calib.forward_kinematics(calib.Geometry.load('pmc-design'), [[0.0] * 6])"
    subprocess.run([sys.executable, "-c", warm], cwd=tree, env=env, check=True, capture_output=True)


def run_suite(tree: Path, lane: str) -> tuple[float, str, list[str]]:
    """(wall s, pytest's closing line, the 15 slowest entries) of the suite in ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--durations=15"]
    if "pytest-xdist" in (tree / "pyproject.toml").read_text(encoding="utf-8"):
        command += ["-n", "auto"]  # the README's test command, since issue 25 (a tree before it ran serially)
    if lane == "fast":
        command += ["-m", "not slow"]
    start = time.perf_counter()
    ruff = subprocess.run([str(Path(sys.executable).with_name("ruff")), "check", "."], cwd=tree, capture_output=True)
    done = subprocess.run(command, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    lines = done.stdout.splitlines()
    closing = next((line for line in reversed(lines) if " passed" in line or " failed" in line), "(no result)")
    slowest = [line.strip() for line in lines if DURATION.match(line)][:15]
    if ruff.returncode:
        closing += "  (ruff failed)"
    return wall, closing, slowest


def report(name: str, wall: float, closing: str, slowest: list[str], before: str) -> None:
    print(f"{name}: {wall:.0f} s wall (load average before {before}; after {load()})  {closing}")
    for line in slowest:
        print(f"    {line}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lane", choices=["all", "fast"], default="all")
    parser.add_argument("--baseline", default="e1cae5a", help="a commit to measure the same way, or 'none'")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        trees = [("this tree", ROOT)]
        worktree = None if args.baseline == "none" else add_worktree(args.baseline, scratch, "this tree alone")
        if worktree is not None:
            trees.append((f"baseline {args.baseline}", worktree))
        try:
            for name, tree in trees:
                compile_kernels(tree)
                before = load()
                report(name, *run_suite(tree, args.lane), before)
        finally:
            remove_worktree(worktree)
    target = 60 if args.lane == "fast" else 120
    print(f"target: ≤ {target} s on 2 cores")


if __name__ == "__main__":
    main()
