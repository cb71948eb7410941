"""The physics testbed: the virtual machine simulated in MuJoCo.

The legs are servoed to the set-points the backlash leaves them (position
actuators on the slides), the platform hangs on the six closed loops, and the
indicators read the true heights of the contact-ball sites over the table.
Stepping uses :func:`mujoco.rollout` (no Python per step) along the path,
then in short chunks until the machine has settled. MuJoCo carries the platform
along the path at most :data:`PATH_STRIDE_MM` of leg per step: the machine reads
the platform at rest, which the stiff servo and loops reach from any such path
(the settle checks it to :data:`SETTLE_POSITION`), while the drives, the heat and
the recording's clock keep the path's real time.
"""

from __future__ import annotations

from collections import Counter

import mujoco
import numpy as np
from mujoco import rollout

from calib import Geometry, angles_from_matrix
from calib.acquisition.hardware import MoveRefused
from calib.errors import HexcalError

from .emulation import TableSurface
from .imperfections import Imperfections
from .machine import PATH_STEP, PathSamples, VirtualMachine
from .model import MM, ModelIndex, build_model
from .twin import KinematicPlatform

#: Settled: every slide within this of its set-point, m, …
SETTLE_POSITION = 1e-10
#: … and every joint speed below this, m/s or rad/s.
SETTLE_SPEED = 1e-7
#: Steps simulated between settle checks, and the longest settle, s.
SETTLE_CHUNK, MAX_SETTLE_TIME = 10, 1.0
#: Largest set-point step of any leg between two simulated steps along a path, mm (the path's own samples
#: step at most ``feed × PATH_STEP``, 0.1 mm at the default feed; a 10 mm step settles in 13–33 steps, NOTES.md).
PATH_STRIDE_MM = 1.0
#: … but the path's last samples, each simulated, so the machine arrives and settles as along the whole path: 100 ms,
#: a hundred time constants of the loaded servo (√(kp/m) ≈ 1000 rad/s, mjcf/pmc.xml); at 50 ms some settles ended a
#: check (10 ms) later than the whole path's.
PATH_TAIL = 100
#: A leg loop open by more than this after a move means the legs cannot close there, mm.
LOOP_LIMIT_MM = 1e-3
_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


def pose_from_state(model: mujoco.MjModel, index: ModelIndex, qpos: np.ndarray) -> np.ndarray:
    """Platform poses (n, 6) in {W}, rad and mm, from qpos rows (n, nq)."""
    qpos = np.atleast_2d(qpos)
    address = index.platform_qpos
    R = np.empty((len(qpos), 9))
    for k, quat in enumerate(qpos[:, address + 3 : address + 7]):
        mujoco.mju_quat2Mat(R[k], quat)
    return np.column_stack([angles_from_matrix(R.reshape(-1, 3, 3)), qpos[:, address : address + 3] / MM])


def strided_samples(
    start: np.ndarray, samples: PathSamples, stride: float = PATH_STRIDE_MM, tail: int = PATH_TAIL
) -> np.ndarray:
    """Indices of the path's samples MuJoCo steps through, increasing: the first after each ``stride`` mm of the
    largest leg's travel from ``start`` (6,) mm, every waypoint, each of the last ``tail`` and the last one."""
    if not stride > 0.0 or tail < 0:
        raise ValueError(f"strided_samples: expected stride > 0 mm and tail ≥ 0, got {stride} and {tail}")
    count = len(samples.legs)
    if count == 0:
        return np.zeros(0, dtype=int)
    travel = np.cumsum(np.max(np.abs(np.diff(np.vstack([start, samples.legs]), axis=0)), axis=1))
    crossings = np.searchsorted(travel, np.arange(stride, travel[-1], stride))
    return np.unique(np.r_[crossings, samples.segment_ends, np.arange(max(count - tail, 0), count), count - 1])


