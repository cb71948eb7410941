"""``hexcal observe`` and ``hexcal design``: what a set-up can identify, and the configurations to visit."""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

from calib import defaults
from calib.cli.common import (
    EXIT_OK,
    Formatter,
    add_accuracy_options,
    add_json_option,
    csv_list,
    float_list,
    plate_alias,
    print_json,
    progress_printer,
    sensing_um,
)
from calib.errors import HexcalError
from calib.machine.geometry import Geometry
from calib.setup.constraints import DEFAULT_CONSTRAINT, ConstraintOperator
from calib.setup.planes import CalibrationSetup, ConstraintPlane, default_planes


def _planes_from_args(args: argparse.Namespace, operator: ConstraintOperator) -> list[ConstraintPlane]:
    if args.heights is not None:
        if not args.heights:
            raise HexcalError("--heights: expected at least one table height in mm")
        planes = default_planes(operator, len(args.heights), tilt=args.tilt)
        return [ConstraintPlane(h, d.held_tilt) for h, d in zip(args.heights, planes, strict=True)]
    return default_planes(operator, args.planes, span=args.span, tilt=args.tilt)


def _setup_from_args(args: argparse.Namespace) -> CalibrationSetup:
    return CalibrationSetup(
        table_size=(args.table_size, args.table_size),
        joint_limit_deg=args.joint_limit,
        indicator_noise=args.indicator_noise * 1e-3,
        indicator_resolution=args.indicator_resolution * 1e-3,
    )


def _load_for_design(args: argparse.Namespace):
    geometry = Geometry.load(args.machine)
    if args.redefine_base:
        geometry, angle = geometry.with_base_x_toward_b2()
        print(f"{{B}} re-defined (paper eq. 21): X_B toward b2, table frame turned by {angle:.6g} rad")
    operator = ConstraintOperator.from_name(args.constraint or DEFAULT_CONSTRAINT)
    free = csv_list(args.free) if args.free is not None else None
    fixed = csv_list(args.fix) if args.fix is not None else None
    return geometry, operator, free, fixed


def run_observe(args: argparse.Namespace) -> int:
    from calib.design import design_configurations  # the design search (scipy.optimize): loaded by its commands only

    plate_alias(args)
    if args.setup:
        return run_observe_setup(args)
    geometry, operator, free, fixed = _load_for_design(args)
    design = design_configurations(
        geometry,
        operator,
        _planes_from_args(args, operator),
        None,
        free=free,
        setup=_setup_from_args(args),
        fixed=fixed,
        rng=args.seed,
        progress=progress_printer(args.verbose),
    )
    report = design.report
    greedy = sum(1 for s in design.history if s.phase == "greedy")
    if args.json:
        data = report.to_dict()
        data.update(
            {
                "machine": geometry.name,
                "constraint": operator.name,
                "free": list(design.free),
                "planes": [p.to_dict() for p in design.planes],
                "configurations": int(design.plane_of.size),
                "greedy_configurations": greedy,
                "rank_history": [s.rank for s in design.history],
            }
        )
        print_json(data)
        return EXIT_OK
    print(
        f"machine {geometry.name}, constraint {operator.name}, free vector F = {list(design.free)}, "
        f"{len(design.planes)} plane(s)"
    )
    for index, plane in enumerate(design.planes):
        print(f"  plane {index}: table at {plane.table_height:g} mm, held tilt {list(plane.held_tilt)} rad")
    print(
        f"greedy QR design: {greedy} configurations beyond the plane centres; rank after each: "
        + " ".join(str(s.rank) for s in design.history if s.phase == "greedy")
    )
    print(report.format())
    return EXIT_OK


def run_design(args: argparse.Namespace) -> int:
    from calib.design import design_configurations
    from calib.design.folder import DESIGN_FILE, save_design

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise HexcalError(f"--out {out}: exists and is not a folder")
    if out.exists() and any(out.iterdir()) and not args.force:
        raise HexcalError(f"--out {out}: the folder exists and is not empty (use --force to replace it)")
    plate_alias(args)
    if args.setup:
        return run_design_setup(args, out)
    geometry, operator, free, fixed = _load_for_design(args)
    planes = _planes_from_args(args, operator)
    accuracy = _accuracy_from_args(args, _setup_from_args(args))  # its numbers checked before the design
    print(
        f"designing {args.per_plane} configurations on each of {len(planes)} plane(s) for "
        f"{operator.name} on {geometry.name} …",
        file=sys.stderr,
        flush=True,
    )
    design = design_configurations(
        geometry,
        operator,
        planes,
        args.per_plane,
        free=free,
        setup=_setup_from_args(args),
        fixed=fixed,
        rng=args.seed,
        progress=progress_printer(True),
    )
    save_design(design, out)  # replaces an existing folder only once the new one is complete
    extra = design.report.gauge.beyond_structural()
    if extra and fixed is None:
        print(
            f"warning: this design leaves {list(extra)} unobservable beyond the set-up's structural gauge; "
            "they are fixed at their design values. Add configurations or planes.",
            file=sys.stderr,
        )
    indices = design.indices()
    errors = design.standard_errors()
    heights = design.height_standard_errors()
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
        f"≤ {heights.max() * 1e3:.3g} µm"
    )
    assessment = design.assessment(*accuracy)
    if assessment.predicted is not None:
        print(
            f"  accuracy over the working volume, predicted under the full error model (table {args.flatness:g} µm "
            f"P-V, screws {assessment_lead(args):g} ppm): {assessment.predicted.max_um:.3g} µm "
            f"(95 %; tolerance {assessment.tolerance * 1e3:g} µm)"
        )
    for problem in assessment.problems:
        print(f"hexcal: warning: this design cannot support a calibration: {problem}", file=sys.stderr)
    if args.json:  # design.toml's tables, and what the design promises
        print_json(
            {
                "folder": str(out),
                **tomllib.loads((out / DESIGN_FILE).read_text(encoding="utf-8")),
                "standard_errors_um": {name: value * 1e3 for name, value in errors.items()},
                "accuracy": assessment.predicted.to_dict() if assessment.predicted is not None else None,
                "problems": list(assessment.problems),
            }
        )
    return EXIT_OK


