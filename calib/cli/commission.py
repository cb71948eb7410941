"""``hexcal commission``: measure and calibrate — a real machine behind a driver, or the virtual one.

With ``--driver`` the run is the controller's session (:mod:`calib.run.session`);
without, it is a virtual commissioning, handed to the virtual-commands entry
(:mod:`calib.cli.virtual`), the only part of the CLI that loads the testbed.
Where a run's settings come from (options, then a design or a resumed run's
``settings.json``, then the defaults) is :mod:`calib.cli.run_settings`.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np

from calib.cli import common
from calib.cli.run_settings import driver_settings
from calib.errors import HexcalError
from calib.setup.planes import DEFAULT_PER_PLANE, DEFAULT_PLANES, by_constraint

#: A driver run takes these from its design folder.
DESIGN_FIXES = ("constraint", "planes", "per_plane")
#: With --setup (a set-up names its own references and design), these options do not apply.
NOT_WITH_SETUP = (*DESIGN_FIXES, "compare_approaches", "retry_skipped", "no_validation")


def open_driver(spec: str, travel: float):
    """``manual``, ``tcp://HOST:PORT`` or ``stdio:COMMAND …`` → a Machine."""
    from calib.acquisition.driver import JsonMachine
    from calib.acquisition.manual import ManualMachine

    if spec == "manual":
        return ManualMachine(travel)
    if spec.startswith("tcp://"):
        host, _, port = spec[len("tcp://") :].rpartition(":")
        if not host or not port.isdigit():
            raise HexcalError(f"--driver {spec!r}: expected tcp://HOST:PORT")
        return JsonMachine.connect(host, int(port))
    if spec.startswith("stdio:"):
        return JsonMachine.spawn(shlex.split(spec[len("stdio:") :]))
    raise HexcalError(f"--driver {spec!r}: expected manual, tcp://HOST:PORT or stdio:COMMAND")


def _same_design(a, b) -> bool:
    """Whether two design folders as read (a plate's ``Design`` or a set-up's ``SavedSetupDesign``) plan the same."""
    if type(a) is not type(b) or not np.array_equal(a.machine.parameters(), b.machine.parameters()):
        return False
    if hasattr(a, "rows"):  # a set-up's: the same set-up, touches, levels and poses
        named = a.setup.name == b.setup.name
        arrays = [(getattr(a.rows, f), getattr(b.rows, f)) for f in ("touch", "level", "poses")]
    else:
        named = a.operator.name == b.operator.name
        arrays = [(a.plane_of, b.plane_of), (a.poses, b.poses)]
    return named and all(np.array_equal(x, y) for x, y in arrays)


