"""The kinematic twin: the virtual machine with analytic kinematics instead of physics.

Same leg drives, backlash, encoders, table and indicators as the physics
testbed; the platform's pose is the core's forward kinematics of the *true*
geometry, followed along the legs' path (:func:`calib.follow_path`), with the
true joints' geometry (:class:`~testbed.imperfections.JointGeometry`) where it
has any. Exact and fast: for studies where physics is not the question.
"""

from __future__ import annotations

import numpy as np

from calib import Geometry, follow_path
from calib.acquisition.hardware import MoveRefused

from .emulation import TableSurface
from .imperfections import Imperfections, JointGeometry
from .machine import PathSamples, VirtualMachine

#: Machine time the twin spends settling after a move, s (what the physics takes, roughly).
TWIN_SETTLE_TIME = 0.03
#: The joints' correction is iterated until it changes less than this, mm.
JOINT_TOLERANCE = 1e-9


class KinematicPlatform:
    """A platform that follows the true geometry's forward kinematics along the legs' path.

    With joints that are not points, the point-joint legs the core's kinematics
    solves for are the actuators plus the joints' correction, which depends on
    the pose: along a path it is the one at the pose before (it changes by a
    fraction of a µm over a move), and at the end of the path, where the
    machine stands and is read, it is iterated at its own pose to 1e-9 mm.
    """

    kind = "twin"

    def __init__(self, truth: Geometry, imperfections: Imperfections) -> None:
        self.truth = truth
        self.joints = imperfections.joints if imperfections.joints.active else None
        self.axes = JointGeometry.first_axes(truth) if self.joints is not None else None
        self._pose = np.array(truth.home_pose)

    def pose(self) -> np.ndarray:
        return self._pose.copy()

    def along(self, legs: np.ndarray, start: np.ndarray):
        """The true kinematics along actuator extensions (n, 6) from the pose ``start``: the point-joint legs (the
        actuators and the joints' correction at ``start``) and :func:`calib.follow_path`'s result for them."""
        targets = legs if self.joints is None else legs + self.joints.correction(self.truth, start, self.axes)
        return targets, follow_path(self.truth, targets, start)

    def _follow(self, legs: np.ndarray, start: np.ndarray) -> np.ndarray:
        """Poses along actuator extensions (n, 6) from ``start``; refused where the machine cannot assemble."""
        targets, result = self.along(legs, start)
        if not result.converged[-1]:
            raise self._refused(legs, result)
        if self.joints is not None:
            result.poses[-1] = self._stand(legs[-1], result.poses[-1], targets[-1])
        return result.poses

    def _stand(self, leg: np.ndarray, pose: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Where the machine stands at actuator extensions ``leg``: the joints' correction at its own pose."""
        for _ in range(4):
            refined = leg + self.joints.correction(self.truth, pose, self.axes)
            if np.max(np.abs(refined - target)) < JOINT_TOLERANCE:
                break
            target = refined
            result = follow_path(self.truth, target[None], pose)
            if not result.success:
                raise self._refused(leg[None], result)
            pose = result.poses[-1]
        return pose

    @staticmethod
    def _refused(legs: np.ndarray, result) -> MoveRefused:
        failed = int(np.argmin(result.converged))
        return MoveRefused(
            "move refused: the machine cannot assemble at leg extensions "
            f"{np.round(legs[failed], 4).tolist()} mm along the path ({result.message}); "
            "nothing beyond that point was reached"
        )

    def run(self, samples: PathSamples, recording: bool) -> tuple[bool, float, np.ndarray]:
        # Follow the path as the machine does (continuation over its samples, every
        # PATH_DECIMATION-th and every waypoint), so the pose stays on the branch
        # it moves along however long the move.
        picks = samples.kept()
        found = self._follow(samples.legs[picks], self._pose)
        self._pose = found[-1].copy()
        return True, TWIN_SETTLE_TIME, samples.at_kept(found) if recording else np.zeros((0, 6))

    def hold(self, legs: np.ndarray) -> None:
        self._pose = self._follow(np.asarray(legs, dtype=float)[None], self._pose)[-1].copy()

    def place_table(self, table: TableSurface) -> None:
        """Nothing to move: the table is only sensed."""

    def restart(self) -> None:
        self._pose = np.array(self.truth.home_pose)


class KinematicTwin(VirtualMachine):
    """A :class:`VirtualMachine` whose platform follows the true geometry's forward kinematics."""

    platform_type = KinematicPlatform
