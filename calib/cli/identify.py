"""``hexcal identify``, ``hexcal validate`` and ``hexcal report``: from measurement files to results.

``validate`` checks a calibrated machine: a validation line (``--data``, ``--virtual``), a ballbar circle
against the model's prediction (``--ballbar``), a ballbar plan written (``--plan-ballbar``) and its traces
held to their bands (``--ballbar … --plan``, :mod:`calib.checks.ballbar_plan`).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from pathlib import Path

import numpy as np

from calib import defaults
from calib.acquisition.measurements import SETUP_COLUMNS, read_measurements
from calib.cli import common
from calib.errors import HexcalError
from calib.files import check_output, write_text_atomic
from calib.machine.geometry import Geometry


def _is_setup_file(path: str) -> bool:
    """Whether the measurement file at ``path`` is a set-up's (its header ends ``reference,mounting``).

    An unreadable file counts as one: the set-up's reading names what is wrong with it.
    """
    try:
        with open(path, encoding="utf-8") as stream:
            header = tuple(stream.readline().strip().split(","))
    except (OSError, UnicodeDecodeError):
        return True
    return header[-2:] == SETUP_COLUMNS


def run_identify(args: argparse.Namespace) -> int:
    from calib.estimation.identification import identify
    from calib.estimation.setup_fit import SETUP_CAVEAT
    from calib.run.session import accepted, calibrated_text

    out = check_output(args.out, inputs=[("--data", args.data), ("--machine", args.machine)], force=args.force)
    budget = common.error_budget(vars(args))
    setup = None
    if args.setup and _is_setup_file(args.data):  # a plate's set-up name over a plate's file is the plate's run
        from calib.acquisition.setup_measurements import read_setup_measurements
        from calib.setup.references import ReferenceSetup

        setup = ReferenceSetup.load(args.setup)
        data = read_setup_measurements(args.data, setup, args.travel)
    else:
        common.plate_alias(args)
        if args.setup:
            raise HexcalError(
                f"--data {args.data}: a plate's measurement file (no reference,mounting columns), but --setup "
                f"{args.setup} measures references beyond the plate"
            )
        data = read_measurements(args.data)
    result = identify(
        Geometry.load(args.machine),
        data,
        setup=setup,
        travel=args.travel,
        budget=budget,
        source=None if setup is not None else str(args.data),
        workspace=common.workspace_of(args.workspace),
        tolerance=args.tolerance_um * 1e-3 if args.tolerance_um is not None else None,
        use=common.use_conditions(vars(args), lost_motion=budget.lost_motion),
    )
    common.warn(result.warnings)
    written = accepted(result, args.accept)
    if written:
        write_text_atomic(out, calibrated_text(result))
    if args.json:
        common.print_json({**result.to_dict(), **({"caveat": SETUP_CAVEAT} if setup is not None else {})})
    else:
        print(f"{result.status.label}: {result.message}")
        for line in result.unobservable:
            print(f"  unobservable: {line}")
        if setup is not None:
            print(f"  the predicted accuracy is {SETUP_CAVEAT}")
        if written:
            print(f"calibrated machine written to {out}" + ("" if result.success else " (refused; --accept)"))
    if not result.success:
        note = "written anyway (--accept)" if written else "no calibrated machine written (--accept writes it)"
        print(f"hexcal: refused: {result.status.label}: {result.message}; {note}", file=sys.stderr)
        return common.EXIT_REFUSED
    return common.EXIT_OK


def read_line(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A measured validation line: CSV ``position,reading`` (mm), at least 3 rows."""
    try:
        with path.open(encoding="utf-8") as stream:
            rows = list(csv.reader(stream))
    except FileNotFoundError:
        raise HexcalError(f"{path}: no such file") from None
    if not rows or [c.strip() for c in rows[0]] != ["position", "reading"]:
        raise HexcalError(f"{path}: expected the header position,reading (mm)")
    try:
        values = np.array([[float(v) for v in row] for row in rows[1:] if row], dtype=float)
    except ValueError as error:
        raise HexcalError(f"{path}: non-numeric value ({error})") from None
    if values.ndim != 2 or values.shape[1] != 2 or len(values) < 3 or not np.all(np.isfinite(values)):
        raise HexcalError(f"{path}: expected at least 3 rows of two finite numbers")
    return values[:, 0], values[:, 1]


