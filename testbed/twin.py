"""The kinematic twin: the virtual machine with analytic kinematics instead of physics.

Same leg drives, backlash, encoders, table and indicators as the physics
testbed; the platform's pose is the core's forward kinematics of the *true*
geometry at the true leg lengths. Exact and fast: for studies where physics
is not the question.
"""

from __future__ import annotations

import numpy as np

from calib import forward_kinematics

from .machine import PathSamples, VirtualMachine

#: Path samples whose poses the twin computes for a recording (every n-th; the recording's decimation).
PATH_DECIMATION = 10

#: Machine time the twin spends settling after a move, s (what the physics takes, roughly).
TWIN_SETTLE_TIME = 0.03


class KinematicTwin(VirtualMachine):
    """A :class:`VirtualMachine` whose platform follows the true geometry's forward kinematics."""

    kind = "twin"

    def __init__(self, *args, **kwargs) -> None:
        self._pose = None
        super().__init__(*args, **kwargs)
        self._pose = np.array(self.truth.home_pose)

    def pose(self) -> np.ndarray:
        return self._pose.copy()

    def _solve(self, legs: np.ndarray, guess: np.ndarray) -> np.ndarray:
        result = forward_kinematics(self.truth, legs, guess=guess, check_stroke=False)
        if not result.success:
            raise RuntimeError(f"kinematic twin: the true machine does not assemble ({result.message})")
        return result.poses

    def _run(self, samples: PathSamples) -> tuple[bool, float, np.ndarray]:
        poses = np.zeros((0, 6))
        if self.recorder is not None:
            picks = np.unique(np.r_[np.arange(0, len(samples.legs), PATH_DECIMATION), samples.segment_ends])
            poses = np.full((len(samples.legs), 6), np.nan)
            poses[picks] = self._solve(samples.legs[picks], self._pose)
        self._pose = self._solve(samples.legs[-1], self._pose)
        return True, TWIN_SETTLE_TIME, poses
