"""What a virtual run declares of its machine: the class of its profile, as a machine builder states it.

A real machine's builder knows the screws' accuracy class, the joints' tolerance,
the shop's thermal stability, the play of the nuts and the masses on the platform —
not the one machine's errors. A virtual run declares the same of its profile
(its distributions, never the drawn machine), so that its statement is made from
what a user would know (issue 27):

- the screws: the lead's class at 2σ (2 × ``scale_sd_ppm`` beyond ``|scale_ppm|``), the
  periodic error's v2πp (the peak-to-peak within a revolution: 4 × the amplitude at 2σ)
  and the lead (its period);
- the joints: 1σ of the universal joints' axis offset;
- the thermal stability, mm/h (1σ): half the bound the shop's ambient band over the mean
  leg length and the screws' heating at the working speed (:data:`testbed.lab.at_use.USE_LEG_SPEED`)
  set (a class's tolerance at 2σ, as the lead's), and the legs' own drift at 2σ;
- the lost motion: the nuts' play at 2σ;
- the payload (physics only: the twin has no masses): the carried bodies' mass and
  centre of mass on the design machine (:func:`testbed.model.carried_payload`) and the
  legs' stiffness.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from calib import Geometry, inverse_kinematics
from calib.estimation.use import UseConditions
from calib.machine.statics import Payload

from ..profiles import DRAWS, Profile
from .at_use import USE_LEG_SPEED


@dataclasses.dataclass(frozen=True)
class Declaration:
    """What is declared of a profile's machines, in the units of :class:`calib.setup.budget.ErrorBudget` (mm, ppm)
    and of :class:`calib.estimation.use.UseConditions`."""

    lead_ppm: float
    lead_periodic: float
    lead_pitch: float
    joint_offset: float
    thermal_drift: float
    lost_motion: float
    payload: Payload | None

    def use(self, working_period_h: float, tool_length: float, compensate_play: bool = True) -> UseConditions:
        """The conditions at use of this declaration over ``working_period_h`` with a tool ``tool_length`` mm, the
        controller compensating the legs' play as calibrated unless ``compensate_play`` is False."""
        return UseConditions(
            working_period_h=working_period_h,
            tool_length=tool_length,
            compensate_play=compensate_play,
            lost_motion=self.lost_motion,
            lead_pitch=self.lead_pitch,
            joint_offset=self.joint_offset,
            payload=self.payload,
        )


def _bound(tables: dict, table: str, key: str, sds: float = 2.0) -> float:
    """A profile key's largest magnitude over the legs and ``sds`` × its draw's σ beyond it (``<name>_sd_<unit>``)."""
    given = tables.get(table, {})
    spread = next((given[sd] for (t, k), sd in DRAWS.items() if (t, k) == (table, key) and sd in given), 0.0)
    return float(np.max(np.abs(np.atleast_1d(given.get(key, 0.0))))) + sds * float(spread)


def declared_play(profile: Profile) -> float:
    """The lost motion declared of ``profile``'s machines, mm: the nuts' play at 2σ."""
    return _bound(profile.tables, "backlash", "lost_motion_um") * 1e-3


def declare(profile: Profile, model: Geometry, physics: bool) -> Declaration:
    """What a virtual run of ``profile`` on a machine designed as ``model`` declares (``physics``: its payload)."""
    tables = profile.tables
    lengths = model.leg_offsets + inverse_kinematics(model, model.home_pose)
    thermal = tables.get("thermal", {})
    ambient = abs(float(thermal.get("ambient_k_per_hour", 0.0))) * float(thermal.get("cte_ppm_per_k", 11.5)) * 1e-6
    heating = _bound(tables, "thermal", "heating_um_per_mm_s") * USE_LEG_SPEED * 1e-3  # its steady growth, mm
    payload = None
    if physics:  # the twin carries no masses
        from ..model import carried_payload

        payload = carried_payload(model, profile.resolve(0))
        if payload is not None:  # the class's stiffness, not one machine's draw
            stiffness = np.atleast_1d(tables["compliance"]["leg_stiffness_n_per_um"])
            payload = dataclasses.replace(payload, leg_stiffness_n_per_um=float(np.mean(stiffness)))
    return Declaration(
        lead_ppm=_bound(tables, "lead", "scale_ppm"),
        lead_periodic=4.0 * _bound(tables, "lead", "periodic_um") * 1e-3,
        lead_pitch=float(tables.get("lead", {}).get("period_mm", 10.0)),
        joint_offset=_bound(tables, "joints", "axis_offset_um", sds=1.0) * 1e-3,
        # the shop's band and the screws' warming are bounds, as a class states them: 1σ is half of them
        thermal_drift=0.5 * (ambient * float(lengths.mean()) + heating)
        + _bound(tables, "thermal", "drift_um_per_hour") * 1e-3,
        lost_motion=declared_play(profile),
        payload=payload,
    )