def _commanded_model(trace_path: Path, header: str, commanded: str | None) -> Geometry:
    """The model the controller ran: ``--commanded`` (relative to the working directory, as every option), else
    the trace's header ``model`` — a machine file relative to the trace's own folder (so that a copied run folder
    keeps working; never looked for in the working directory, where another run's file would predict silently
    wrong), or an embedded machine's name."""
    if not commanded:
        beside = trace_path.parent / header
        named_file = header.endswith(".toml") or "/" in header or "\\" in header or Path(header).is_absolute()
        if not beside.is_file() and named_file:
            raise HexcalError(
                f"{trace_path}: the header's model {header!r} is a machine file relative to the trace's folder, and "
                f"{os.path.normpath(beside)} is not there (a trace copied without it?); give --commanded MACHINE_FILE"
            )
    source = commanded or f"{header!r} (the header's model)"
    try:
        if commanded:
            return Geometry.load(commanded)
        # not a file beside the trace: an embedded name, never a file of the working directory
        return Geometry.load(str(beside)) if beside.is_file() else Geometry.embedded(header)
    except HexcalError as error:
        raise HexcalError(
            f"{trace_path}: the controller's model {source} cannot be loaded ({error}); give --commanded MACHINE_FILE"
        ) from None


def run_ballbar(args: argparse.Namespace) -> int:
    """``validate --ballbar``: a measured circle against what the calibrated model predicts of it."""
    from calib.checks.ballbar import evaluate_trace, predicted_trace, read_trace

    if len(args.ballbar) > 1:
        raise HexcalError("validate --ballbar: several traces are checked against a plan: give --plan DIR")
    (given,) = args.ballbar
    if args.out:
        check_output(args.out, inputs=[("--ballbar", given), ("--machine", args.machine)], force=args.force)
    trace = read_trace(given)
    calibrated = Geometry.load(args.machine)
    commanded = _commanded_model(Path(given), trace.model, args.commanded)
    measured = evaluate_trace(trace)
    predicted_trace_ = predicted_trace(
        commanded, calibrated, trace.plane, trace.direction, trace.radius, trace.centre, trace.angles, trace.feed
    )
    predicted = evaluate_trace(predicted_trace_)
    over = int(trace.over_range.sum())
    report = {
        "plane": trace.plane,
        "direction": trace.direction,
        "radius_mm": trace.radius,
        "commanded": commanded.name,
        "machine": calibrated.name,
        "over_range": over,
        "measured": measured.to_dict() if measured is not None else None,
        "predicted": predicted.to_dict() if predicted is not None else None,
    }
    if args.json:
        common.print_json(report)
    else:
        print(
            f"ballbar {trace.plane.upper()} {trace.direction}, R {trace.radius:g} mm, commanded with {commanded.name}"
        )
        for label, result in (("measured", measured), (f"predicted by {calibrated.name}", predicted)):
            if result is None:
                print(f"  {label}: over the bar's range at {over} of {len(trace.angles)} points")
                continue
            print(
                f"  {label}: G {result.circular_deviation_um:.2f} µm, radius error {result.radius_error_um:+.2f} µm, "
                f"scale mismatch {result.scale_mismatch_ppm:+.1f} ppm, squareness {result.squareness_urad:+.1f} µrad, "
                f"local {result.local_um:.2f} µm"
            )
        if measured is not None and predicted is not None:
            print(
                f"  measured − predicted G: {measured.circular_deviation_um - predicted.circular_deviation_um:+.2f} µm"
            )
    if args.out:
        from calib.run.figures import plot_ballbar

        plot_ballbar({f"{trace.plane}-measured": trace, f"{trace.plane}-predicted": predicted_trace_}, args.out)
        if not args.json:
            print(f"plot: {args.out}")
    return common.EXIT_OK


