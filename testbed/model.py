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
from calib.errors import HexcalError
from calib.machine.statics import GRAVITY, Payload

from .imperfections import Compliance, Imperfections, JointGeometry

MM = 1e-3  # metres per millimetre
#: Length of the cylinder part of each leg, m (visual; the piston covers the rest).
CYLINDER_LENGTH = 0.40
SCENE_FILE = "scene.xml"
INDICATOR_BODIES = ("indicator1", "indicator2", "indicator3")


def mjcf_dir() -> Path:
    """The folder of the MJCF files: ``testbed.mjcf`` after a normal install, ``mjcf/`` in a checkout."""
    installed = Path(str(resources.files("testbed"))) / "mjcf"  # testbed is a regular package
    checkout = Path(__file__).resolve().parents[1] / "mjcf"
    for folder in (installed, checkout):
        if (folder / SCENE_FILE).is_file():
            return folder
    raise FileNotFoundError(f"the MJCF model ({SCENE_FILE}) is neither installed (testbed.mjcf) nor at {checkout}")


def _mujoco(function, size: int, *inputs) -> np.ndarray:
    """The result (size,) of a MuJoCo function that writes it into its first argument."""
    result = np.empty(size)
    function(result, *inputs)
    return result


def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    return _mujoco(mujoco.mju_mat2Quat, 4, np.ascontiguousarray(R).reshape(-1))


def _quat_z_to(direction: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) turning the local z axis onto ``direction``."""
    return _mujoco(mujoco.mju_quatZ2Vec, 4, direction / np.linalg.norm(direction))


@dataclasses.dataclass(frozen=True)
class ModelIndex:
    """Where things live in a compiled model: addresses into qpos, ctrl and sites."""

    platform_qpos: int
    slide_qpos: np.ndarray
    loop_sites: np.ndarray  # each loop's two sides (6, 2): the piston tip and P_i, or the ball and B_i
    table_body: int

    @classmethod
    def of(cls, model: mujoco.MjModel) -> ModelIndex:
        return cls(
            platform_qpos=int(model.joint("platform").qposadr[0]),
            slide_qpos=_slide_qpos(model),
            loop_sites=np.array([_loop_sites(model, i) for i in range(1, 7)]),
            table_body=model.body("table").id,
        )


#: A loop closure: a connect constraint between two sites, with the constraint settings of mjcf/pmc.xml's "loop"
#: class (mjcf/README.md).
LOOP = {
    "type": mujoco.mjtEq.mjEQ_CONNECT,
    "objtype": mujoco.mjtObj.mjOBJ_SITE,
    "solref": [1e-4, 1.0],
    "solimp": [0.9999, 0.9999, 0.001, 0.5, 2.0],
}
HINGE, SLIDE = mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE
#: A visual geom: no contacts, in the visual group.
VISUAL = {"contype": 0, "conaffinity": 0, "group": 2}
#: Mass of each moving part a real joint or a spring adds, kg (the cross, the yoke, the rod).
JOINT_PART_MASS = 0.2
#: Damping of the universal joints' hinges, N·m·s/rad (settles the joint modes like the ball joints').
HINGE_DAMPING = 5.0
#: The share of the payload each leg's spring carries, for its critical damping, kg.
SPRING_MASS = 30.0


def _rotation(quat: np.ndarray) -> np.ndarray:
    return _mujoco(mujoco.mju_quat2Mat, 9, quat).reshape(3, 3)


def _slide_qpos(model: mujoco.MjModel) -> np.ndarray:
    """The legs' actuator slides' addresses in qpos (6,), in leg order."""
    return np.array([model.joint(f"leg{i}_slide").qposadr[0] for i in range(1, 7)])


def _loop_sites(model: mujoco.MjModel, leg: int) -> tuple[int, int]:
    """The sites a leg's loop closure ties together: at the platform's point joint, or at the base's ball."""
    try:
        return model.site(f"leg{leg}_base").id, model.site(f"base_B{leg}").id
    except KeyError:
        return model.site(f"leg{leg}_tip").id, model.site(f"platform_P{leg}").id


