"""``hexcal observe`` and ``hexcal design``: what a set-up can identify, and the configurations to visit."""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING

from calib import defaults
from calib.cli import common
from calib.errors import HexcalError
from calib.machine.geometry import Geometry, shared_joints
from calib.setup.constraints import DEFAULT_CONSTRAINT, ConstraintOperator
from calib.setup.planes import (
    DEFAULT_PER_PLANE,
    DEFAULT_PLANES,
    CalibrationSetup,
    ConstraintPlane,
    by_constraint,
    default_planes,
    design_size,
)

if TYPE_CHECKING:  # for the annotations only: a command loads what it uses
    from calib.estimation.use import UseConditions
    from calib.machine.workspace import Workspace
    from calib.setup.budget import ErrorBudget


def _planes_from_args(args: argparse.Namespace, operator: ConstraintOperator) -> list[ConstraintPlane]:
    if args.heights is not None:
        if not args.heights:
            raise HexcalError("--heights: expected at least one table height in mm")
        planes = default_planes(operator, len(args.heights), tilt=args.tilt)
        return [ConstraintPlane(h, d.held_tilt) for h, d in zip(args.heights, planes, strict=True)]
    return default_planes(operator, design_size(operator.name, args.planes)[0], span=args.span, tilt=args.tilt)


def _setup_from_args(args: argparse.Namespace) -> CalibrationSetup:
    return CalibrationSetup(
        table_size=(args.table_size, args.table_size),
        joint_limit_deg=args.joint_limit,
        indicator_noise=args.indicator_noise * 1e-3,
        indicator_resolution=args.indicator_resolution * 1e-3,
    )


def _plate_inputs(args: argparse.Namespace):
    """The plate's design inputs of the options: the machine, the operator, the planes and the set-up."""
    geometry = Geometry.load(args.machine)
    if args.redefine_base:
        geometry, angle = geometry.with_base_x_toward_b2()
        print(f"{{B}} re-defined (paper eq. 21): X_B toward b2, table frame turned by {angle:.6g} rad")
    operator = ConstraintOperator.from_name(args.constraint or DEFAULT_CONSTRAINT)
    return geometry, operator, _planes_from_args(args, operator), _setup_from_args(args)


def _search_options(args: argparse.Namespace, setup: CalibrationSetup, progress: bool) -> dict[str, object]:
    """The design search's options: the free and the fixed parameters (None: all, proposed), the set-up, the seed,
    the progress lines (or none)."""
    free, fixed = (common.csv_list(text) if text is not None else None for text in (args.free, args.fix))
    progress_lines = common.progress_printer(progress)
    return {"free": free, "setup": setup, "fixed": fixed, "rng": args.seed, "progress": progress_lines}


def _design_tables(out: Path) -> dict[str, object]:
    """The design folder written and its design.toml's tables (``--json``)."""
    from calib.design.folder import DESIGN_FILE

    return {"folder": str(out), **tomllib.loads((out / DESIGN_FILE).read_text(encoding="utf-8"))}


def run_observe(args: argparse.Namespace) -> int:
    from calib.design import design_configurations  # the design search (scipy.optimize): loaded by its commands only

    common.plate_alias(args)
    if args.setup:
        return run_observe_setup(args)
    geometry, operator, planes, setup = _plate_inputs(args)
    design = design_configurations(geometry, operator, planes, None, **_search_options(args, setup, args.verbose))
    greedy = [s.rank for s in design.history if s.phase == "greedy"]
    if args.json:
        common.print_json(
            {
                **design.report.to_dict(),
                "machine": geometry.name,
                "constraint": operator.name,
                "free": list(design.free),
                "planes": [p.to_dict() for p in design.planes],
                "configurations": int(design.plane_of.size),
                "greedy_configurations": len(greedy),
                "rank_history": [s.rank for s in design.history],
            }
        )
        return common.EXIT_OK
    print(
        f"machine {geometry.name}, constraint {operator.name}, free vector F = {list(design.free)}, "
        f"{len(design.planes)} plane(s)"
    )
    for index, plane in enumerate(design.planes):
        print(f"  plane {index}: table at {plane.table_height:g} mm, held tilt {list(plane.held_tilt)} rad")
    print(
        f"greedy QR design: {len(greedy)} configurations beyond the plane centres; rank after each: "
        + " ".join(str(rank) for rank in greedy)
    )
    print(design.report.format())
    return common.EXIT_OK


