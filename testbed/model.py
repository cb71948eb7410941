"""Build the MuJoCo model of a *true* machine from the MJCF template (via ``mujoco.MjSpec``).

The template (``mjcf/scene.xml`` including ``mjcf/pmc.xml``, shipped as
``testbed.mjcf``) holds the design machine. :func:`build_model` edits it for
any machine file: base joints and origin, the legs' home directions and
lengths at encoder zero, platform joints, indicator balls and the home
keyframe. MuJoCo works in metres; everything passed in is in mm.
"""

from __future__ import annotations

import dataclasses
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from calib import Geometry, point_positions, rotation_matrix

MM = 1e-3  # metres per millimetre
#: Length of the cylinder part of each leg, m (visual; the piston covers the rest).
CYLINDER_LENGTH = 0.40
SCENE_FILE = "scene.xml"
INDICATOR_BODIES = ("indicator1", "indicator2", "indicator3")


def mjcf_dir() -> Path:
    """The folder of the MJCF files: ``testbed.mjcf`` after a normal install, ``mjcf/`` in a checkout."""
    installed = Path(str(resources.files("testbed"))) / "mjcf"  # testbed is a regular package
    if (installed / SCENE_FILE).is_file():
        return installed
    checkout = Path(__file__).resolve().parents[1] / "mjcf"
    if (checkout / SCENE_FILE).is_file():
        return checkout
    raise FileNotFoundError(f"the MJCF model ({SCENE_FILE}) is neither installed (testbed.mjcf) nor at {checkout}")


def scene_path() -> Path:
    return mjcf_dir() / SCENE_FILE


def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R).reshape(-1))
    return quat


def _quat_z_to(direction: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) turning the local z axis onto ``direction``."""
    direction = direction / np.linalg.norm(direction)
    quat = np.empty(4)
    mujoco.mju_quatZ2Vec(quat, direction)
    return quat


@dataclasses.dataclass(frozen=True)
class ModelIndex:
    """Where things live in a compiled model: addresses into qpos, ctrl and sites."""

    platform_qpos: int
    slide_qpos: np.ndarray
    slide_dof: np.ndarray
    probe_site: int
    indicator_sites: np.ndarray
    platform_sites: np.ndarray
    tip_sites: np.ndarray
    table_body: int

    @classmethod
    def of(cls, model: mujoco.MjModel) -> ModelIndex:
        def joint(name: str) -> mujoco._structs._MjModelJointViews:
            return model.joint(name)

        return cls(
            platform_qpos=int(joint("platform").qposadr[0]),
            slide_qpos=np.array([joint(f"leg{i}_slide").qposadr[0] for i in range(1, 7)]),
            slide_dof=np.array([joint(f"leg{i}_slide").dofadr[0] for i in range(1, 7)]),
            probe_site=model.site("probe_ball").id,
            indicator_sites=np.array([model.site(f"{b}_ball").id for b in INDICATOR_BODIES]),
            platform_sites=np.array([model.site(f"platform_P{i}").id for i in range(1, 7)]),
            tip_sites=np.array([model.site(f"leg{i}_tip").id for i in range(1, 7)]),
            table_body=model.body("table").id,
        )


def build_spec(geometry: Geometry, gravity_compensation: bool = True) -> mujoco.MjSpec:
    """The scene's MjSpec edited for ``geometry`` (the true machine), platform at home.

    Parameters
    ----------
    geometry : Geometry
        The machine to simulate (mm).
    gravity_compensation : bool
        Cancel the weight of every moving body (default) or let the servos carry it.
    """
    spec = mujoco.MjSpec.from_file(str(scene_path()))
    home = np.array(geometry.home_pose)
    platform_world = point_positions(home, geometry.platform_joints)
    base_world = geometry.base_joints_world
    spec.body("base").pos = geometry.base_origin * MM
    for i in range(6):
        leg = i + 1
        cylinder = spec.body(f"leg{leg}_cylinder")
        cylinder.pos = geometry.base_joints[i] * MM
        cylinder.quat = _quat_z_to(base_world[i] - platform_world[i])
        length = geometry.leg_offsets[i] * MM
        spec.site(f"leg{leg}_tip").pos = [0.0, 0.0, -length]
        spec.site(f"platform_P{leg}").pos = geometry.platform_joints[i] * MM
        spec.geom(f"leg{leg}_piston").fromto = [0.0, 0.0, -CYLINDER_LENGTH, 0.0, 0.0, -length]
    spec.body("platform").pos = home[3:] * MM
    spec.body("platform").quat = _quat_from_matrix(rotation_matrix(home[:3]))
    spec.body("probe").pos = geometry.probe_ball * MM
    for name, ball in zip(INDICATOR_BODIES, geometry.indicator_balls, strict=True):
        spec.body(name).pos = ball * MM
    if not gravity_compensation:
        for body in spec.bodies:
            body.gravcomp = 0.0
    model = spec.compile()
    key = np.zeros(model.nq)
    for i in range(6):
        key[model.joint(f"leg{i + 1}_ball").qposadr[0]] = 1.0  # identity quaternions
    address = model.joint("platform").qposadr[0]
    key[address : address + 3] = home[3:] * MM
    key[address + 3 : address + 7] = _quat_from_matrix(rotation_matrix(home[:3]))
    spec.key("home").qpos = key.tolist()
    return spec


def build_model(geometry: Geometry, gravity_compensation: bool = True) -> mujoco.MjModel:
    """Compiled MjModel of the scene for ``geometry`` (see :func:`build_spec`)."""
    return build_spec(geometry, gravity_compensation).compile()