def build_spec(geometry: Geometry, imperfections: Imperfections | None = None) -> mujoco.MjSpec:
    """The scene's MjSpec edited for ``geometry`` (the true machine), platform at home.

    Parameters
    ----------
    geometry : Geometry
        The machine to simulate (mm).
    imperfections : Imperfections, optional
        What of them the physics represents itself: real universal joints (two
        hinges whose axes are ``joints.axis_offset_um`` apart) and eccentric ball
        joints (the leg's axis beside the ball's centre); compliant legs (a spring
        slide between nut and piston rod) and the payload's weight carried by the
        servos (``compliance``). Default: point joints, rigid legs, every weight
        cancelled — the calibration model itself.
    """
    imperfections = imperfections or Imperfections()
    joints, compliance = imperfections.joints, imperfections.compliance
    spec = mujoco.MjSpec.from_file(str(mjcf_dir() / SCENE_FILE))
    home = np.array(geometry.home_pose)
    R_home = rotation_matrix(home[:3])
    platform_world = point_positions(home, geometry.platform_joints)
    base_world = geometry.base_joints_world
    spec.body("base").pos = geometry.base_origin * MM
    offsets = joints.axis_offset_um * 1e-3  # mm
    eccentric = joints.eccentricity_um * 1e-3
    slides = np.zeros(6)
    for i in range(6):
        leg = i + 1
        stiffness = compliance.leg_stiffness_n_per_um[i] * 1e6  # N/m
        spec.site(f"platform_P{leg}").pos = geometry.platform_joints[i] * MM
        if offsets[i] != 0.0:
            slides[i] = _universal_joint_leg(spec, geometry, i, offsets[i], eccentric[i], stiffness)
            continue
        # the point-joint leg of the template: ball at B_i, the tip connected to P_i
        joint_point = platform_world[i]
        # the leg's axis passes eccentric[i] beside the ball's centre: find its direction
        quat = _quat_z_to(base_world[i] - joint_point)
        for _ in range(4):
            foot = base_world[i] + eccentric[i] * _rotation(quat)[:, 0]
            quat = _quat_z_to(foot - joint_point)
        cylinder = spec.body(f"leg{leg}_cylinder")
        cylinder.pos = geometry.base_joints[i] * MM
        cylinder.quat = quat
        length = geometry.leg_offsets[i] * MM
        along = np.linalg.norm(base_world[i] + eccentric[i] * _rotation(quat)[:, 0] - joint_point)
        slides[i] = (along - geometry.leg_offsets[i]) * MM  # the actuator at home, against encoder zero
        spec.body(f"leg{leg}_piston").pos = [eccentric[i] * MM, 0.0, 0.0]
        spec.site(f"leg{leg}_tip").pos = [0.0, 0.0, -length]
        spec.geom(f"leg{leg}_piston").fromto = [0.0, 0.0, -CYLINDER_LENGTH, 0.0, 0.0, -length]
        if np.isfinite(stiffness):
            _spring(spec.body(f"leg{leg}_rod"), leg, stiffness, [0.0, 0.0, -1.0])
    spec.body("platform").pos = home[3:] * MM
    spec.body("platform").quat = _quat_from_matrix(R_home)
    spec.body("probe").pos = geometry.probe_ball * MM
    for name, ball in zip(INDICATOR_BODIES, geometry.indicator_balls, strict=True):
        spec.body(name).pos = ball * MM
    _payload(spec, geometry, compliance)
    _servos(spec)
    model = spec.compile()
    key = model.qpos0.copy()  # identity ball joints, hinges and springs at 0, the platform at home
    key[_slide_qpos(model)] = slides
    spec.key("home").qpos = key.tolist()
    return spec


def _servos(spec: mujoco.MjSpec) -> None:
    """The six leg servos in leg order (ctrl i drives leg i+1), whether their legs were rebuilt or not."""
    for leg in range(1, 7):
        if (template := spec.actuator(f"leg{leg}")) is not None:
            spec.delete(template)
    servo = spec.find_default("servo")
    for leg in range(1, 7):
        spec.add_actuator(default=servo, name=f"leg{leg}", target=f"leg{leg}_slide", trntype=mujoco.mjtTrn.mjTRN_JOINT)


def _spring(body: mujoco.MjsBody, leg: int, stiffness: float, axis: list[float]) -> None:
    """The leg's give: a slide of ``stiffness`` N/m between the nut and the piston rod, critically damped."""
    damping = 2.0 * np.sqrt(stiffness * SPRING_MASS)
    body.add_joint(name=f"leg{leg}_spring", type=SLIDE, axis=axis, stiffness=stiffness, damping=damping, armature=0.01)
    if body.mass == 0.0:
        body.mass, body.inertia, body.explicitinertial = JOINT_PART_MASS, [1e-4] * 3, True


