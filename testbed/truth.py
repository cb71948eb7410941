"""True machines: the geometry the calibration core does not know.

A true machine is drawn around the design model with the paper's errors. It
must be a machine one can build: at every pose of the workspace the design
model may command, its legs must close on a platform the machine reaches by
moving there. A draw that does not is drawn again from the same random stream,
so a seed whose first draw assembles keeps that truth.
"""

from __future__ import annotations

import numpy as np

from calib import Geometry, follow_path, inverse_kinematics
from calib.errors import HexcalError
from calib.machine.workspace import sample_poses

#: The paper's errors (conventions §12): uniform ±5 mm on every q_off,i, ±3 mm on every other parameter.
PAPER_OFFSET_ERROR, PAPER_OTHER_ERROR = 5.0, 3.0
#: Draws before giving up on a machine that assembles over the workspace.
MAX_DRAWS = 100
#: Samples of the straight path in encoder space from home to each checked pose.
PATH_SAMPLES = 16
#: Poses of the default assembly check (seeded, within the stroke): the design's workspace.
CHECK_POSES, CHECK_SEED, CHECK_MARGIN_MM = 128, 0, 10.0


class TruthError(HexcalError):
    """No true machine that assembles over the workspace could be drawn."""


def assembles(truth: Geometry, design: Geometry, poses: np.ndarray) -> bool:
    """True if ``truth`` reaches every pose (n, 6) ``design`` commands, moving there as a machine does.

    The encoder targets are the design's inverse kinematics. Starting at home,
    the poses are visited nearest first, each along the straight path in
    encoder space from the nearest one reached already (as the procedure moves
    from configuration to configuration); the truth must assemble along it all.
    """
    targets = inverse_kinematics(design, np.asarray(poses, dtype=float).reshape(-1, 6))
    fractions = np.linspace(0.0, 1.0, PATH_SAMPLES + 1)[1:, None]
    reached_dq, reached_pose = [np.zeros(6)], [np.array(truth.home_pose)]
    for index in np.argsort(np.linalg.norm(targets, axis=1)):
        target = targets[index]
        origin = int(np.argmin(np.linalg.norm(np.array(reached_dq) - target, axis=1)))
        path = reached_dq[origin] + fractions * (target - reached_dq[origin])
        result = follow_path(truth, path, reached_pose[origin])
        if not result.success:
            return False
        reached_dq.append(target)
        reached_pose.append(result.poses[-1])
    return True


def draw_true_machine(
    design: Geometry,
    rng: np.random.Generator | int | None = None,
    offset_error: float = PAPER_OFFSET_ERROR,
    other_error: float = PAPER_OTHER_ERROR,
    workspace: np.ndarray | None = None,
) -> Geometry:
    """A true machine drawn uniformly around ``design`` (all 39 parameters, the probe ball included).

    The three-indicator fixture's balls stay where the design puts them: they come
    from the fixture's drawing and are not calibration parameters (conventions §6).

    Parameters
    ----------
    design : Geometry
    rng : numpy.random.Generator, int or None
    offset_error, other_error : float, mm
        Half-widths of the uniform errors on q_off,i and on every other parameter.
    workspace : (n, 6) array_like, optional
        Poses of the design model (rad, mm) the truth must reach besides the design's workspace
        (:data:`CHECK_POSES` seeded poses within its stroke): a run's design configurations.

    Raises
    ------
    TruthError
        If no draw in :data:`MAX_DRAWS` assembles over the workspace.
    """
    rng = np.random.default_rng(rng)
    poses = sample_poses(design, CHECK_POSES, rng=CHECK_SEED, margin=CHECK_MARGIN_MM)
    if workspace is not None:
        poses = np.vstack([poses, np.asarray(workspace, dtype=float).reshape(-1, 6)])
    names, name = design.parameter_names, f"{design.name}-true"
    for _ in range(MAX_DRAWS):
        truth = design.perturbed(rng, offset_error, other_error, names=names, name=name)
        try:
            if assembles(truth, design, poses):
                return truth
        except ValueError:  # its legs do not even close at home
            continue
    raise TruthError(
        f"no true machine drawn around '{design.name}' (±{offset_error:g} mm on q_off, ±{other_error:g} mm "
        f"elsewhere) assembles over the workspace in {MAX_DRAWS} draws; reduce the errors"
    )