def run_design(args: argparse.Namespace) -> int:
    from calib.design import cached_design
    from calib.design.folder import save_design

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise HexcalError(f"--out {out}: exists and is not a folder")
    if out.exists() and any(out.iterdir()) and not args.force:
        raise HexcalError(f"--out {out}: the folder exists and is not empty (use --force to replace it)")
    common.plate_alias(args)
    if args.setup:
        return run_design_setup(args, out)
    geometry, operator, planes, setup = _plate_inputs(args)
    # the assessment's numbers, checked before the design
    budget = common.error_budget(vars(args), table_side=min(setup.table_size))
    tolerance = args.tolerance_um * 1e-3 if args.tolerance_um is not None else None
    per_plane = design_size(operator.name, per_plane=args.per_plane)[1]
    print(
        f"designing {per_plane} configurations on each of {len(planes)} plane(s) for "
        f"{operator.name} on {geometry.name} …",
        file=sys.stderr,
        flush=True,
    )
    options = _search_options(args, setup, True)
    # the design these inputs compute: a run or an earlier `hexcal design` may have searched it (the user's cache)
    design = cached_design(
        geometry, operator.name, planes, per_plane, options.pop("rng"), options.pop("progress"), **options
    )
    save_design(design, out)  # replaces an existing folder only once the new one is complete
    extra = design.report.gauge.beyond_structural()
    if extra and args.fix is None:
        print(
            f"warning: this design leaves {list(extra)} unobservable beyond the set-up's structural gauge; "
            "they are fixed at their design values. Add configurations or planes.",
            file=sys.stderr,
        )
    indices = design.indices()
    errors = design.standard_errors()
    print(f"design written to {out}")
    print(
        f"  rank {design.report.rank} of {len(design.report.parameters)}; gauge "
        f"{list(design.report.gauge.fixed)}; {design.plane_of.size} configurations"
    )
    print(
        f"  condition number {indices.condition_number:.4g}; O1 {indices.O1:.4g}, O2 {indices.O2:.3g}, "
        f"O3 {indices.O3:.4g}, O4 {indices.O4:.3g}, O5 {indices.O5:.4g}"
    )
    worst = max(errors, key=errors.get)
    print(
        f"  predicted standard errors (σ = {design.setup.measurement_sigma * 1e3:.3g} µm per reading, table and "
        f"screws aside): largest {worst} {errors[worst] * 1e3:.3g} µm; probe height over the table "
        f"≤ {design.height_standard_errors().max() * 1e3:.3g} µm"
    )
    use = common.use_conditions(vars(args), lost_motion=budget.lost_motion)
    assessment = design.assessment(budget, common.workspace_of(args.workspace), tolerance, use=use)
    if assessment.predicted is not None:
        print(
            f"  accuracy over the working volume, predicted under the full error model (table {args.flatness:g} µm "
            f"P-V, screws {budget.lead_ppm:g} ppm): {assessment.predicted.max_um:.3g} µm "
            f"(95 %; tolerance {assessment.tolerance * 1e3:g} µm)"
        )
    for problem in assessment.problems:
        print(f"hexcal: warning: this design cannot support a calibration: {problem}", file=sys.stderr)
    common.print_json(  # design.toml's tables, and what the design promises
        {
            **_design_tables(out),
            "standard_errors_um": {name: value * 1e3 for name, value in errors.items()},
            "accuracy": assessment.predicted.to_dict() if assessment.predicted is not None else None,
            "problems": list(assessment.problems),
        }
    )
    return common.EXIT_OK