def _part(parent: mujoco.MjsBody, name: str, **attributes) -> mujoco.MjsBody:
    body = parent.add_body(name=name, gravcomp=1.0, **attributes)  # its weight on the base, as the template's legs'
    body.mass, body.inertia, body.explicitinertial = JOINT_PART_MASS, [1e-4] * 3, True
    return body


def _universal_joint_leg(
    spec: mujoco.MjSpec, geometry: Geometry, i: int, offset: float, eccentricity: float, stiffness: float
) -> float:
    """Leg ``i`` hung from the platform by a universal joint whose axes are ``offset`` mm apart.

    The chain runs from the platform, as the real joint's output is rigid with it:
    the cross turns about the first axis a (through P_i, fixed in {P}); the piston
    rod turns about the second axis s = a × d̂ through Q_i = P_i + offset·d̂; the
    piston (the nut's side, on a spring slide when the leg is compliant) and the
    cylinder (on the actuator's slide) follow along the leg's axis, and the loop
    closes where a ball joint is a point: the ball's centre, ``eccentricity`` mm
    beside the axis, connected to B_i. The leg's frame: z along the axis toward
    B_i, y = s, x toward the ball's centre. Returns the actuator's slide at home, m.
    """
    leg = i + 1
    home = np.array(geometry.home_pose)
    R_home = rotation_matrix(home[:3])
    P = point_positions(home, geometry.platform_joints)[i]
    B = geometry.base_joints_world[i]
    first_axis = JointGeometry.first_axes(geometry)[i]  # in {P}
    a = R_home @ first_axis
    across = (B - P) - ((B - P) @ a) * a
    normal = across / np.linalg.norm(across)  # d̂
    second = np.cross(a, normal)  # s
    Q = P + offset * normal
    v = B - Q  # in the plane normal to s
    length_q = np.linalg.norm(v)
    along = np.sqrt(length_q**2 - eccentricity**2)  # Q to the foot of B on the axis
    v_hat = v / length_q
    t = np.cross(second, v_hat)
    axis = (along * v_hat - eccentricity * t) / length_q
    lateral = (along * t - eccentricity * v_hat) / length_q
    R_leg = np.column_stack([lateral, second, axis])

    spec.delete(spec.equality(f"loop{leg}"))
    spec.delete(spec.body(f"leg{leg}_cylinder"))  # the template's ball-rooted leg (and its servo: _servos)
    cross = _part(spec.body("platform"), f"leg{leg}_cross", pos=geometry.platform_joints[i] * MM)
    cross.add_joint(name=f"leg{leg}_hinge1", type=HINGE, axis=first_axis, damping=HINGE_DAMPING)
    rod = _part(cross, f"leg{leg}_rod", pos=R_home.T @ (offset * normal) * MM, quat=_quat_from_matrix(R_home.T @ R_leg))
    rod.add_joint(name=f"leg{leg}_hinge2", type=HINGE, axis=[0.0, 1.0, 0.0], damping=HINGE_DAMPING)
    rod.add_site(name=f"leg{leg}_tip", pos=[0.0, 0.0, 0.0], **_marker(spec))
    piston = rod.add_body(name=f"leg{leg}_piston", gravcomp=1.0)
    q_off = geometry.leg_offsets[i] * MM
    piston.add_geom(name=f"leg{leg}_piston", **_geom(spec, "piston", fromto=[0, 0, 0, 0, 0, q_off - CYLINDER_LENGTH]))
    if np.isfinite(stiffness):
        _spring(piston, leg, stiffness, [0.0, 0.0, 1.0])
    cylinder = piston.add_body(name=f"leg{leg}_cylinder", pos=[0.0, 0.0, q_off], gravcomp=1.0)
    cylinder.add_joint(name=f"leg{leg}_slide", type=SLIDE, axis=[0.0, 0.0, 1.0], armature=0.1)
    cylinder.add_geom(**_geom(spec, "cylinder", fromto=[0, 0, 0, 0, 0, -CYLINDER_LENGTH]))
    cylinder.add_site(name=f"leg{leg}_base", pos=[eccentricity * MM, 0.0, 0.0], **_marker(spec))
    spec.body("base").add_site(name=f"base_B{leg}", pos=geometry.base_joints[i] * MM, group=4)
    spec.add_equality(name=f"loop{leg}", name1=f"leg{leg}_base", name2=f"base_B{leg}", **LOOP)
    return (along - geometry.leg_offsets[i]) * MM


