"""The physics testbed: the virtual machine simulated in MuJoCo.

The legs are servoed to the set-points the backlash leaves them (position
actuators on the slides), the platform hangs on the six closed loops, and the
indicators read the true heights of the contact-ball sites over the table.
Stepping uses :func:`mujoco.rollout` (no Python per step) along the whole
path, then in short chunks until the machine has settled.
"""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import rollout

from calib import angles_from_matrix

from .machine import PATH_STEP, PathSamples, VirtualMachine
from .model import MM, ModelIndex, build_model

#: Settled: every slide within this of its set-point, m, …
SETTLE_POSITION = 1e-10
#: … and every joint speed below this, m/s or rad/s.
SETTLE_SPEED = 1e-7
#: Steps simulated between settle checks, and the longest settle, s.
SETTLE_CHUNK, MAX_SETTLE_TIME = 10, 1.0
_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


def pose_from_state(model: mujoco.MjModel, index: ModelIndex, qpos: np.ndarray) -> np.ndarray:
    """Platform poses (n, 6) in {W}, rad and mm, from qpos rows (n, nq)."""
    qpos = np.atleast_2d(qpos)
    address = index.platform_qpos
    R = np.empty((len(qpos), 9))
    for k, quat in enumerate(qpos[:, address + 3 : address + 7]):
        mujoco.mju_quat2Mat(R[k], quat)
    angles = angles_from_matrix(R.reshape(-1, 3, 3))
    return np.column_stack([angles, qpos[:, address : address + 3] / MM])


class PhysicsMachine(VirtualMachine):
    """A :class:`VirtualMachine` simulated by MuJoCo (the true geometry built from the MJCF template)."""

    kind = "physics"

    def __init__(self, *args, **kwargs) -> None:
        self.model = None
        super().__init__(*args, **kwargs)
        self.model = build_model(self.truth, self.options.gravity_compensation)
        if abs(self.model.opt.timestep - PATH_STEP) > 1e-15:
            raise ValueError(f"the scene's timestep {self.model.opt.timestep} s is not the path step {PATH_STEP} s")
        self.index = ModelIndex.of(self.model)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key("home").id)
        self.data.ctrl[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self.steps = 0
        self._place_table()
        self._settle()

    # ------------------------------------------------------------------ state
    def _state(self) -> np.ndarray:
        state = np.empty(mujoco.mj_stateSize(self.model, _STATE))
        mujoco.mj_getState(self.model, self.data, state, _STATE)
        return state

    def _qpos(self, states: np.ndarray) -> np.ndarray:
        return states[..., 1 : 1 + self.model.nq]

    def _qvel(self, states: np.ndarray) -> np.ndarray:
        return states[..., 1 + self.model.nq : 1 + self.model.nq + self.model.nv]

    def _rollout(self, control: np.ndarray) -> np.ndarray:
        states, _ = rollout.rollout(self.model, self.data, self._state(), control[None])
        states = states[0]
        mujoco.mj_setState(self.model, self.data, states[-1], _STATE)
        self.data.ctrl[:] = control[-1]
        mujoco.mj_forward(self.model, self.data)
        self.steps += len(control)
        return states

    def _settled(self, states: np.ndarray) -> bool:
        slides = self._qpos(states[-1])[self.index.slide_qpos]
        return bool(
            np.max(np.abs(slides - self.data.ctrl)) < SETTLE_POSITION
            and np.max(np.abs(self._qvel(states[-1]))) < SETTLE_SPEED
        )

    def _settle(self) -> tuple[bool, float]:
        hold = np.repeat(self.data.ctrl[None].copy(), SETTLE_CHUNK, axis=0)
        elapsed = 0.0
        while elapsed < MAX_SETTLE_TIME:
            states = self._rollout(hold)
            elapsed += SETTLE_CHUNK * PATH_STEP
            if self._settled(states):
                return True, elapsed
        return False, elapsed

    # ------------------------------------------------------------------ VirtualMachine
    def _run(self, samples: PathSamples) -> tuple[bool, float, np.ndarray]:
        states = self._rollout(samples.legs * MM)
        poses = (
            pose_from_state(self.model, self.index, self._qpos(states))
            if self.recorder is not None
            else np.zeros((0, 6))
        )
        settled, elapsed = self._settle()
        return settled, elapsed, poses

    def _place_table(self) -> None:
        if self.model is not None:
            self.model.body_pos[self.index.table_body] = np.r_[self.table.centre, self.table.height] * MM
            mujoco.mj_forward(self.model, self.data)

    def pose(self) -> np.ndarray:
        return pose_from_state(self.model, self.index, self.data.qpos)[0]

    def loop_error(self) -> float:
        """Largest gap between a piston tip and its platform joint, mm (loop closure)."""
        tips = self.data.site_xpos[self.index.tip_sites]
        joints = self.data.site_xpos[self.index.platform_sites]
        return float(np.max(np.linalg.norm(tips - joints, axis=1)) / MM)

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings raised so far (name → count)."""
        return mujoco_warnings(self.data)


def mujoco_warnings(data: mujoco.MjData) -> dict[str, int]:
    """Warnings MuJoCo raised on ``data`` (name → count)."""
    found = {}
    for name, member in mujoco.mjtWarning.__members__.items():
        if name != "mjNWARNING" and data.warning[int(member)].number:
            found[name] = int(data.warning[int(member)].number)
    return found