def _load_identification(path: Path):
    """An identification file: a run folder's ``identification.json`` or any file of its form."""
    from calib.run.record import IDENTIFICATION_FILE, identification_from_dict, load_identification

    if path.name == IDENTIFICATION_FILE:
        return load_identification(path.parent)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        return identification_from_dict(data)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise HexcalError(f"{path}: cannot read the identification ({error})") from None
    except (KeyError, TypeError, AttributeError) as error:
        raise HexcalError(f"{path}: not an identification file ({type(error).__name__}: {error})") from None
    except HexcalError as error:
        raise HexcalError(f"{path}: {error}") from None


def run_plan_ballbar(args: argparse.Namespace) -> int:
    """``validate --plan-ballbar CALIBRATED --out DIR``: circles where the statement is least sure, their bands."""
    from calib.checks.ballbar_plan import PLAN_FILE, BallbarPlan, Statement, plan_ballbar, plan_files, write_plan
    from calib.run.record import IDENTIFICATION_FILE

    if not args.out:
        raise HexcalError("validate --plan-ballbar: give --out DIR, the folder the plan is written to")
    count, radius, feed = args.circles, args.radius_mm, args.feed_mm_per_min  # in their ranges (calib.cli.ranges)
    calibrated, out = Path(args.plan_ballbar), Path(args.out)
    identification = Path(args.identification) if args.identification else calibrated.parent / IDENTIFICATION_FILE
    if out.exists() and not out.is_dir():
        raise HexcalError(f"--out {out}: is a file; expected the plan's folder")
    inputs = [("--plan-ballbar", calibrated), ("--identification", identification)]
    old = sorted(out.glob("circle-*.ngc")) if out.is_dir() else []
    for path in [out / PLAN_FILE, out / "README.md", *old]:
        check_output(path, inputs=inputs, force=args.force)
    if not calibrated.is_file():
        raise HexcalError(f"--plan-ballbar {calibrated}: no such machine file (the calibrated machine)")
    if not identification.is_file():
        raise HexcalError(
            f"{identification}: no identification "
            + (f"beside {calibrated}" if not args.identification else "file")
            + ": the plan needs the calibration's covariance and statement — a run folder's identification.json "
            "(hexcal commission writes it beside calibrated.toml), or give --identification FILE"
        )
    model, result = Geometry.load(calibrated), _load_identification(identification)
    solved = result.geometry
    if solved is None or not (
        np.allclose(solved.parameters(), model.parameters(), rtol=0.0, atol=1e-9)
        and np.allclose(solved.probe_ball, model.probe_ball, rtol=0.0, atol=1e-9)
    ):
        raise HexcalError(
            f"{identification}: its calibrated machine is not {calibrated} "
            "(another run's identification?): give the identification of this calibration with --identification"
        )
    plan = plan_ballbar(Statement.of(result, model), count, radius, feed)
    written = {path.name for path in write_plan(plan, model, out)}
    for path in old:  # a replaced plan's circles that the new one does not have
        if path.name not in written:
            path.unlink(missing_ok=True)
    if args.json:
        common.print_json({**plan.to_dict(), "written": [str(out / name) for name in plan_files(plan)]})
        return common.EXIT_OK
    stated = "not recorded" if plan.statement_max_um is None else f"{plan.statement_max_um:.1f} µm"
    print(f"ballbar plan for {plan.machine} (statement {stated}): {len(plan.circles)} circles, R {radius:g} mm")
    for planned in plan.circles:
        c = planned.circle
        print(
            f"  {planned.name}: {c.plane} at {' '.join(f'{v:.1f}' for v in c.centre)} mm, {c.tilt}: G median "
            f"{planned.g_median_um:.2f} µm, band G ≤ {planned.g_band_um:.2f} µm, radius error "
            f"±{planned.radius_band_um:.2f} µm"
        )
    for note in plan.notes:
        print(f"  note: {note}")
    print(f"written to {out}: {', '.join(plan_files(plan))}")
    BallbarPlan.load(out)  # what validate --ballbar --plan reads back
    return common.EXIT_OK