class _Given(argparse.Action):
    """Store the option's value and note it as given: a set-up design refuses the plate's options by name, and
    an option left at its default is not one the user gave."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        NOTED.add(self.dest)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        setattr(namespace, self.dest, values)
        setattr(namespace, GIVEN, {*getattr(namespace, GIVEN, ()), self.dest})


#: The namespace attribute that holds the options given on the command line (:class:`_Given`), and the options
#: noted so (any other is given when it is not None or False, its default).
GIVEN = "given_plate_options"
NOTED: set[str] = set()


#: Options of the plate's design a set-up design has no use for, and why (``--setup`` refuses them by name).
NOT_WITH_SETUP = {
    "planes": "its levels are each touch's own",
    "heights": "its levels are each touch's own",
    "span": "its levels are each touch's own",
    "per_plane": "its configurations per level are each touch's own",
    "tilt": "C3's held tilt: its references hold none",
    "free": "its fit estimates every unknown beyond the structural gauge",
    "fix": "its fit estimates every unknown beyond the structural gauge",
    "redefine_base": "its references' normals are given in {W}, which that turns",
    "table_size": "its references carry their own side",
    "flatness": "its references carry their own flatness",
    "joint_limit": "its design keeps to the legs' stroke",
    "tolerance_um": "its design states no verdict (identify --setup and commission --setup do)",
}


def _refuse_plate_options(args: argparse.Namespace) -> None:
    """``--setup`` with an option only the plate's design uses: refused by name, never silently ignored."""
    noted = getattr(args, GIVEN, set())
    given = [
        name
        for name in NOT_WITH_SETUP
        if (name in noted if name in NOTED else getattr(args, name, None) not in (None, False))
    ]
    if given:
        options = ", ".join(f"--{name.replace('_', '-')}" for name in given)
        reasons = "; ".join(f"--{name.replace('_', '-')}: {NOT_WITH_SETUP[name]}" for name in given)
        raise HexcalError(
            f"--setup {args.setup} with {options}: a set-up names its own levels and configurations (each "
            f"[[touch]]'s levels and per_level in its file; hexcal setup {args.setup} lists them), and "
            f"{reasons}; give the option without --setup, or edit the set-up"
        )


def _sensing_option(parser: argparse.ArgumentParser, name: str, help: str, **kwargs) -> None:
    """A sensing option ``--NAME`` in µm, its default the sensing's."""
    parser.add_argument(f"--{name.replace('_', '-')}", type=float, default=common.sensing_um(name), help=help, **kwargs)


def _add_design_options(parser: argparse.ArgumentParser) -> None:
    table = CalibrationSetup()
    option = parser.add_argument
    option("--machine", default="pmc-design", help="embedded name or machine file")
    option(
        "--constraint",
        choices=["C1", "C3", "c1", "c3"],
        help=f"the plate with 1 or 3 indicators (default {DEFAULT_CONSTRAINT})",
    )
    option(
        "--setup",
        metavar="NAME|FILE",
        help="a set-up of references (hexcal setup; e.g. plate+square): one design over all its references, "
        "with the indicator's and screws' options and --workspace; the plate's options (--planes, --per-plane, "
        "--heights, --span, --tilt, --free, --fix, --table-size, --joint-limit, --flatness, --tolerance-um, "
        "--redefine-base) are refused: the set-up names its own levels and configurations "
        "(plate is --constraint C1, plate-3 --constraint C3; default: none: the plate of --constraint)",
    )
    option("--free", help="free vector F, comma-separated (e.g. px,py,wz); default all")
    option(
        "--planes",
        type=int,
        action=_Given,
        help=f"number of constraint planes (default {by_constraint(DEFAULT_PLANES)})",
    )
    option(
        "--heights",
        type=common.float_list,
        help="table heights in mm, instead of --planes (default: --planes heights spread over the stroke)",
    )
    option("--span", type=float, default=100.0, action=_Given, help="planes spread over ±SPAN mm")
    option("--tilt", type=float, default=0.03, action=_Given, help="held tilt of C3 planes, rad")
    option("--table-size", type=float, default=table.table_size[0], action=_Given, help="table side, mm")
    option("--joint-limit", type=float, default=table.joint_limit_deg, action=_Given, help="joint angle limit, degrees")
    _sensing_option(parser, "indicator_noise", "reading noise σ, µm")
    _sensing_option(parser, "indicator_resolution", "reading quantum, µm")
    option("--fix", help="gauge: parameters to fix, comma-separated (default: proposed)")
    option("--redefine-base", action="store_true", help="re-define {B} with X_B toward b2 first (paper eq. 21)")
    option("--seed", type=int, default=0, help="seed of the optimiser")


def _setup_data(setup, geometry: Geometry, assessment) -> dict[str, object]:
    """What a set-up's data determine (``hexcal setup``, ``observe --setup``, ``design --setup`` alike)."""
    from calib.estimation.setup_fit import SETUP_CAVEAT

    return {
        "setup": setup.name,
        "description": setup.description,
        "machine": geometry.name,
        "references": [r.name for r in setup.references],
        "mountings": [m.name for m in setup.mountings],
        "equations": assessment.equations,
        "unknowns": assessment.unknowns,
        "rank": assessment.rank,
        "null_space": [
            {name: round(float(v), 4) for name, v in zip(assessment.names, direction, strict=True) if abs(v) > 0.05}
            for direction in assessment.null_space.T
        ],
        "predicted": assessment.accuracy.to_dict() if assessment.accuracy is not None else None,
        "caveat": SETUP_CAVEAT,
    }


