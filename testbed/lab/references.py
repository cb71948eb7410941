"""The references of a set-up in the virtual lab: true faces, true mountings, and readings on them.

What the controller does not know: where each reference really is and how it
is turned (a square placed by hand, its true squareness within the
certificate), each reference's surface map (a surveyed plate's content,
:class:`testbed.emulation.TableSurface`, over the face), and where each
mounting's ball really sits. The machine is driven through the hardware
protocol; the readings come from the true contact on the true surface.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from calib import Geometry, rotation_matrix
from calib.acquisition.hardware import IndicatorReadings
from calib.acquisition.setup_measurements import SetupData
from calib.errors import HexcalError
from calib.estimation.reference_equations import SetupRows
from calib.machine.screws import ScrewCompensation
from calib.run.procedure import run_procedure
from calib.run.setup_procedure import SetupVisits
from calib.setup.references import PROBE, Certificate, ReferenceSetup, with_unknowns

from ..emulation import HardwareOptions, IndicatorModel, TableSurface
from ..machine import VirtualMachine

#: How far a square is turned when placed by hand (1σ, rad), and each stylus ball off its drawing (1σ, mm).
SQUARE_TURN_SD, MOUNTING_SD = 5e-3, 0.2
#: How far each reference level really is from where the design put it (1σ, mm).
LEVEL_SD = 0.5


@dataclasses.dataclass(frozen=True)
class TrueReferences:
    """The set-up as it really is.

    Attributes
    ----------
    setup : ReferenceSetup
        With the true normals (squares turned, true squareness) and true mounting balls.
    levels : dict of (touch, level) to float, mm
        Each level's true position along its normal (the held value the fit should find).
    maps : dict of reference name to TableSurface
        Each reference's surface map over its face.
    centres : dict of reference name to (2,) ndarray, mm
        Where on each reference's plane its map is centred (under its first touch at home).
    probe_ball : (3,) ndarray, mm
        The true probe ball (the truth's).
    nominal : ReferenceSetup
        The set-up as the controller knows it (what it was drawn from).
    """

    setup: ReferenceSetup
    levels: dict[tuple[int, int], float]
    maps: dict[str, TableSurface]
    centres: dict[str, np.ndarray]
    probe_ball: np.ndarray
    nominal: ReferenceSetup

    def surface(self, reference: str, level: tuple[int, int], contacts: np.ndarray) -> np.ndarray:
        """Where the true surface is along its normal under ``contacts`` (m, 3) mm in {W}: (m,), mm."""
        axes = self.setup.reference(reference).plane_axes()
        local = np.atleast_2d(contacts) @ axes.T - self.centres[reference]
        return self.levels[level] + self.maps[reference].deviation(local)


def draw_true_references(
    setup: ReferenceSetup, model: Geometry, truth: Geometry, rng: np.random.Generator | int | None = None
) -> TrueReferences:
    """A placement of ``setup``'s references and mountings, seeded; the levels where ``model`` at home puts them."""
    rng = np.random.default_rng(rng)
    values: dict[str, float] = {}
    for mounting in setup.mountings:
        for axis, name in enumerate(mounting.parameters):
            values[name] = float(mounting.ball[axis] + rng.normal(0.0, MOUNTING_SD))
    for square in setup.squares:
        values[f"{square.name}.turn"] = float(rng.normal(0.0, SQUARE_TURN_SD))
        values[f"{square.name}.squareness"] = float(rng.uniform(-1.0, 1.0) * square.squareness_rad)
    true_setup = with_unknowns(setup, values)
    home = np.asarray(model.home_pose, dtype=float)
    levels, centres = {}, {}
    for t, touch in enumerate(setup.touches):
        reference = setup.reference(touch.reference)
        ball = setup.mounting(touch.mounting).ball_in(model)
        contact = home[3:] + rotation_matrix(home[:3]) @ ball
        centres.setdefault(reference.name, reference.plane_axes() @ contact)
        for lv, level in enumerate(touch.levels):
            levels[(t, lv)] = float(reference.normal @ contact + level + rng.normal(0.0, LEVEL_SD))
    placed = set()  # length standards: the true separations are the standards' (within their uncertainty)
    for standard in setup.standards:
        for t, touch in enumerate(setup.touches):
            if touch.reference != standard.reference:
                continue
            lower, upper = (t, touch.levels.index(standard.lower)), (t, touch.levels.index(standard.upper))
            separation = standard.separation + rng.normal(0.0, standard.uncertainty)
            if upper not in placed:
                levels[upper] = levels[lower] + separation
            else:
                levels[lower] = levels[upper] - separation
            placed |= {lower, upper}
    maps = {r.name: TableSurface((r.side, r.side), r.flatness, rng) for r in setup.references}
    return TrueReferences(true_setup, levels, maps, centres, np.array(truth.probe_ball), setup)


class SetupBench:
    """A virtual machine on the virtual lab's true references: a :class:`calib.acquisition.hardware.SetupMachine`.

    The operator's steps place the true references and mount the true indicators; a
    reading is the plunger's travel from mid-travel to where its tip meets the true
    surface (map included) along the true mounting's axis, with the indicator's noise
    and resolution, saturated at the travel's ends: the virtual machine's indicator
    model (:class:`testbed.emulation.IndicatorModel`) on the reference's face, its noise
    stream seeded by ``rng``. Motion, encoders, time and the log
    are the wrapped machine's (a virtual one: its ``pose()`` is the truth).
    """

    def __init__(
        self,
        machine: VirtualMachine,
        references: TrueReferences,
        noise: float,
        resolution: float,
        travel: float,
        rng: np.random.Generator | int | None = None,
    ) -> None:
        self.machine, self.references = machine, references
        sensing = HardwareOptions(indicator_noise=noise, indicator_resolution=resolution, indicator_travel=travel)
        self.indicator = IndicatorModel(sensing, rng)
        self._level: tuple[int, int] | None = None
        self._mounting: str | None = None

    def place_reference(self, name: str, level: float = 0.0) -> None:
        setup = self.references.setup
        found = [
            (t, lv)
            for t, touch in enumerate(setup.touches)
            if touch.reference == name
            for lv, value in enumerate(touch.levels)
            if math.isclose(value, level, abs_tol=1e-9)
        ]
        if not found:
            raise HexcalError(f"place_reference: set-up {setup.name!r} has no reference {name!r} at level {level:g} mm")
        self._level = found[0]
        self.machine.idle(self.machine.imperfections.timing.table_change_s)
        self.machine.log_event(f"operator: placed {name} at level {level:g} mm")

    def mount_indicators(self, mount: str) -> None:
        names = [mounting.name for mounting in self.references.setup.mountings]
        if mount not in names:
            raise HexcalError(f"mount: set-up {self.references.setup.name!r} mounts {names}, not {mount!r}")
        self._mounting = mount
        self.machine.idle(self.machine.imperfections.timing.mount_s)
        self.machine.log_event(f"operator: mounted the {mount}")

    def read_indicators(self) -> IndicatorReadings:
        if self._level is None or self._mounting is None:
            raise HexcalError("read_indicators: place a reference and mount an indicator first")
        self.machine.idle(self.machine.imperfections.timing.dwell_s)
        real, (t, lv) = self.references.setup, self._level
        reference, mounting = real.reference(real.touches[t].reference), real.mounting(self._mounting)
        ball = self.references.probe_ball if mounting.name == PROBE else mounting.ball
        pose = self.machine.pose()
        R = rotation_matrix(pose[:3])
        surface = functools.partial(self.references.surface, reference.name, (t, lv))
        tip, axis = pose[3:] + R @ ball, R @ np.asarray(mounting.axis, dtype=float)
        values, in_travel = self.indicator.read_surface(tip, axis, reference.normal, surface)
        return IndicatorReadings(values, in_travel)

    def __getattr__(self, name: str):
        return getattr(self.machine, name)


def certify(
    true_references: TrueReferences,
    reference: str,
    uncertainty: float = 0.3e-3,
    spacing: float = 25.0,
    rng: np.random.Generator | int | None = None,
) -> Certificate:
    """A calibration certificate of a true reference: its map surveyed on a grid, each node off by N(0, uncertainty)."""
    rng = np.random.default_rng(rng)
    side = true_references.setup.reference(reference).side
    nodes = np.arange(-0.5 * side, 0.5 * side + 1e-9, spacing)
    grid = np.stack(np.meshgrid(nodes, nodes, indexing="ij"), axis=-1).reshape(-1, 2)
    surveyed = true_references.maps[reference].deviation(grid) + rng.normal(0.0, uncertainty, len(grid))
    return Certificate(nodes, nodes, surveyed.reshape(len(nodes), -1), uncertainty, true_references.centres[reference])


def with_certificates(setup: ReferenceSetup, certificates: dict[str, Certificate]) -> ReferenceSetup:
    """``setup`` with each named reference's certificate."""
    references = tuple(
        dataclasses.replace(r, certificate=certificates[r.name]) if r.name in certificates else r
        for r in setup.references
    )
    return dataclasses.replace(setup, references=references)


class ScrewCompensated:
    """A machine commanded through a controller's screw compensation: the motor that puts each nut where asked.

    Wraps any :class:`calib.acquisition.hardware.Machine`; encoders read back in nut travel. What a
    calibration with the lead or periodic model hands the controller in its machine file (``[controller]
    lead1…6``, ``lead_sin1…6``, ``lead_cos1…6``; LinuxCNC's ``COMP_FILE`` per joint:
    :func:`calib.machine.linuxcnc.compensation_files`).
    """

    def __init__(self, machine, screws: ScrewCompensation) -> None:
        self.machine, self.screws = machine, screws

    def move_legs(self, path: np.ndarray, feed_rate: float | None = None):
        path = self.screws.motor(path)
        return self.machine.move_legs(path) if feed_rate is None else self.machine.move_legs(path, feed_rate)

    def read_encoders(self) -> np.ndarray:
        return self.screws.nut(self.machine.read_encoders())

    def __getattr__(self, name: str):
        return getattr(self.machine, name)


def measure_on_twin(
    truth: Geometry,
    model: Geometry,
    true_references: TrueReferences,
    rows: SetupRows,
    options,
    imperfections,
    seed: int,
) -> SetupData:
    """The set-up's procedure (:func:`calib.run.procedure.run_procedure`,
    :class:`calib.run.setup_procedure.SetupVisits`) along ``rows``, commanded with ``model``, on a fresh
    kinematic twin of ``truth`` (HardwareOptions ``options``, imperfections, seeded) placed on
    ``true_references`` (:class:`SetupBench`): the rows it measured."""
    from ..twin import KinematicTwin

    noise, resolution, travel = options.indicator_noise, options.indicator_resolution, options.indicator_travel
    with KinematicTwin(truth, options, rng=seed, imperfections=imperfections) as twin:
        visits = SetupVisits(model, true_references.nominal, rows, travel)
        run_procedure(SetupBench(twin, true_references, noise, resolution, travel, seed), visits)
        return visits.data()
