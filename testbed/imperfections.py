"""The imperfection catalogue: the errors real hexapods have, each a small seeded model in physical units.

The calibration model knows point joints and legs of length q_off + Δq. A real
machine adds, per leg (see ``docs/conventions.md`` §15 for every key, its unit
and where its default comes from):

- :class:`LeadError` — the ball screw's travel is not its lead times its turns:
  a cumulative deviation (ppm of travel) and a periodic error with the screw's
  lead as period (ISO 3408-3 accuracy classes);
- :class:`ThermalGrowth` — legs grow with machine time: the shop's ambient drift
  (K/h × CTE × leg length), the screw heating up with the leg's own motion (a
  first-order lag of its speed), and a plain drift rate;
- :class:`JointGeometry` — universal joints whose two axes do not intersect, and
  ball joints whose leg axis passes beside the ball's centre: the leg length
  between the joint centres is no longer the actuator's;
- :class:`Backlash` — lost motion of each screw on reversal (the play operator);
- :class:`Timing` — how long a reading, a table change and a mounting take, so
  that machine time, and with it the thermal state, mean something.

:class:`Imperfections` holds one of each, resolved per leg (concrete numbers,
no distributions); :mod:`testbed.profiles` makes one from a named or user
profile and a seed. Every model is deterministic given its numbers.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numba as nb
import numpy as np

from calib import Geometry, rotation_matrix
from calib.errors import HexcalError
from calib.estimation.use import first_axes

N_LEGS = 6
MM_PER_UM = 1e-3


def _legs(values, name: str) -> np.ndarray:
    try:
        array = np.broadcast_to(np.asarray(values, dtype=float), (N_LEGS,)).copy()
    except (TypeError, ValueError):
        raise HexcalError(f"{name}: expected one number or {N_LEGS} (one per leg), got {values!r}") from None
    if not np.all(np.isfinite(array)):
        raise HexcalError(f"{name}: expected finite numbers, got {array.tolist()}")
    array.setflags(write=False)
    return array


# ---------------------------------------------------------------------- lead
@dataclasses.dataclass(frozen=True)
class LeadError:
    """Ball-screw lead error per leg: the nut's travel for the motor's (encoder's) travel.

    nut(m) = m·(1 + s·10⁻⁶) + A·[sin(2π m / p + φ) − sin φ], with m the motor
    position from encoder zero (mm), s the cumulative deviation (ppm of travel),
    A the periodic amplitude (µm), p the screw lead (mm) and φ a phase. Zero at
    encoder zero, where the leg's length is q_off by definition.
    """

    scale_ppm: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(N_LEGS))
    periodic_um: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(N_LEGS))
    period_mm: float = 10.0
    phase_rad: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(N_LEGS))

    def __post_init__(self) -> None:
        for name in ("scale_ppm", "periodic_um", "phase_rad"):
            object.__setattr__(self, name, _legs(getattr(self, name), f"lead.{name}"))
        if not self.period_mm > 0.0:
            raise HexcalError(f"lead.period_mm: expected a positive screw lead in mm, got {self.period_mm}")

    @property
    def active(self) -> bool:
        return bool(np.any(self.scale_ppm) or np.any(self.periodic_um))

    def nut(self, motor: np.ndarray) -> np.ndarray:
        """Nut positions (..., 6) for motor positions (..., 6), mm from encoder zero."""
        motor = np.asarray(motor, dtype=float)
        if not self.active:
            return motor.copy()
        angle = 2.0 * np.pi * motor / self.period_mm + self.phase_rad
        periodic = self.periodic_um * MM_PER_UM * (np.sin(angle) - np.sin(self.phase_rad))
        return motor * (1.0 + self.scale_ppm * 1e-6) + periodic


# ---------------------------------------------------------------------- backlash
@dataclasses.dataclass(frozen=True)
class Backlash:
    """Lost motion of each leg's screw on reversal, µm (a play operator between the nut and the leg)."""

    lost_motion_um: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(N_LEGS))

    def __post_init__(self) -> None:
        object.__setattr__(self, "lost_motion_um", _legs(self.lost_motion_um, "backlash.lost_motion_um"))
        if np.any(self.lost_motion_um < 0.0):
            raise HexcalError(f"backlash.lost_motion_um: expected ≥ 0 µm, got {self.lost_motion_um.tolist()}")

    @property
    def lost_motion(self) -> np.ndarray:
        """(6,) mm."""
        return self.lost_motion_um * MM_PER_UM