def _print_setup(data: dict[str, object], setup, assessment) -> None:
    print(f"set-up {setup.name}: {setup.description}")
    for touch in setup.touches:
        print(
            f"  {touch.mounting} on {touch.reference} at level(s) {list(touch.levels)} mm, "
            f"{touch.per_level} configurations each"
        )
    print(
        f"machine {data['machine']}: {assessment.equations} equations, {assessment.unknowns} unknowns beyond the "
        f"structural gauge, rank {assessment.rank}"
    )
    for direction in data["null_space"]:
        print(f"  undetermined: {direction}")
    accuracy = assessment.accuracy
    if accuracy is not None:
        print(
            f"predicted accuracy over the working volume {accuracy.max_um:.3g} µm (95th percentile of the largest "
            f"tool-point error; X {accuracy.x_um:.3g}, Y {accuracy.y_um:.3g}, Z {accuracy.z_um:.3g} µm; largest 1σ "
            f"{accuracy.sigma_max_um:.3g} µm)"
        )
        print(f"  {data['caveat']}")


def run_setup(args: argparse.Namespace) -> int:
    """``hexcal setup NAME|FILE``: a set-up's references, mountings and touches, and what its data determine."""
    from calib.design.mixed import design_rows
    from calib.estimation.setup_fit import assess_setup
    from calib.setup.references import PLATE_CONSTRAINTS, SETUPS, ReferenceSetup

    if args.setup in PLATE_CONSTRAINTS and args.setup not in SETUPS:
        constraint = PLATE_CONSTRAINTS[args.setup]
        raise HexcalError(
            f"{args.setup}: the plate read by three indicators at once is the run of --constraint {constraint}; "
            f"hexcal observe --constraint {constraint} says what its data determine"
        )
    setup = ReferenceSetup.load(args.setup)
    geometry = Geometry.load(args.machine)
    budget, workspace, use = _setup_declaration(args)
    rows = design_rows(geometry, setup, args.seed, budget)  # designed as hexcal design --setup would
    assessment = assess_setup(geometry, setup, rows, budget=budget, workspace=workspace, use=use)
    data = _setup_data(setup, geometry, assessment)
    if args.json:
        common.print_json(data)
        return common.EXIT_OK
    _print_setup(data, setup, assessment)
    return common.EXIT_OK


def _setup_declaration(args: argparse.Namespace) -> tuple[ErrorBudget, Workspace | None, UseConditions]:
    """A set-up's error budget, workspace and machine at use from the options (``hexcal setup``, ``--setup``).

    The budget takes the options a set-up shares with the plate's (the sensing's defaults, the backlash estimated
    as the set-up fit does): the indicator's noise and resolution, the screws' declared lead; the machine at use
    the rest (the play the fit estimates is still met at use; the screws' lead sets the periodic error's period).
    """
    options = ("indicator_noise", "indicator_resolution", "lead_ppm", "lead_periodic_um")
    budget = common.error_budget(vars(args), options, lost_motion=0.0)
    return budget, common.workspace_of(getattr(args, "workspace", None)), common.use_conditions(vars(args))


def _designed_setup(args: argparse.Namespace):
    """``--setup``: the set-up, the design model, its mixed design, what that design determines and the error
    budget it was assessed under."""
    from calib.design.mixed import design_setup
    from calib.estimation.setup_fit import assess_setup
    from calib.setup.references import ReferenceSetup

    if args.constraint is not None:
        raise HexcalError(
            f"--setup {args.setup} with --constraint {args.constraint}: a set-up names its references and "
            "indicators itself (the plate with one indicator is --setup plate); give one of them"
        )
    _refuse_plate_options(args)
    budget, workspace, use = _setup_declaration(args)
    setup = ReferenceSetup.load(args.setup)
    geometry = Geometry.load(args.machine)
    setup.check_on(geometry)  # refused before "designing" is said (design_setup checks it too)
    print(f"designing over set-up {setup.name} on {geometry.name} …", file=sys.stderr, flush=True)
    design = design_setup(geometry, setup, rng=args.seed, budget=budget, progress=common.progress_printer(True))
    assessment = assess_setup(geometry, setup, design.rows, budget=budget, workspace=workspace, use=use)
    return setup, geometry, design, assessment, budget