def run_driver(args: argparse.Namespace) -> int:
    """A real machine (or any machine behind a driver): the controller's session over a plate's or a set-up's
    design folder, no truth."""
    from calib import defaults
    from calib.acquisition.driver import ConnectionLost
    from calib.design.folder import DESIGN_FILE, load_design
    from calib.design.mixed import is_setup_design, load_setup_design
    from calib.machine.workspace import Workspace
    from calib.run.folder import RunFolder
    from calib.run.layout import DESIGN_FOLDER, SETTINGS_FILE, SUMMARY_FILE
    from calib.run.plan import PlatePlan, SetupPlan
    from calib.run.procedure import ProcedureSettings
    from calib.run.resume import ResumeState, resume_hint
    from calib.run.session import run_session
    from calib.setup.references import ReferenceSetup

    out = Path(args.out or "runs/commission-driver")
    recorded = out / DESIGN_FOLDER
    if args.resume and not args.design and (recorded / DESIGN_FILE).is_file():
        args.design = str(recorded)  # the run's own design
    if not args.design:
        raise HexcalError(
            "--driver needs --design DIR (hexcal design …, or hexcal design --setup NAME …): the configurations "
            "to visit"
        )
    setup_design = bool(args.setup) or is_setup_design(args.design)
    if not setup_design:
        given_by_user = [f"--{name.replace('_', '-')}" for name in DESIGN_FIXES if getattr(args, name) is not None]
        if given_by_user:
            raise HexcalError(
                f"--driver: {', '.join(given_by_user)} come from the design (--design DIR), not from options"
            )
    load = load_setup_design if setup_design else load_design
    design = load(args.design)
    resumed_design = args.resume and str(args.design) != str(recorded) and (recorded / DESIGN_FILE).is_file()
    if resumed_design and not _same_design(load(recorded), design):
        raise HexcalError(
            f"--design {args.design}: is not the design the run in {out} measured ({recorded}); "
            "resume without --design, or start a new run"
        )
    if args.setup and ReferenceSetup.load(args.setup).name != design.setup.name:
        raise HexcalError(
            f"--setup {args.setup} with --design {args.design}: the design is for set-up {design.setup.name!r}"
        )
    run = RunFolder(out, force=args.force, resume=args.resume)
    record = {"driver": args.driver, "design": str(args.design), **driver_settings(args, out if args.resume else None)}
    state = ResumeState.read(out, retry_skipped=args.retry_skipped) if args.resume else None
    if state is not None:
        common.warn(state.notes)
        print(state.describe(), file=sys.stderr)
    if setup_design:
        if state is not None and "approach" not in json.loads((out / SETTINGS_FILE).read_text(encoding="utf-8")):
            record["approach"] = "unidirectional"  # a run from before a set-up approached both ways: as it measured
        record["setup"] = design.source
        travel = defaults.sensing().indicator_travel
        plan = SetupPlan(design, travel=travel, settings=ProcedureSettings(approach=record["approach"]))
    else:
        plan = PlatePlan(design, ProcedureSettings(approach=record["approach"]))
    # the declared lost motion where the approach leaves it in the data (the paper's, a set-up's both ways: the fit
    # drops it where it estimates every leg's); approached one way, each leg's lag is constant and the offsets hold it
    lost = record["lost_motion_um"] * 1e-3 if record["approach"] == "paper" else 0.0
    budget = common.error_budget(record, ("lead_ppm", "lead_periodic_um", "drift_um_per_hour"), lost_motion=lost)
    # connect before the folder is touched: a failed link writes nothing
    machine = open_driver(args.driver, plan.travel)
    command = f"hexcal commission --driver {shlex.quote(args.driver)}"
    try:
        with run:
            run_record = run_session(
                machine,
                plan,
                out,
                budget=budget,
                workspace=common.workspace_of(record["workspace"]) or Workspace(),
                tolerance=record["tolerance_um"] * 1e-3,
                use=common.use_conditions(record, lost_motion=record["lost_motion_um"] * 1e-3),
                accept=record["accept"],
                validate=record.get("validation", False),
                progress=common.progress_printer(True),
                resume=state,
                record=record,
                kind="setup-driver" if setup_design else "driver",
            ).record
    except KeyboardInterrupt:
        print(run.stop_message(command), file=sys.stderr)
        raise
    except ConnectionLost as error:
        raise HexcalError(f"{error}; {resume_hint(out, command)}") from None
    finally:
        machine.close()
    ident = run_record.identification  # the run's record, either kind
    common.warn(ident.warnings)
    common.print_json_file(out / SUMMARY_FILE)
    print(f"{ident.status}: {ident.message}")
    if run_record.setup is not None:
        print(f"  the predicted accuracy is {run_record.setup.caveat}")
    print(
        f"measurements: {out / 'measurements.csv'}; report: {out / 'report.md'}"
        + (f"; calibrated machine: {out / 'calibrated.toml'}" if ident.accepted else "; no calibrated machine")
    )
    common.print_next_steps(out)
    return common.EXIT_OK if ident.status == "ok" else common.EXIT_REFUSED


