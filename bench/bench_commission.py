"""`hexcal commission`, warm: each phase and the share after the measurement, against a baseline commit.

Targets (issue 25, this 2-core machine): the default run (physics, with recording) ≤ 15 s wall warm with at
most 30 % of it after the measurement — or, if the physics measurement alone leaves less than that, everything
after it ≤ 4.5 s; ``--twin --no-recording`` ≤ 6 s wall warm. "Before" is the start-up, the design, the
machine's set-up and the simulation (the procedure); "after" is the identification, the validation line, the
evaluation (the volume check; on e1cae5a also the approach comparison), the ballbar and the report.

Each case runs once untimed per tree (the design cache, numba's and the page cache warm for both; both use
the user's design cache, ``HEXCAL_CACHE`` or its default, so they read the same designs), then once timed per
tree. The baseline is the same command of another commit, run from a git worktree with its code first on
``sys.path`` (``--baseline-tree``, default /tmp/commission-base, made with ``git worktree add
/tmp/commission-base e1cae5a``; absent, a temporary worktree of ``--baseline`` is made and removed). The load
average is printed beside every figure, and each run's CPU time (less sensitive than its wall to what else runs
on the machine). Then, on this tree: the identification alone (exact Jacobian against ``least_squares``' 2-point
one, target ≤ 2 s), the default run's peak memory (≤ 1.5 GB), and ``--setup plate+square`` end to end (≤ 90 s;
``--no-setup`` skips it).

    python bench/bench_commission.py
    python bench/bench_commission.py --baseline none --no-setup
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from _baseline import ROOT, add_worktree, hexcal_script, load, remove_worktree

DEFAULT, TWIN = "hexcal commission (defaults: physics, with recording)", "hexcal commission --twin --no-recording"
CASES = {DEFAULT: [], TWIN: ["--twin", "--no-recording"]}
TARGET_S = {DEFAULT: 15.0, TWIN: 6.0}
AFTER_SHARE, AFTER_S = 0.30, 4.5
BEFORE = ("start-up", "design", "set-up", "simulation")
AFTER = ("identification", "validation", "evaluation", "ballbar", "report")


def run(tree: Path, arguments: list[str], out: Path) -> tuple[float, float, float]:
    """One ``hexcal commission`` into ``out`` with ``tree``'s code: (wall s, CPU s, peak resident MB).

    Both trees use the user's design cache (``HEXCAL_CACHE`` or its default): warm, the design is read.
    """
    shutil.rmtree(out, ignore_errors=True)
    env = {**os.environ, "PYTHONPATH": str(tree)}
    started = time.perf_counter()
    child = subprocess.Popen(
        [hexcal_script(), "commission", "--seed", "0", *arguments, "--out", str(out)],
        cwd=out.parent,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - started
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode not in (0, 1):  # 1: a refused fit is still a timed run
        raise SystemExit(f"hexcal commission {' '.join(arguments)} failed ({child.returncode}) with {tree}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024


def phases(out: Path, wall: float) -> dict[str, float]:
    """The run's phases (``summary.json``'s ``wall_split_s``), its start-up and the set-up no phase times."""
    summary = json.loads((out / "summary.json").read_text())
    split = {name: float(seconds) for name, seconds in summary["wall_split_s"].items()}
    timed = sum(split.values())
    split["start-up"] = wall - float(summary["wall_s"])  # the interpreter, the imports, the parser
    split["set-up"] = float(summary["wall_s"]) - timed  # between the phases: the truth, the machine, the files
    return split


def line(label: str, wall: float, cpu: float, split: dict[str, float], loadavg: str) -> str:
    before = sum(split.get(name, 0.0) for name in BEFORE)
    after = sum(split.get(name, 0.0) for name in AFTER)
    parts = " + ".join(f"{name} {split.get(name, 0.0):.1f}" for name in BEFORE)
    rest = " + ".join(f"{name} {split.get(name, 0.0):.1f}" for name in AFTER)
    return (
        f"  {label}: {wall:.1f} s wall, {cpu:.1f} s CPU (load {loadavg})\n"
        f"      before the measurement's end {before:.1f} s: {parts}\n"
        f"      after it {after:.1f} s = {after / wall:.0%}: {rest}"
    )


def verdict(case: str, wall: float, split: dict[str, float]) -> str:
    after = sum(split.get(name, 0.0) for name in AFTER)
    target = TARGET_S[case]
    if case == DEFAULT:
        room = target * (1.0 - AFTER_SHARE)
        if sum(split.get(name, 0.0) for name in BEFORE) > room:  # the physics alone leaves less: after ≤ 4.5 s
            return f"  target: everything after the measurement ≤ {AFTER_S} s: {after:.1f} s"
        return f"  target: ≤ {target:g} s with ≤ {AFTER_SHARE:.0%} after: {wall:.1f} s, {after / wall:.0%} after"
    return f"  target: ≤ {target:g} s: {wall:.1f} s"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="e1cae5a", help="a commit to measure the same way, or 'none'")
    parser.add_argument("--baseline-tree", type=Path, default=Path("/tmp/commission-base"), help="its worktree")
    parser.add_argument("--no-setup", action="store_true", help="skip the --setup plate+square run")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        made, baseline = None, None
        if args.baseline != "none":
            if (args.baseline_tree / "calib" / "__init__.py").exists():
                baseline = args.baseline_tree
            else:
                baseline = made = add_worktree(args.baseline, scratch, "this tree alone")
        trees = {"this tree": ROOT, **({f"baseline {args.baseline}": baseline} if baseline else {})}
        peak = 0.0
        try:
            for case, arguments in CASES.items():
                for tree in trees.values():  # untimed: designs cached, kernels compiled, pages warm
                    run(tree, arguments, Path(scratch) / "warm")
                print(case)
                for index, (label, tree) in enumerate(trees.items()):
                    out = Path(scratch) / f"run-{index}"
                    loadavg = load()
                    wall, cpu, memory = run(tree, arguments, out)
                    split = phases(out, wall)
                    print(line(label, wall, cpu, split, loadavg))
                    if label == "this tree":
                        current = (wall, split)
                        if not arguments:
                            peak, default_run = memory, Path(scratch) / "default"
                            shutil.rmtree(default_run, ignore_errors=True)
                            shutil.copytree(out, default_run)
                print(verdict(case, *current))
        finally:
            if made is not None:
                remove_worktree(made)
        _identification(default_run)
        print(f"  peak memory of the default run: {peak:.0f} MB (target ≤ 1500 MB)")
        if not args.no_setup:
            _setup(Path(scratch), current_default=default_run)
    print(f"load average at the end: {load()}")


def _identification(folder: Path) -> None:
    from calib import Geometry
    from calib.acquisition.measurements import read_measurements
    from calib.estimation.identification import identify

    model = Geometry.load(folder / "design" / "machine.toml")
    data = read_measurements(folder / "measurements.csv")
    exact = identify(model, data)
    numeric = identify(model, data, jacobian="2-point")
    print(
        f"identification of the default run, exact Jacobian: {exact.wall:.3f} s, {exact.nfev} evaluations, "
        f"{exact.status} (target ≤ 2 s); least_squares with a 2-point Jacobian: {numeric.wall:.3f} s, "
        f"{numeric.nfev} evaluations → {numeric.wall / exact.wall:.0f}× slower"
    )


def _setup(scratch: Path, current_default: Path) -> None:
    out = scratch / "setup"
    loadavg = load()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HEXCAL_CACHE": str(scratch / "cache")}  # its design computed
    started = time.perf_counter()
    subprocess.run(
        [hexcal_script(), "commission", "--setup", "plate+square", "--out", str(out)],
        cwd=scratch,
        env=env,
        check=False,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    wall = time.perf_counter() - started
    summary = json.loads((out / "summary.json").read_text())
    accuracy = summary["accuracy"]
    default = json.loads((current_default / "summary.json").read_text())
    print(
        f"hexcal commission --setup plate+square (physics, its mixed design computed): {wall:.1f} s wall "
        f"(load {loadavg}; target ≤ 90 s; the default run above: {default['wall_s']:.1f} s in the run); "
        f"{summary['status']}, {summary['configurations_accepted']} of {summary['configurations_planned']} "
        f"configurations, predicted {accuracy['predicted']['max_um']:.1f} µm, true {accuracy['true']['max_um']:.1f} µm"
    )


if __name__ == "__main__":
    main()