class PhysicsPlatform:
    """A platform simulated by MuJoCo: the true geometry built from the MJCF template, servoed legs."""

    kind = "physics"

    def __init__(self, truth: Geometry, imperfections: Imperfections) -> None:
        self.truth = truth
        # the servos hold their set-points with integral action when they carry the payload's weight
        self.integral = imperfections.compliance.gravity
        # the recording's poses along a path: the true kinematics, as the twin follows it, behind the set-points
        # by the position servos' lag (a ramp is followed kv/kp behind)
        self._kinematic = KinematicPlatform(truth, imperfections)
        self.model = build_model(truth, imperfections)
        check_stable_settings(self.model)
        self._lag = float(np.mean(-self.model.actuator_biasprm[:, 2] / self.model.actuator_gainprm[:, 0]))  # s
        self._warnings: Counter[str] = Counter()
        self.index = ModelIndex.of(self.model)
        self.data = mujoco.MjData(self.model)
        self._roller = rollout.Rollout(nthread=0)  # one for the machine's life, on the calling thread
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key("home").id)
        self.target = np.zeros(6)  # the slides' set-points, m: what the encoders are held at
        self.data.ctrl[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self.steps = 0
        self.settle()
        # at rest at home as made: restart() copies it back instead of building and settling the model again
        self._made = (mujoco.MjData(self.model), self.target.copy(), self.steps)
        mujoco.mj_copyData(self._made[0], self.model, self.data)

    # ------------------------------------------------------------------ state
    def state(self) -> np.ndarray:
        """MuJoCo's full physics state (time, qpos, qvel, …)."""
        state = np.empty(mujoco.mj_stateSize(self.model, _STATE))
        mujoco.mj_getState(self.model, self.data, state, _STATE)
        return state

    def _qpos(self, states: np.ndarray) -> np.ndarray:
        return states[..., 1 : 1 + self.model.nq]

    def _qvel(self, states: np.ndarray) -> np.ndarray:
        return states[..., 1 + self.model.nq : 1 + self.model.nq + self.model.nv]

    def _rollout(self, control: np.ndarray) -> np.ndarray:
        start = self.state()
        steps = len(control)
        states = np.empty((1, steps, len(start)))
        # mujoco.rollout's shape checks and per-call pool left out (the inputs are made right here): same steps
        self._roller.rollout(
            [self.model],
            [self.data],
            start[None],
            np.ascontiguousarray(control[None], dtype=float),
            skip_checks=True,
            nstep=steps,
            state=states,
            sensordata=np.empty((1, steps, self.model.nsensordata)),
        )
        states = states[0]
        # rollout clears data.warning on every call: keep the count, and stop at the first sign of
        # divergence (MuJoCo resets a diverged simulation to the model's default pose and time 0)
        self._warnings.update(mujoco_warnings(self.data))
        times = states[:, 0]
        expected = start[0] + PATH_STEP * np.arange(1, steps + 1)
        # not within half a step (NaN included): diverged
        if self._warnings or not np.max(np.abs(times - expected)) <= 0.5 * PATH_STEP:
            raise SimulationUnstable(
                f"the physics simulation of '{self.truth.name}' went unstable (MuJoCo warnings {dict(self._warnings)}, "
                f"time {times[-1]:.4f} s where {expected[-1]:.4f} s was due); its results cannot be used"
            )
        mujoco.mj_setState(self.model, self.data, states[-1], _STATE)
        self.data.ctrl[:] = control[-1]
        mujoco.mj_forward(self.model, self.data)
        self.steps += len(control)
        return states

    def settle(self) -> tuple[bool, float]:
        """Hold the set-points until the machine is at rest (or the longest settle passed).

        A position servo alone sits F/kp off its set-point under load; with the
        payload's weight on it, the integral action moves the command by what is
        left until the slide (the encoder's side) is where it was told.
        """
        elapsed = 0.0
        while elapsed < MAX_SETTLE_TIME:
            last = self._rollout(np.repeat(self.data.ctrl[None], SETTLE_CHUNK, axis=0))[-1]
            elapsed += SETTLE_CHUNK * PATH_STEP
            error = self.target - self._qpos(last)[self.index.slide_qpos]
            still = np.max(np.abs(self._qvel(last))) < SETTLE_SPEED
            if self.integral and still and np.max(np.abs(error)) > SETTLE_POSITION:
                self.data.ctrl[:] += error
            elif still and np.max(np.abs(error)) < SETTLE_POSITION:
                return True, elapsed
        return False, elapsed

    # ------------------------------------------------------------------ Platform
    def run(self, samples: PathSamples, recording: bool) -> tuple[bool, float, np.ndarray]:
        before, control, target, steps = self.state(), self.data.ctrl.copy(), self.target.copy(), self.steps
        simulated = strided_samples(self.target / MM, samples, PATH_STRIDE_MM, PATH_TAIL)
        # the integral action's part of the command, carried along
        states = self._rollout(samples.legs[simulated] * MM + (self.data.ctrl - self.target))
        self.target = samples.legs[-1] * MM
        poses = np.zeros((0, 6))
        if recording:  # the recording keeps every PATH_DECIMATION-th sample and every waypoint: only those are posed
            poses = samples.at_kept(self._recorded_poses(samples, simulated, states, before))
        settled, elapsed = self.settle()
        gap = self.loop_error()
        if gap > LOOP_LIMIT_MM:  # the legs do not close on the platform there: a real machine would jam
            mujoco.mj_setState(self.model, self.data, before, _STATE)
            self.data.ctrl[:] = control
            self.target, self.steps = target, steps
            mujoco.mj_forward(self.model, self.data)
            raise MoveRefused(
                f"move refused: the machine cannot assemble at leg extensions {np.round(samples.legs[-1], 4).tolist()} "
                f"mm (the leg loops stay open by {gap:.3g} mm)"
            )
        return settled, elapsed, poses

    def _recorded_poses(
        self, samples: PathSamples, simulated: np.ndarray, states: np.ndarray, before: np.ndarray
    ) -> np.ndarray:
        """The platform's poses (k, 6) at the path's kept samples: MuJoCo's over the second half of the path's
        tail (stepped one by one since its start, where the strides' transient has died away), and before it the
        truth's kinematics at the set-points as the servos follow them (the strides carry the platform faster than
        the path goes: MuJoCo's pose there is not where it was)."""
        kept = samples.kept()
        at = np.searchsorted(simulated, kept)
        stepped = kept >= len(samples.legs) - PATH_TAIL // 2
        poses = np.empty((len(kept), 6))
        poses[stepped] = pose_from_state(self.model, self.index, self._qpos(states[at[stepped]]))
        if not np.all(stepped):
            behind = np.maximum(kept[~stepped] - self._lag / PATH_STEP, 0.0)  # the set-points the servos were at
            legs = np.column_stack([np.interp(behind, np.arange(len(samples.legs)), leg) for leg in samples.legs.T])
            start = pose_from_state(self.model, self.index, self._qpos(before))[0]
            poses[~stepped] = self._kinematic.along(legs, start)[1].poses
        return poses

    def hold(self, legs: np.ndarray) -> None:
        target = np.asarray(legs, dtype=float) * MM
        self.data.ctrl[:] += target - self.target
        self.target = target
        mujoco.mj_forward(self.model, self.data)
        self.settle()

    def place_table(self, table: TableSurface) -> None:
        self.model.body_pos[self.index.table_body] = np.r_[table.centre, table.height] * MM
        mujoco.mj_forward(self.model, self.data)

    def pose(self) -> np.ndarray:
        return pose_from_state(self.model, self.index, self.data.qpos)[0]

    def restart(self) -> None:
        made, target, self.steps = self._made
        mujoco.mj_copyData(self.data, self.model, made)  # every field: state, controls, warm start
        self.target = target.copy()
        self._warnings = Counter()

    def loop_error(self) -> float:
        """Largest gap in a leg's loop closure, mm: piston tip to platform joint, or ball to base joint."""
        sites = self.data.site_xpos[self.index.loop_sites]  # (6, 2, 3)
        return float(np.max(np.linalg.norm(sites[:, 0] - sites[:, 1], axis=1)) / MM)

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings raised so far, over every rollout (name → count)."""
        return dict(self._warnings)


class PhysicsMachine(VirtualMachine):
    """A :class:`VirtualMachine` simulated by MuJoCo (the true geometry built from the MJCF template)."""

    platform_type = PhysicsPlatform
    #: The simulation, for tests and benchmarks: the platform's model, data, index, physics steps taken so far, …
    SIMULATION = frozenset({"model", "data", "index", "steps", "state", "loop_error", "warnings"})

    def __getattr__(self, name: str):
        if name in self.SIMULATION:
            return getattr(self.platform, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")


class SimulationUnstable(RuntimeError):
    """MuJoCo's simulation diverged: a defect of the model or its settings, never a result."""


def check_stable_settings(model: mujoco.MjModel) -> None:
    """Refuse a model whose solver settings are known to diverge with the stiff leg servos (mjcf/README.md).

    kp = 1e8 N/m on a ~3 kg slide is far beyond what an explicit integrator
    survives at 1 ms (ω·h ≈ 5.7); only the discrete integrator with Newton's
    solver holds it. A model with other settings would blow up within a few
    steps, so it is an error at construction, not a warning in MUJOCO_LOG.TXT.
    """
    if abs(model.opt.timestep - PATH_STEP) > 1e-15:
        raise HexcalError(f"the scene's timestep {model.opt.timestep} s is not the path step {PATH_STEP} s")
    if model.opt.integrator != mujoco.mjtIntegrator.mjINT_DISCRETE or model.opt.solver != mujoco.mjtSolver.mjSOL_NEWTON:
        raise HexcalError(
            "the scene must use integrator='discrete' and solver='Newton' (the stiff servos diverge otherwise), "
            f"got integrator {mujoco.mjtIntegrator(model.opt.integrator).name}, "
            f"solver {mujoco.mjtSolver(model.opt.solver).name}"
        )


def mujoco_warnings(data: mujoco.MjData) -> dict[str, int]:
    """Warnings MuJoCo raised on ``data`` (name → count)."""
    members = [(name, int(member)) for name, member in mujoco.mjtWarning.__members__.items() if name != "mjNWARNING"]
    return {name: int(data.warning[member].number) for name, member in members if data.warning[member].number}