def _tied_comparison(setup, geometry: Geometry, rows, budget=None) -> dict[str, object] | None:
    """What tying a machine's shared joints (one point each, fewer parameters) changes over the same rows."""
    from calib.estimation.setup_fit import assess_setup

    shared = shared_joints(geometry)
    if geometry.tied or not (shared["base"] or shared["platform"]):
        return None
    tied = assess_setup(geometry.with_shared_joints_tied(), setup, rows, budget=budget)
    return {
        "shared": shared,
        "unknowns": tied.unknowns,
        "rank": tied.rank,
        "predicted": tied.accuracy.to_dict() if tied.accuracy is not None else None,
    }


def run_observe_setup(args: argparse.Namespace) -> int:
    setup, geometry, design, assessment, budget = _designed_setup(args)
    data = {**_setup_data(setup, geometry, assessment), "condition_number": design.condition_number}
    tied = _tied_comparison(setup, geometry, design.rows, budget)
    if tied is not None:
        data["shared_joints_tied"] = tied
    if args.json:
        common.print_json(data)
        return common.EXIT_OK
    _print_setup(data, setup, assessment)
    if tied is not None:
        predicted = tied["predicted"]["max_um"] if tied["predicted"] else None
        print(
            f"with the shared joints tied (legs {tied['shared']}; hexcal machine tie): {tied['unknowns']} unknowns, "
            f"rank {tied['rank']}"
            + (f", predicted accuracy {predicted:.3g} µm" if predicted is not None else "")
            + f" (separate: {assessment.unknowns} unknowns"
            + (f", {assessment.accuracy.max_um:.3g} µm)" if assessment.accuracy is not None else ")")
        )
    print(f"mixed design: condition number {design.condition_number:.4g} ({design.wall:.1f} s)")
    return common.EXIT_OK


def run_design_setup(args: argparse.Namespace, out: Path) -> int:
    from calib.design.mixed import save_setup_design

    setup, geometry, design, assessment, _ = _designed_setup(args)
    save_setup_design(design, geometry, out, source=str(args.setup), seed=args.seed, assessment=assessment)
    data = _setup_data(setup, geometry, assessment)
    if args.json:
        common.print_json({**_design_tables(out), "assessment": data})
        return common.EXIT_OK
    print(f"set-up design written to {out}: {len(design.rows.poses)} configurations")
    _print_setup(data, setup, assessment)
    print(f"  condition number {design.condition_number:.4g} ({design.wall:.1f} s)")
    return common.EXIT_OK


def add_parsers(commands) -> None:
    observe = commands.add_parser(
        "observe",
        help="which parameters a set-up can identify (greedy QR design, rank, null space)",
        handler=run_observe,
    )
    _add_design_options(observe)
    common.add_json_option(observe, "the observability report")

    setup = commands.add_parser(
        "setup",
        help="a set-up of references (plate, square faces) and mountings: what its data determine",
        handler=run_setup,
    )
    setup.add_argument(
        "setup", metavar="NAME|FILE", help=f"an embedded set-up ({', '.join(defaults.EMBEDDED_SETUPS)}) or a setup.toml"
    )
    setup.add_argument("--machine", default="pmc-design", help="machine file or embedded name")
    setup.add_argument("--seed", type=int, default=0, help="seed of the configurations drawn on faces")
    common.add_accuracy_options(setup, accept=False, verdict=False)  # what its data determine: no verdict
    common.add_json_option(setup, "what the set-up determines")

    design = commands.add_parser("design", help="design calibration configurations into a folder", handler=run_design)
    _add_design_options(design)
    option = design.add_argument
    option(
        "--per-plane",
        type=int,
        action=_Given,
        help=f"configurations per plane (default {by_constraint(DEFAULT_PER_PLANE)})",
    )
    option("--out", required=True, help="design folder to write")
    option("--force", action="store_true", help="replace an existing folder")
    _sensing_option(design, "flatness", "table P-V, µm", action=_Given)
    common.add_accuracy_options(design, accept=False)
    common.add_json_option(design, "design.toml's tables, the predicted standard errors and accuracy, and the problems")