def run_commission(args: argparse.Namespace) -> int:
    common.plate_alias(args, constraint_option=not args.driver)
    if args.setup:
        clashing = [f"--{name.replace('_', '-')}" for name in NOT_WITH_SETUP if getattr(args, name, None)]
        if clashing:
            raise HexcalError(
                f"--setup {args.setup} with {', '.join(clashing)}: a set-up names its references, indicators and "
                "configurations itself (the plate with one indicator is --setup plate)"
            )
        if args.design and not args.driver:
            raise HexcalError(
                f"--setup {args.setup} with --design: a virtual set-up run designs itself; --design is for "
                "--driver (a set-up design folder, hexcal design --setup)"
            )
    if args.driver:
        return run_driver(args)
    from calib.cli.virtual import run_virtual_commission

    return run_virtual_commission(args)


def add_parsers(commands) -> None:
    commission = commands.add_parser(
        "commission",
        help="commissioning: design, measure (the virtual PMC, or a real machine with --driver), identify, "
        "validate, report",
        handler=run_commission,
    )
    option = commission.add_argument
    option("--machine", help="design machine: embedded name or file (default pmc-design)")
    option("--constraint", choices=["C1", "C3", "c1", "c3"], help="sensing set-up (default C1)")
    option(
        "--setup",
        metavar="NAME|FILE",
        help="a set-up of references (hexcal setup; e.g. plate+square), measured by its procedure on the virtual "
        "machine (one design over all its references, identified over every unknown), or with --driver on the "
        "set-up design folder of --design (hexcal design --setup); plate is --constraint C1 and plate-3 "
        "--constraint C3, the same run (default: none: the plate of --constraint)",
    )
    option("--planes", type=int, help=f"constraint planes (default {by_constraint(DEFAULT_PLANES)})")
    option("--per-plane", type=int, help=f"configurations per plane (default {by_constraint(DEFAULT_PER_PLANE)})")
    option("--seed", type=int, help="seeds the true machine and every noise (default 0)")
    option("--out", help="run folder (default runs/commission-<constraint>-seed<N>)")
    option("--force", action="store_true", help="replace an existing run folder")
    option("--twin", action="store_true", help="the kinematic twin instead of physics")
    option("--backlash", type=float, help="lost motion per leg, µm (default: the default sensing's)")
    option("--no-backlash", action="store_true", help="no backlash")
    option("--ideal", action="store_true", help="flat table, exact indicators and encoders, no backlash")
    option(
        "--approach",
        choices=["paper", "unidirectional"],
        help="how each configuration is approached; with --setup, paper approaches them both ways (alternately from "
        "below and from above, so the fit estimates each leg's lost motion) and unidirectional from below "
        "(default paper)",
    )
    option(
        "--compare-approaches",
        action="store_true",
        help="also measure the paper's and the unidirectional approach on the kinematic twin, for a table of the "
        "report (default: not: it measures the run twice more)",
    )
    option(
        "--profile",
        metavar="NAME|FILE",
        help="the virtual machine's imperfections: ideal, precision (default), paper-hardware, worn, or a "
        "profile file (docs/conventions.md §15)",
    )
    option(
        "--design",
        help="reuse a design folder (hexcal design): its constraint, planes and configurations "
        "(default: none: designed for the run, or taken from the design cache)",
    )
    option("--no-recording", action="store_true", help="do not write run.rrd")
    common.add_json_option(commission, "the run's summary.json")
    option(
        "--driver",
        help="a real machine: manual (operator at this terminal), "
        "tcp://HOST:PORT or stdio:COMMAND (JSON driver protocol) (default: none: the virtual PMC)",
    )
    option(
        "--resume",
        action="store_true",
        help="continue the run in --out: accepted rows kept, skipped configurations not tried again",
    )
    option("--retry-skipped", action="store_true", help="with --resume: try skipped ones again")
    option("--no-validation", action="store_true", help="with --driver: skip the validation line")
    common.add_accuracy_options(commission)