def _geom(spec: mujoco.MjSpec, default: str, **attributes) -> dict:
    """A geom's attributes as the template's default class ``default`` gives them."""
    geom = spec.find_default(default).geom
    return {**{key: getattr(geom, key) for key in ("type", "size", "mass", "rgba")}, **VISUAL, **attributes}


def _marker(spec: mujoco.MjSpec) -> dict:
    site = spec.find_default("joint_marker").site
    return {"type": site.type, "size": site.size, "rgba": site.rgba, "group": 4}


def _payload(spec: mujoco.MjSpec, geometry: Geometry, compliance: Compliance) -> None:
    """The platform's and the spindle's mass and centre of mass; carried by the servos with ``gravity``."""
    disc = spec.geom("platform_disc")
    disc.mass = compliance.platform_mass_kg
    if compliance.platform_com_mm is not None:
        disc.pos = np.asarray(compliance.platform_com_mm) * MM
    if compliance.spindle_mass_kg > 0.0:
        com = compliance.spindle_com_mm
        if com is None:  # above the tool point, halfway to the platform
            com = (geometry.probe_ball[0], geometry.probe_ball[1], 0.5 * geometry.probe_ball[2])
        # its weight cancelled unless carried, as every moving body of the template
        spindle = spec.body("platform").add_body(name="spindle", pos=np.asarray(com) * MM, gravcomp=1.0)
        cylinder = {"type": mujoco.mjtGeom.mjGEOM_CYLINDER, "size": [0.06, 0.12, 0.0], "rgba": [0.6, 0.6, 0.65, 1.0]}
        spindle.add_geom(mass=compliance.spindle_mass_kg, **cylinder, **VISUAL)
    if compliance.gravity:  # the payload's weight on the servos; the legs' own weight stays on the base
        for name in ("platform", "probe", *INDICATOR_BODIES, *(["spindle"] if compliance.spindle_mass_kg > 0 else [])):
            spec.body(name).gravcomp = 0.0


def build_model(geometry: Geometry, imperfections: Imperfections | None = None) -> mujoco.MjModel:
    """Compiled MjModel of the scene for ``geometry`` (see :func:`build_spec`)."""
    return build_spec(geometry, imperfections).compile()


def carried_payload(truth: Geometry, imperfections: Imperfections) -> Payload | None:
    """The payload the physics testbed's platform carries for ``truth`` with ``imperfections``' compliance.

    Every body rigid with the platform whose weight is not cancelled (gravcomp < 1):
    the platform's disc, the spindle, the probe's and the indicators' bodies. Their
    masses and centres of mass are read from the compiled model, so they are what
    the physics carries. The mass returned weighs at the statics' standard gravity
    what the bodies weigh at the model's (MuJoCo's 9.81 m/s²): the physics' own load.
    """
    if not (imperfections.compliance.gravity and imperfections.compliance.compliant):
        return None  # nothing weighs on the legs, or nothing gives
    model = build_model(truth, imperfections)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_kinematics(model, data)
    platform = model.body("platform").id
    R, origin = data.xmat[platform].reshape(3, 3), data.xpos[platform]
    mass, moment = 0.0, np.zeros(3)
    for body in range(1, model.nbody):
        chain = [body]
        while chain[-1] not in (0, platform):
            chain.append(model.body_parentid[chain[-1]])
        carried = model.body_mass[body] * (1.0 - model.body_gravcomp[body])
        if chain[-1] != platform or carried == 0.0:
            continue
        if any(model.body_jntnum[b] for b in chain[:-1]):  # its centre of mass would move in {P}
            raise HexcalError(f"body {model.body(body).name!r} carries weight on a joint of its own")
        mass += carried
        moment += carried * (R.T @ (data.xipos[body] - origin)) / 1e-3  # mm in {P}
    stiffness = tuple(float(k) for k in imperfections.compliance.leg_stiffness_n_per_um)
    centre = tuple(moment / mass) if mass else (0.0, 0.0, 0.0)
    return Payload(mass * np.linalg.norm(model.opt.gravity) / GRAVITY, centre, stiffness)
