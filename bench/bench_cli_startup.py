"""The command line's start-up: ``hexcal machine show pmc-design`` (wall, best of N), against a baseline commit.

Target (issue 25): ≤ 0.6 s wall on this 2-core machine (2.1 s on e1cae5a, which imported numba, scipy and every
command's modules before parsing). The baseline is the same command of another commit, run from a git worktree
with its code first on ``sys.path`` (``--baseline-tree``, default /tmp/hexcal-base, made with
``git worktree add /tmp/hexcal-base e1cae5a``; absent, a temporary worktree of ``--baseline`` is made and
removed). With ``--baseline none`` (or no git), the floor stands in: the interpreter importing numpy alone,
what any command pays. The runs alternate between the trees, so a change of load hits both; each tree's kernels
are compiled, and each command run once, before anything is timed. ``import calib``, ``hexcal --help`` and the
home pose alone (machine show's one kernel, run interpreted) are timed the same way, for where the time goes.

    python bench/bench_cli_startup.py                 # this tree against /tmp/hexcal-base (or e1cae5a)
    python bench/bench_cli_startup.py --runs 11
    python bench/bench_cli_startup.py --baseline none  # this tree against the interpreter's floor
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _baseline import ROOT, add_worktree, hexcal_script, load, remove_worktree

TARGET_S = 0.6
#: The interpreter with numpy alone: the start-up no command of hexcal goes below.
FLOOR = [sys.executable, "-c", "import numpy"]
#: The one kernel machine show runs, in a process that ends as the console script's does (the heap frozen).
HOME_POSE = "import gc; from calib import Geometry; Geometry.load('pmc-design').home_pose; gc.freeze()"


def commands() -> dict[str, list[str]]:
    hexcal = hexcal_script()
    return {
        "hexcal machine show pmc-design": [hexcal, "machine", "show", "pmc-design"],
        "hexcal --help": [hexcal, "--help"],
        'python -c "import calib"': [sys.executable, "-c", "import calib"],
        # what machine show cannot skip: numba, its CPU target and the one kernel the home pose runs
        "the home pose alone (solved interpreted, no numba)": [sys.executable, "-c", HOME_POSE],
    }


def wall(command: list[str], tree: Path, cwd: str) -> float:
    """Wall seconds of one run, with ``tree``'s code first on ``sys.path``."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    start = time.perf_counter()
    subprocess.run(command, cwd=cwd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def compile_kernels(tree: Path, cwd: str) -> None:
    warm = "import calib; calib.forward_kinematics(calib.Geometry.load('pmc-design'), [[0.0] * 6])"
    subprocess.run([sys.executable, "-c", warm], cwd=cwd, env={**os.environ, "PYTHONPATH": str(tree)}, check=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7, help="timed runs of each command per tree (best counts)")
    parser.add_argument("--baseline", default="e1cae5a", help="a commit to measure the same way, or 'none'")
    parser.add_argument("--baseline-tree", type=Path, default=Path("/tmp/hexcal-base"), help="its worktree")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:  # the working folder of every run: no tree's code from '.'
        made = None
        baseline: Path | None = None
        if args.baseline != "none":
            if (args.baseline_tree / "calib" / "__init__.py").exists():
                baseline = args.baseline_tree
            else:
                baseline = made = add_worktree(args.baseline, scratch, "the interpreter's floor stands in")
        try:
            trees = {"this tree": ROOT, **({f"baseline {args.baseline} ({baseline})": baseline} if baseline else {})}
            for tree in trees.values():
                compile_kernels(tree, scratch)
            timed = commands()
            if baseline is None:
                timed["the floor: python -c 'import numpy' (no hexcal)"] = FLOOR
            before = load()
            for name, command in timed.items():
                for tree in trees.values():  # once untimed: the page cache and numba's index warm for both
                    wall(command, tree, scratch)
                times: dict[str, list[float]] = {label: [] for label in trees}
                for _ in range(args.runs):
                    for label, tree in trees.items():
                        times[label].append(wall(command, tree, scratch))
                print(name)
                width = max(map(len, trees))
                for label, values in times.items():
                    best, median = min(values), statistics.median(values)
                    print(f"  {label:<{width}}  best {best:5.2f} s  median {median:5.2f} s  ({len(values)} runs)")
            print(f"load average before {before}; after {load()}")
        finally:
            remove_worktree(made)
    print(f"target: hexcal machine show pmc-design ≤ {TARGET_S} s wall (best of {args.runs}) on 2 cores")


if __name__ == "__main__":
    main()