# ---------------------------------------------------------------------- thermal
@dataclasses.dataclass(frozen=True)
class ThermalGrowth:
    """How each leg grows with machine time t (s), µm.

    growth_i(t) = d_i·t/3600 + α·L_i(t)·a·t/3600 + H_i(t)

    - d_i: a plain drift rate (µm/h), e.g. a leg's motor warming its housing;
    - α (ppm/K) · L_i (the leg's current length, mm) · a (the shop's ambient drift, K/h);
    - H_i: screw heating, a first-order lag of the leg's speed |v_i| (mm/s):
      τ dH/dt = g_i·|v_i| − H, so that moving at a mean speed v̄ for long
      grows the leg by g_i·v̄ µm. Idle time lets it cool, H·exp(−Δt/τ).
    """

    drift_um_per_hour: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(N_LEGS))
    ambient_k_per_hour: float = 0.0
    cte_ppm_per_k: float = 11.5
    heating_um_per_mm_s: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(N_LEGS))
    time_constant_s: float = 1800.0

    def __post_init__(self) -> None:
        for name in ("drift_um_per_hour", "heating_um_per_mm_s"):
            object.__setattr__(self, name, _legs(getattr(self, name), f"thermal.{name}"))
        if not self.time_constant_s > 0.0:
            raise HexcalError(f"thermal.time_constant_s: expected a positive time constant, got {self.time_constant_s}")
        for name in ("ambient_k_per_hour", "cte_ppm_per_k"):
            if not math.isfinite(getattr(self, name)):
                raise HexcalError(f"thermal.{name}: expected a finite number, got {getattr(self, name)}")

    @property
    def active(self) -> bool:
        return bool(np.any(self.drift_um_per_hour) or self.ambient_k_per_hour or np.any(self.heating_um_per_mm_s))

    def growth(self, times: np.ndarray, lengths: np.ndarray, heating: np.ndarray) -> np.ndarray:
        """Growth (..., 6) in mm at machine times (...,) s, leg lengths (..., 6) mm, heating state (..., 6) µm."""
        hours = np.asarray(times, dtype=float)[..., None] / 3600.0
        ambient = self.cte_ppm_per_k * 1e-6 * np.asarray(lengths) * self.ambient_k_per_hour * hours
        return (self.drift_um_per_hour * hours + heating) * MM_PER_UM + ambient

    def heat(self, heating: np.ndarray, speeds: np.ndarray, step: float) -> np.ndarray:
        """The heating state (n, 6) µm along samples of leg speed (n, 6) mm/s, every ``step`` s, from ``heating``."""
        decay = math.exp(-step / self.time_constant_s)
        drive = np.abs(speeds) * self.heating_um_per_mm_s * (1.0 - decay)
        return one_pole(drive, np.asarray(heating, dtype=float), decay)

    def cool(self, heating: np.ndarray, seconds: float) -> np.ndarray:
        """The heating state after ``seconds`` at rest."""
        return heating * math.exp(-seconds / self.time_constant_s)


@nb.njit(cache=True, error_model="numpy")
def one_pole(drive: np.ndarray, start: np.ndarray, decay: float) -> np.ndarray:
    """H_k = decay·H_{k−1} + drive_k per leg from H_{−1} = ``start`` (drive (n, 6), start (6,)): the states (n, 6).

    ``scipy.signal.lfilter([1], [1, −decay], drive, axis=0, zi=decay·start)`` to the bit (a test holds it), without
    importing scipy.signal and scipy.stats (≈ 0.5 s) in every process that heats a machine.
    """
    if start.shape[0] != drive.shape[1]:
        raise ValueError("one_pole: start must hold one state per column of drive")
    states = np.empty_like(drive)
    state = start.copy()
    for k in range(drive.shape[0]):
        for leg in range(drive.shape[1]):
            state[leg] = drive[k, leg] + decay * state[leg]
            states[k, leg] = state[leg]
    return states