def assessment_lead(args: argparse.Namespace) -> float:
    return args.lead_ppm if args.lead_ppm is not None else defaults.sensing().lead_ppm


def _accuracy_from_args(args: argparse.Namespace, setup: CalibrationSetup):
    """(budget, workspace, tolerance) of a design's assessment, from its options."""
    from calib.machine.workspace import Workspace
    from calib.setup.budget import ErrorBudget

    budget = ErrorBudget(
        indicator_noise=setup.indicator_noise,
        indicator_resolution=setup.indicator_resolution,
        flatness=args.flatness * 1e-3,
        table_side=min(setup.table_size),
        lead_ppm=assessment_lead(args),
        **({"lead_periodic": args.lead_periodic_um * 1e-3} if args.lead_periodic_um is not None else {}),
    )
    workspace = Workspace(args.workspace[:3], args.workspace[3]) if args.workspace else None
    tolerance = args.tolerance_um * 1e-3 if args.tolerance_um is not None else None
    return budget, workspace, tolerance


#: The plate's sensing when neither --constraint nor --setup is given.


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


def _add_design_options(parser: argparse.ArgumentParser) -> None:
    table = CalibrationSetup()
    parser.add_argument("--machine", default="pmc-design", help="embedded name or machine file")
    parser.add_argument(
        "--constraint",
        choices=["C1", "C3", "c1", "c3"],
        help=f"the plate with 1 or 3 indicators (default {DEFAULT_CONSTRAINT})",
    )
    parser.add_argument(
        "--setup",
        metavar="NAME|FILE",
        help="a set-up of references (hexcal setup; e.g. plate+square): one design over all its references, "
        "with the indicator's and screws' options and --workspace; the plate's options (--planes, --per-plane, "
        "--heights, --span, --tilt, --free, --fix, --table-size, --joint-limit, --flatness, --tolerance-um, "
        "--redefine-base) are refused: the set-up names its own levels and configurations "
        "(plate is --constraint C1, plate-3 --constraint C3; default: none: the plate of --constraint)",
    )
    parser.add_argument("--free", help="free vector F, comma-separated (e.g. px,py,wz); default all")
    parser.add_argument("--planes", type=int, default=3, action=_Given, help="number of constraint planes")
    parser.add_argument(
        "--heights",
        type=float_list,
        help="table heights in mm, instead of --planes (default: --planes heights spread over the stroke)",
    )
    parser.add_argument("--span", type=float, default=100.0, action=_Given, help="planes spread over ±SPAN mm")
    parser.add_argument("--tilt", type=float, default=0.03, action=_Given, help="held tilt of C3 planes, rad")
    parser.add_argument("--table-size", type=float, default=table.table_size[0], action=_Given, help="table side, mm")
    parser.add_argument(
        "--joint-limit", type=float, default=table.joint_limit_deg, action=_Given, help="joint angle limit, degrees"
    )
    parser.add_argument(
        "--indicator-noise", type=float, default=sensing_um("indicator_noise"), help="reading noise σ, µm"
    )
    parser.add_argument(
        "--indicator-resolution", type=float, default=sensing_um("indicator_resolution"), help="reading quantum, µm"
    )
    parser.add_argument("--fix", help="gauge: parameters to fix, comma-separated (default: proposed)")
    parser.add_argument(
        "--redefine-base", action="store_true", help="re-define {B} with X_B toward b2 first (paper eq. 21)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the optimiser")


#: What a set-up's statement is, and is not yet.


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
    from calib.estimation.setup_fit import SETUP_CAVEAT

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
        print(f"  {SETUP_CAVEAT}")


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
    assessment = assess_setup(geometry, setup, design_rows(geometry, setup, args.seed))
    data = _setup_data(setup, geometry, assessment)
    if args.json:
        print_json(data)
        return EXIT_OK
    _print_setup(data, setup, assessment)
    return EXIT_OK