def run_ballbar_plan(args: argparse.Namespace) -> int:
    """``validate --ballbar TRACE … --plan DIR``: the traces against the plan's bands; exit 4 when they fail."""
    from calib.checks.ballbar import read_trace
    from calib.checks.ballbar_plan import BallbarPlan, check_traces

    if args.out:
        raise HexcalError("validate --ballbar --plan: --out is not used (the verdict is printed; --json for a file)")
    plan = BallbarPlan.load(args.plan)
    verdict = check_traces(plan, {str(path): read_trace(path) for path in args.ballbar})
    if args.json:
        common.print_json(verdict.to_dict())
    else:
        print(f"ballbar check of {plan.machine}: {verdict.status.label}")
        for circle in verdict.circles:
            print(f"  {circle.describe()}")
        for name in verdict.missing:
            print(f"  {name}: not measured")
        for note in verdict.notes:
            print(f"  note: {note}")
    if verdict.passed:
        return common.EXIT_OK
    print(f"hexcal: refused: ballbar check {verdict.status.label}: {verdict.message}", file=sys.stderr)
    return common.EXIT_REFUSED


def run_validate(args: argparse.Namespace) -> int:
    from calib.checks.validation import ValidationResult

    flags = ("--data", "--virtual", "--ballbar", "--plan-ballbar")
    given = [flag for flag in flags if getattr(args, flag.removeprefix("--").replace("-", "_"))]
    if len(given) > 1:
        raise HexcalError(
            f"validate: give one of --data, --virtual, --ballbar and --plan-ballbar, not {' and '.join(given)}"
        )
    if args.plan and not args.ballbar:
        raise HexcalError("validate --plan DIR: give the traces to check against it with --ballbar TRACE.csv …")
    if args.plan_ballbar:
        return run_plan_ballbar(args)
    if args.ballbar and args.plan:
        return run_ballbar_plan(args)
    if not args.machine:
        raise HexcalError(
            f"validate {given[0] if given else '--data'}: give --machine MACHINE (the model it validates)"
        )
    if args.ballbar:
        return run_ballbar(args)
    if args.out:
        check_output(args.out, inputs=[("--data", args.data), ("--machine", args.machine)], force=args.force)
    if args.virtual:
        from calib.cli.virtual import validation_on_the_testbed

        line = validation_on_the_testbed(args)
    else:
        if not args.data:
            raise HexcalError("validate: give --data line.csv (position,reading in mm) or --virtual")
        positions, readings = read_line(Path(args.data))
        line = ValidationResult(Geometry.load(args.machine).name, positions - positions[0], -(readings - readings[0]))
    common.print_json(line.to_dict())  # the keys of a run's validation.json entries
    print(
        f"validation line, model {line.model}: {len(line.positions)} points over "
        f"{line.positions[-1]:.0f} mm, height error P-V {line.peak_to_valley * 1e3:.2f} µm"
    )
    if args.out:
        from calib.run.figures import plot_validation

        plot_validation({line.model: line}, args.out)
        print(f"plot: {args.out}")
    return common.EXIT_OK


def run_report(args: argparse.Namespace) -> int:
    from calib.run.report import write_report

    path = write_report(args.run)
    files = sorted(p.name for p in Path(path).parent.iterdir() if p.is_file())
    common.print_json({"report": str(path), "files": files})
    print(f"report written to {path}")
    return common.EXIT_OK