# ---------------------------------------------------------------------- joints
@dataclasses.dataclass(frozen=True)
class JointGeometry:
    """Joints that are not points: universal-joint axis offsets and ball-joint eccentricity, µm.

    Universal joint at P_i: its first axis a_i is fixed in {P} (perpendicular to
    the leg at home); its second axis, perpendicular to a_i and to the leg,
    passes a distance e_i from a_i along their common normal d̂; the leg's axis
    meets the second axis. The actuator's length then runs from Q_i = P_i + e_i·d̂
    with d̂ the unit component of (B_i − P_i) perpendicular to a_i, exactly:

        q_i = |B_i − P_i − e_i·d̂|,  ≈ |B_i − P_i| − e_i·√(1 − (u_i·a_i)²),

    u_i the leg's direction: a pose-dependent error of up to e_i·(1 − cos 30°)
    over ±30° of joint angle beyond the constant part the leg offset absorbs.
    Ball joint at B_i: the leg's axis passes a distance ε_i beside the ball's
    centre (fixed in the leg), so the actuator's length is the axis segment,
    √(q_i² − ε_i²) ≈ q_i − ε_i²/(2 q_i): second order, and reported as such.
    """

    axis_offset_um: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(N_LEGS))
    eccentricity_um: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(N_LEGS))

    def __post_init__(self) -> None:
        for name in ("axis_offset_um", "eccentricity_um"):
            object.__setattr__(self, name, _legs(getattr(self, name), f"joints.{name}"))

    @property
    def active(self) -> bool:
        return bool(np.any(self.axis_offset_um) or np.any(self.eccentricity_um))

    @staticmethod
    def first_axes(truth: Geometry) -> np.ndarray:
        """The universal joints' first axes (6, 3), unit, in {P}: perpendicular to the leg at home and to Z_P (the
        statement's, :func:`calib.estimation.use.first_axes`)."""
        return first_axes(truth)

    def _lengths(self, truth: Geometry, poses: np.ndarray, axes: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Point-joint and actuator lengths (..., 6) mm at poses (..., 6)."""
        poses = np.asarray(poses, dtype=float)
        R = rotation_matrix(poses[..., :3])
        joints = poses[..., None, 3:] + np.einsum("...jk,ik->...ij", R, truth.platform_joints)
        to_base = truth.base_joints_world - joints  # (..., 6, 3) from P_i to B_i
        axes = np.einsum("...jk,ik->...ij", R, self.first_axes(truth) if axes is None else axes)
        across = to_base - np.sum(to_base * axes, axis=-1, keepdims=True) * axes
        normal = across / np.linalg.norm(across, axis=-1, keepdims=True)
        offset = (self.axis_offset_um * MM_PER_UM)[:, None] * normal
        lengths = np.linalg.norm(to_base - offset, axis=-1)
        eccentric = self.eccentricity_um * MM_PER_UM
        return np.linalg.norm(to_base, axis=-1), np.sqrt(lengths**2 - eccentric**2)

    def actuator_lengths(self, truth: Geometry, poses: np.ndarray, axes: np.ndarray | None = None) -> np.ndarray:
        """The actuators' lengths (..., 6) mm at poses (..., 6): what the legs must be for the platform to be there.

        ``axes``: :meth:`first_axes` of ``truth``, if already at hand.
        """
        return self._lengths(truth, poses, axes)[1]

    def correction(self, truth: Geometry, poses: np.ndarray, axes: np.ndarray | None = None) -> np.ndarray:
        """Point-joint length minus actuator length (..., 6), mm: what to add to an actuator length for point joints."""
        return np.subtract(*self._lengths(truth, poses, axes))  # point-joint minus actuator lengths


# ---------------------------------------------------------------------- compliance (physics only)
@dataclasses.dataclass(frozen=True)
class Compliance:
    """What only the physics testbed can show: the payload's weight on legs that give.

    With ``gravity``, the platform and the spindle (mass, centre of mass in {P}) are
    carried by the leg servos, not cancelled; the servos hold their encoders with
    integral action (no steady-state error: the motor side is where it is told),
    so the platform sags by the structure's give alone — each leg a spring of
    ``leg_stiffness_n_per_um`` between its nut and its piston (screw, nut,
    bearings and joints in series), F/k per leg. Infinite stiffness: rigid legs.
    The kinematic twin has no masses: it ignores this table.
    """

    gravity: bool = False
    leg_stiffness_n_per_um: np.ndarray = dataclasses.field(default_factory=lambda: np.full(N_LEGS, np.inf))
    platform_mass_kg: float = 100.0
    platform_com_mm: tuple[float, float, float] | None = None
    spindle_mass_kg: float = 0.0
    spindle_com_mm: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        stiffness = np.broadcast_to(np.asarray(self.leg_stiffness_n_per_um, dtype=float), (N_LEGS,)).copy()
        if not np.all(stiffness > 0.0):
            raise HexcalError(f"compliance.leg_stiffness_n_per_um: expected > 0, got {stiffness.tolist()}")
        stiffness.setflags(write=False)
        object.__setattr__(self, "leg_stiffness_n_per_um", stiffness)
        for name in ("platform_mass_kg", "spindle_mass_kg"):
            if not getattr(self, name) >= 0.0:
                raise HexcalError(f"compliance.{name}: expected ≥ 0 kg, got {getattr(self, name)}")
        for name in ("platform_com_mm", "spindle_com_mm"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(float(v) for v in value))

    @property
    def compliant(self) -> bool:
        """Some leg gives under load."""
        return bool(np.any(np.isfinite(self.leg_stiffness_n_per_um)))

    @property
    def active(self) -> bool:
        return self.gravity or self.compliant


# ---------------------------------------------------------------------- timing
@dataclasses.dataclass(frozen=True)
class Timing:
    """How long what is not a move takes, s: a reading's settling dwell, a table change, a mounting."""

    dwell_s: float = 0.0
    table_change_s: float = 0.0
    mount_s: float = 0.0

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            if not getattr(self, field.name) >= 0.0:
                raise HexcalError(f"timing.{field.name}: expected ≥ 0 s, got {getattr(self, field.name)}")


# ---------------------------------------------------------------------- all of them
@dataclasses.dataclass(frozen=True)
class Imperfections:
    """One machine's imperfections, resolved per leg (what the virtual machine applies)."""

    name: str = "ideal"
    lead: LeadError = dataclasses.field(default_factory=LeadError)
    thermal: ThermalGrowth = dataclasses.field(default_factory=ThermalGrowth)
    joints: JointGeometry = dataclasses.field(default_factory=JointGeometry)
    backlash: Backlash = dataclasses.field(default_factory=Backlash)
    timing: Timing = dataclasses.field(default_factory=Timing)
    compliance: Compliance = dataclasses.field(default_factory=Compliance)

    @classmethod
    def with_backlash(cls, lost_motion: float, name: str = "backlash only") -> Imperfections:
        """Only a lost motion (mm) on every leg: what ``HardwareOptions.lost_motion`` asks of a machine."""
        return cls(name=name, backlash=Backlash(np.full(N_LEGS, lost_motion / MM_PER_UM)))

    @classmethod
    def from_tables(cls, name: str, tables: Mapping[str, Mapping[str, object]]) -> Imperfections:
        """One machine's imperfections from its tables of values (table → key → value, as a profile resolves them)."""
        # each part's class is its field's default factory: LeadError for "lead", …
        return cls(
            name, **{part.name: part.default_factory(**tables[part.name]) for part in dataclasses.fields(cls)[1:]}
        )

    def to_dict(self) -> dict[str, object]:
        """The resolved values, per leg, as a profile file holds them (``profile.toml``)."""

        data: dict[str, object] = {"name": self.name}
        for part in dataclasses.fields(self)[1:]:  # lead, thermal, …: a table each; arrays and tuples as lists
            values = dataclasses.asdict(getattr(self, part.name))
            data[part.name] = {key: np.asarray(value).tolist() for key, value in values.items() if value is not None}
        return data  # an infinite stiffness is TOML's inf