def _designed_setup(args: argparse.Namespace):
    """``--setup``: the set-up, the design model, its mixed design and what that design determines."""
    from calib.design.mixed import design_setup
    from calib.estimation.setup_fit import assess_setup
    from calib.setup.references import ReferenceSetup

    if args.constraint is not None:
        raise HexcalError(
            f"--setup {args.setup} with --constraint {args.constraint}: a set-up names its references and "
            "indicators itself (the plate with one indicator is --setup plate); give one of them"
        )
    _refuse_plate_options(args)
    budget, workspace = _setup_budget(args)
    setup = ReferenceSetup.load(args.setup)
    geometry = Geometry.load(args.machine)
    setup.check_on(geometry)  # refused before "designing" is said (design_setup checks it too)
    print(f"designing over set-up {setup.name} on {geometry.name} …", file=sys.stderr, flush=True)
    design = design_setup(geometry, setup, rng=args.seed, budget=budget, progress=progress_printer(True))
    return setup, geometry, design, assess_setup(geometry, setup, design.rows, budget=budget, workspace=workspace)


def _setup_budget(args: argparse.Namespace):
    """A set-up design's error budget and workspace from the options it shares with the plate's (the sensing's
    defaults, the backlash estimated as the set-up fit does): the indicator's noise and resolution, the screws'
    declared lead (``design``), where accuracy is claimed (``design``)."""
    from calib.machine.workspace import Workspace
    from calib.setup.budget import ErrorBudget

    given = {
        "indicator_noise": args.indicator_noise,
        "indicator_resolution": args.indicator_resolution,
        "lead_ppm": getattr(args, "lead_ppm", None),
        "lead_periodic": getattr(args, "lead_periodic_um", None),
    }
    micrometres = {"indicator_noise", "indicator_resolution", "lead_periodic"}
    budget = ErrorBudget(
        lost_motion=0.0,
        **{name: value * 1e-3 if name in micrometres else value for name, value in given.items() if value is not None},
    )
    spec = getattr(args, "workspace", None)
    return budget, Workspace(spec[:3], spec[3]) if spec else None


def _tied_comparison(setup, geometry: Geometry, rows, budget=None) -> dict[str, object] | None:
    """What tying a machine's shared joints (one point each, fewer parameters) changes over the same rows."""
    from calib.estimation.setup_fit import assess_setup
    from calib.machine.geometry import shared_joints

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
    setup, geometry, design, assessment = _designed_setup(args)
    data = {**_setup_data(setup, geometry, assessment), "condition_number": design.condition_number}
    tied = _tied_comparison(setup, geometry, design.rows, _setup_budget(args)[0])
    if tied is not None:
        data["shared_joints_tied"] = tied
    if args.json:
        print_json(data)
        return EXIT_OK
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
    return EXIT_OK


def run_design_setup(args: argparse.Namespace, out: Path) -> int:
    from calib.design.folder import DESIGN_FILE
    from calib.design.mixed import save_setup_design

    setup, geometry, design, assessment = _designed_setup(args)
    save_setup_design(design, geometry, out, source=str(args.setup), seed=args.seed, assessment=assessment)
    data = _setup_data(setup, geometry, assessment)
    if args.json:
        print_json(
            {"folder": str(out), **tomllib.loads((out / DESIGN_FILE).read_text(encoding="utf-8")), "assessment": data}
        )
        return EXIT_OK
    print(f"set-up design written to {out}: {len(design.rows.poses)} configurations")
    _print_setup(data, setup, assessment)
    print(f"  condition number {design.condition_number:.4g} ({design.wall:.1f} s)")
    return EXIT_OK


def add_parsers(commands) -> None:
    observe = commands.add_parser(
        "observe",
        help="which parameters a set-up can identify (greedy QR design, rank, null space)",
        formatter_class=Formatter,
    )
    _add_design_options(observe)
    add_json_option(observe, "the observability report")
    observe.set_defaults(handler=run_observe)

    setup = commands.add_parser(
        "setup",
        help="a set-up of references (plate, square faces) and mountings: what its data determine",
        formatter_class=Formatter,
    )
    setup.add_argument(
        "setup", metavar="NAME|FILE", help=f"an embedded set-up ({', '.join(defaults.EMBEDDED_SETUPS)}) or a setup.toml"
    )
    setup.add_argument("--machine", default="pmc-design", help="machine file or embedded name")
    setup.add_argument("--seed", type=int, default=0, help="seed of the configurations drawn on faces")
    add_json_option(setup, "what the set-up determines")
    setup.set_defaults(handler=run_setup)

    design = commands.add_parser(
        "design", help="design calibration configurations into a folder", formatter_class=Formatter
    )
    _add_design_options(design)
    design.add_argument("--per-plane", type=int, default=60, action=_Given, help="configurations per plane")
    design.add_argument("--out", required=True, help="design folder to write")
    design.add_argument("--force", action="store_true", help="replace an existing folder")
    design.add_argument("--flatness", type=float, default=sensing_um("flatness"), action=_Given, help="table P-V, µm")
    add_accuracy_options(design, accept=False)
    add_json_option(design, "design.toml's tables, the predicted standard errors and accuracy, and the problems")
    design.set_defaults(handler=run_design)