def add_parsers(commands) -> None:
    identify = commands.add_parser(
        "identify", help="identify the parameters from a measurement file", handler=run_identify
    )
    option = identify.add_argument
    option("--machine", required=True, help="the starting model (design machine file)")
    option("--data", required=True, help="measurement CSV (plane,config,dq1..dq6,ind1[..3])")
    option(
        "--setup",
        metavar="NAME|FILE",
        help="the set-up the data were measured on (rows name their reference and mounting; conventions §19) "
        "(plate or plate-3 over a plate's file: the plate's identification; default: none: the plate)",
    )
    option("--out", required=True, help="calibrated machine file to write")
    option("--force", action="store_true", help="replace an existing --out file (never an input)")
    common.add_json_option(identify, "the identification")
    option("--travel", type=float, default=defaults.sensing().indicator_travel, help="indicator travel, mm")
    option("--indicator-noise", type=float, default=common.sensing_um("indicator_noise"), help="µm")
    option("--indicator-resolution", type=float, default=common.sensing_um("indicator_resolution"), help="µm")
    option("--flatness", type=float, default=common.sensing_um("flatness"), help="table P-V, µm")
    option(
        "--lost-motion",
        type=float,
        default=common.sensing_um("lost_motion"),
        help="each leg's lost motion, µm: where the data show it (the paper's approach, a set-up's both ways) the "
        "fit estimates it and the controller compensates it; approached one way, give 0",
    )
    common.add_accuracy_options(identify)

    validate = commands.add_parser(
        "validate", help="the validation line (paper Fig. 10) of a machine file", handler=run_validate
    )
    option = validate.add_argument
    option(
        "--machine",
        help="the model that commanded (or commands) the line or the circle (default: none; needed with --data and "
        "with --ballbar without --plan)",
    )
    option(
        "--data", help="measured line: CSV position,reading (mm) (one of --data, --ballbar, --virtual: default none)"
    )
    option(
        "--ballbar",
        metavar="TRACE.csv",
        nargs="+",
        help="a ballbar circle (ISO 230-4; '# key: value' header, then angle_deg,deviation_um): evaluated and "
        "compared with what --machine predicts of it; with --plan, the plan's traces against their bands "
        "(exit 4 when a circle is outside its band or not measured) (default: none)",
    )
    option("--plan", metavar="DIR", help="--ballbar: the plan's folder (--plan-ballbar wrote it) (default: none)")
    option(
        "--plan-ballbar",
        metavar="CALIBRATED.toml",
        help="write a ballbar plan to --out DIR: circles where the calibration's statement is least sure, as G-code "
        "with each one's predicted deviation and band; reads identification.json beside CALIBRATED (a run folder: "
        "hexcal commission writes it; hexcal identify does not) (default: none)",
    )
    option("--identification", metavar="FILE", help="--plan-ballbar: the identification (default: beside it)")
    option("--circles", type=int, default=6, help="--plan-ballbar: circles in the plan")
    option("--radius-mm", type=float, default=100.0, help="--plan-ballbar: the bar's length, mm")
    option("--feed-mm-per-min", type=float, default=1000.0, help="--plan-ballbar: the circles' feed, mm/min")
    option(
        "--commanded", metavar="MACHINE", help="--ballbar: the model the controller ran (default: the trace's header)"
    )
    common.add_json_option(
        validate, "the line (the keys of validation.json) or, with --ballbar, the circle's evaluation"
    )
    option("--virtual", action="store_true", help="run the line on the virtual PMC")
    option("--design-machine", default="pmc-design", help="--virtual: the true machine's design")
    option("--seed", type=int, default=0, help="--virtual: the true machine's seed")
    option("--twin", action="store_true", help="--virtual: the kinematic twin")
    option("--profile", metavar="NAME|FILE", help="--virtual: the machine's imperfections (default precision)")
    option("--out", help="plot (PNG); with --plan-ballbar, the plan's folder (default: none: no plot)")
    option("--force", action="store_true", help="replace an existing --out file (or plan)")

    report = commands.add_parser(
        "report", help="rebuild a run's report.md and plots from its folder", handler=run_report
    )
    report.add_argument("run", metavar="RUN_DIR", help="a run folder (hexcal commission)")
    common.add_json_option(report, "the report's path and the run folder's files")
