"""Forward kinematics of 100 000 configurations vs a per-configuration scipy fsolve loop.

Target: ≥ 500× faster than the fsolve loop at equal accuracy; peak memory of the
100 000-configuration run ≤ 300 MB for the process.

The baseline is what a user would write: scipy.optimize.fsolve on the six leg
equations with its default finite-difference Jacobian, xtol=1e-12, started at
the home pose, one configuration at a time, with a lean numpy residual. It runs
on a subset (``--baseline``) and is scaled per configuration.

The machine may be shared: hexcal and the baseline are timed in alternation,
``--rounds`` times, and each keeps its best round; the load average is printed
before and after. Also printed: the time of a call with one configuration (the
per-call overhead, which such a call pays alone).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numba
import numpy as np
from scipy.optimize import fsolve

from calib import Geometry, forward_kinematics, inverse_kinematics, rotation_matrix
from calib.machine.workspace import sample_poses


def fsolve_loop(geometry: Geometry, dq: np.ndarray) -> np.ndarray:
    base = geometry.base_joints_world
    platform = geometry.platform_joints
    home = np.array(geometry.home_pose)
    poses = np.empty_like(dq)
    for c, target in enumerate(dq + geometry.leg_offsets):

        def residual(x: np.ndarray, target: np.ndarray = target) -> np.ndarray:
            legs = x[3:] + platform @ rotation_matrix(x[:3]).T - base
            return np.sqrt(np.einsum("ij,ij->i", legs, legs)) - target

        poses[c] = fsolve(residual, home, xtol=1e-12)
    return poses


def timed(function, *args):
    start = time.perf_counter()
    result = function(*args)
    return time.perf_counter() - start, result


def load_average() -> str:
    return ", ".join(f"{value:.2f}" for value in os.getloadavg())


def peak_memory_child(n: int) -> None:
    geometry = Geometry.load("pmc-design")
    dq = inverse_kinematics(geometry, sample_poses(geometry, n, rng=1))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    result = forward_kinematics(geometry, dq)
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"before_mb": before, "peak_mb": after, "success": result.success}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=100_000, help="configurations for hexcal")
    parser.add_argument("--baseline", type=int, default=1_000, help="configurations for fsolve")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds of hexcal and fsolve (best kept)")
    parser.add_argument("--memory-child", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory_child:
        peak_memory_child(args.memory_child)
        return

    load_before = load_average()
    geometry = Geometry.load("pmc-design")
    poses = sample_poses(geometry, args.n, rng=0)
    dq = inverse_kinematics(geometry, poses)
    forward_kinematics(geometry, dq[:100])  # compile / load the cached kernels
    subset = slice(0, args.baseline)
    ours, theirs = np.inf, np.inf
    for _ in range(args.rounds):
        seconds, result = timed(forward_kinematics, geometry, dq)
        ours = min(ours, seconds)
        seconds, baseline_poses = timed(fsolve_loop, geometry, dq[subset])
        theirs = min(theirs, seconds)
    assert result.success, result.message
    our_error = np.abs(result.poses - poses)
    their_error = np.abs(baseline_poses - poses[subset])
    single = [timed(forward_kinematics, geometry, dq[c : c + 1])[0] for c in range(200)]
    load_after = load_average()
    per_ours = ours / args.n
    per_theirs = theirs / args.baseline
    speedup = per_theirs / per_ours

    child = subprocess.run(
        [sys.executable, __file__, "--memory-child", str(args.n)],
        capture_output=True,
        text=True,
        check=True,
    )
    memory = json.loads(child.stdout)

    print(
        f"forward kinematics, pmc-design, {args.n} configurations spanning the stroke; best of {args.rounds}"
        f" alternating rounds; load average {load_before} before, {load_after} after"
    )
    print(
        f"  hexcal  batched Newton (numba, {numba.get_num_threads()} threads): {ours * 1e3:9.1f} ms"
        f"  = {per_ours * 1e6:8.3f} µs/config"
        f"   max error {our_error[:, 3:].max():.1e} mm, {our_error[:, :3].max():.1e} rad,"
        f" iterations ≤ {result.iterations.max()}"
    )
    print(
        f"  baseline fsolve loop ({args.baseline} configs): {theirs:7.2f} s"
        f"  = {per_theirs * 1e6:8.1f} µs/config"
        f"   max error {their_error[:, 3:].max():.1e} mm, {their_error[:, :3].max():.1e} rad"
    )
    print(f"  speed-up {speedup:.0f}×   (target ≥ 500×; fsolve for all {args.n}: ≈ {per_theirs * args.n:.0f} s)")
    best, median = min(single) * 1e6, np.median(single) * 1e6
    print(f"  one configuration per call: {best:.0f} µs best, {median:.0f} µs median of 200 calls")
    print(
        f"  peak memory of a process running the {args.n}-configuration FK: {memory['peak_mb']:.0f} MB"
        f" (after imports and sampling: {memory['before_mb']:.0f} MB; target ≤ 300 MB)"
    )


if __name__ == "__main__":
    main()
