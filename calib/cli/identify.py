"""``hexcal identify``, ``hexcal validate --data`` and ``hexcal report``: from measurement files to results."""

from __future__ import annotations

import argparse
import csv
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

    if args.out:
        check_output(args.out, inputs=[("--ballbar", args.ballbar), ("--machine", args.machine)], force=args.force)
    trace = read_trace(args.ballbar)
    calibrated = Geometry.load(args.machine)
    commanded = _commanded_model(Path(args.ballbar), trace.model, args.commanded)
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


def run_validate(args: argparse.Namespace) -> int:
    from calib.checks.validation import ValidationResult

    given = [flag for flag in ("--data", "--virtual", "--ballbar") if getattr(args, flag.removeprefix("--"))]
    if len(given) > 1:
        raise HexcalError(f"validate: give one of --data, --virtual and --ballbar, not {' and '.join(given)}")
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
        help="backlash left in the data by the approach, µm (0 if unidirectional; a set-up's procedure leaves it)",
    )
    common.add_accuracy_options(identify)

    validate = commands.add_parser(
        "validate", help="the validation line (paper Fig. 10) of a machine file", handler=run_validate
    )
    option = validate.add_argument
    option("--machine", required=True, help="the model that commanded (or commands) the line")
    option(
        "--data", help="measured line: CSV position,reading (mm) (one of --data, --ballbar, --virtual: default none)"
    )
    option(
        "--ballbar",
        metavar="TRACE.csv",
        help="a ballbar circle (ISO 230-4; '# key: value' header, then angle_deg,deviation_um): evaluated and "
        "compared with what --machine predicts of it (default: none)",
    )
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
    option("--out", help="plot (PNG) (default: none: no plot)")
    option("--force", action="store_true", help="replace an existing --out file")

    report = commands.add_parser(
        "report", help="rebuild a run's report.md and plots from its folder", handler=run_report
    )
    report.add_argument("run", metavar="RUN_DIR", help="a run folder (hexcal commission)")
    common.add_json_option(report, "the report's path and the run folder's files")
