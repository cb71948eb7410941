"""The virtual-commands entry: every command that needs the virtual lab (``testbed``).

This is the only module of :mod:`calib` that may import ``testbed`` (and through
it MuJoCo and rerun), and it does so inside the commands, never at import: the
parser, and ``import calib.cli``, load none of them. ``tests/test_project.py``
checks both.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from calib import defaults
from calib.cli import common
from calib.cli.run_settings import virtual_settings
from calib.errors import HexcalError
from calib.files import check_output
from calib.machine.geometry import Geometry


def run_virtual_commission(args: argparse.Namespace) -> int:
    """``hexcal commission`` without a driver: a virtual commissioning run on the testbed."""
    common.require_extra("testbed", "hexcal commission without --driver (a virtual run)")
    from calib.run.folder import RunFolder
    from calib.run.layout import SUMMARY_FILE
    from testbed.lab.commission import CommissionSettings, run_commissioning

    if args.retry_skipped and not args.resume:
        raise HexcalError("--retry-skipped: only with --resume")
    if args.resume and not args.out:
        raise HexcalError("--resume: give the run folder to continue (--out RUN)")
    out = Path(args.out) if args.out else None
    fields = {f.name: getattr(CommissionSettings(), f.name) for f in dataclasses.fields(CommissionSettings)}
    chosen, design = virtual_settings(args, out, fields)
    settings = CommissionSettings(**chosen)
    if design is None and not args.resume:
        Geometry.load(settings.machine)  # a bad machine file is an error before any folder is touched
    if not args.resume:
        settings.imperfections()  # and so is a profile the machine cannot have (before a design is searched)
    if out is None:  # a fresh folder per run: runs/commission-c1-seed0, …-2, …-3
        kind = Path(settings.setup).stem if settings.setup else settings.constraint.lower()
        out = fresh_folder(Path("runs") / f"commission-{kind}-seed{settings.seed}")
    run = RunFolder(out, force=args.force, resume=args.resume)
    resume = {"resume": args.resume, "retry_skipped": args.retry_skipped}
    try:
        with run:
            result = run_commissioning(settings, out, design=design, progress=common.progress_printer(True), **resume)
    except KeyboardInterrupt:
        print(run.stop_message("hexcal commission"), file=sys.stderr)
        raise
    record = result.record
    ident, evaluation = record.identification, record.evaluation
    common.print_json_file(out / SUMMARY_FILE)
    print(f"run written to {out}  ({record.timings.wall_s:.1f} s)")
    print(f"  {ident.status}: {ident.message}")
    print(
        f"  configurations accepted {record.procedure.accepted} of {record.procedure.planned}; "
        f"rank {ident.rank}, gauge {list(ident.gauge)}"
    )
    validation = record.validation
    if validation.design_pv_um is not None:  # a set-up without a face-up plate has none
        calibrated = validation.calibrated_pv_um
        print(
            f"  validation line P-V: design model {validation.design_pv_um:.1f} µm"
            + (f", calibrated {calibrated:.2f} µm" if calibrated is not None else "")
        )
    statement = ident.accuracy.predicted
    if statement is not None:
        true = evaluation.accuracy_true if evaluation is not None else None
        print(
            f"  accuracy over the workspace: predicted {statement.max_um:.1f} µm (95 %; tolerance "
            f"{ident.accuracy.tolerance_um:g} µm)" + (f", true {true.max_um:.1f} µm" if true is not None else "")
        )
    if record.setup is not None:
        print(f"  the predicted accuracy is {record.setup.caveat}")
    if ident.status != "ok":
        print(
            "  calibrated.toml written (--accept)" if ident.accepted else "  no calibrated.toml (refused)",
            file=sys.stderr,
        )
        common.print_next_steps(out)
        return common.EXIT_REFUSED
    if evaluation is not None and evaluation.max_param_error_um is not None:
        moved = evaluation.displacement_error_um
        print(
            f"  parameters: largest error {evaluation.max_param_error_um:.3g} µm = "
            f"{evaluation.max_param_error_sigma:.2f} σ; displacement errors "
            f"{moved.design_um:.0f} → {moved.calibrated_um:.2f} µm"
        )
    print(f"  report: {out / 'report.md'}")
    common.print_next_steps(out)
    return common.EXIT_OK


def fresh_folder(base: Path) -> Path:
    """``base``, or the first free ``base-2``, ``base-3``, …, said on stderr when it is not ``base``."""
    out, count = base, 1
    while out.exists():
        count += 1
        out = base.with_name(f"{base.name}-{count}")
    if out != base:
        print(f"hexcal: {base} holds an earlier run (kept): writing this run to {out}", file=sys.stderr)
    return out


def _lab_settings(args: argparse.Namespace, machine: str, **fields):
    """The settings of a virtual PMC (not recorded) drawn around ``machine`` by ``--seed``, ``--twin`` and
    ``--profile``, and ``fields``."""
    from testbed.lab.commission import CommissionSettings

    if args.profile:
        fields["profile"] = args.profile
    return CommissionSettings(machine=machine, seed=args.seed, physics=not args.twin, recording=False, **fields)


def run_serve_virtual(args: argparse.Namespace) -> int:
    common.require_extra("testbed", "hexcal serve-virtual")
    from calib.acquisition.driver import serve_stream, serve_tcp
    from calib.setup.references import ReferenceSetup
    from testbed.lab.commission import hardware_options, virtual_machine

    if args.ideal and args.profile:
        raise HexcalError("--ideal is the ideal profile with exact sensing: it excludes --profile")
    common.plate_alias(args)  # the plate's set-ups are the plate's protocol
    backlash = 0.0 if args.no_backlash else (None if args.backlash is None else args.backlash * 1e-3)
    settings = _lab_settings(args, args.machine, backlash=backlash, ideal=args.ideal)
    truth_out = None
    if args.truth_out:
        truth_out = check_output(args.truth_out, option="--truth-out", inputs=[("--machine", args.machine)])
    model = Geometry.load(args.machine)
    setup = ReferenceSetup.load(args.setup) if args.setup else None
    machine = virtual_machine(settings, model)
    if truth_out is not None:
        machine.truth.save(truth_out)
    name = f"virtual PMC ({'twin' if args.twin else 'physics'}, seed {args.seed})"
    served = machine
    if setup is not None:  # the virtual lab's true references of the set-up, placed by the operator's steps
        from testbed.lab.references import SetupBench, draw_true_references

        options = hardware_options(settings)
        sensing = options.indicator_noise, options.indicator_resolution, options.indicator_travel
        references = draw_true_references(setup, model, machine.truth, args.seed)
        served = SetupBench(machine, references, *sensing, rng=args.seed)
        name += f" on set-up {setup.name}"

    def announce(port: int) -> None:  # called once the socket is bound and listening
        print(f"serving {name} on tcp://{args.host}:{port}", file=sys.stderr, flush=True)

    try:
        if args.stdio:
            serve_stream(served, sys.stdin, sys.stdout, name)
        else:
            serve_tcp(served, args.host, args.port, name, sessions=args.sessions, ready=announce)
    finally:
        machine.close()
    return common.EXIT_OK


def validation_on_the_testbed(args: argparse.Namespace):
    """``hexcal validate --virtual``: the line run on a virtual PMC, commanded with ``--machine``."""
    common.require_extra("testbed", "hexcal validate --virtual")
    from calib.checks.validation import validation_line
    from calib.setup.planes import CalibrationSetup
    from testbed.lab.commission import virtual_machine

    design = Geometry.load(args.design_machine)
    model = Geometry.load(args.machine)
    machine = virtual_machine(_lab_settings(args, args.design_machine), design)
    try:
        return validation_line(machine, model, CalibrationSetup())
    finally:
        machine.close()


def run_replay(args: argparse.Namespace) -> int:
    common.require_extra("testbed", "hexcal replay")
    from testbed.lab.replay import replay

    return replay(Path(args.run))


def run_study(args: argparse.Namespace) -> int:
    common.require_extra("testbed", "hexcal study run")
    if args.scheduler is not None:
        common.require_extra("cluster", "hexcal study run --scheduler")
    from testbed.lab.study import run_study
    from testbed.lab.study_factors import Study, parse_factor

    if args.workers is not None and args.scheduler is not None and args.scheduler != "local":
        raise HexcalError("--workers and --scheduler ADDRESS exclude each other (the cluster has its own workers)")
    factors = dict(parse_factor(text) for text in args.factor or [])
    study = Study(factors, runs=args.runs, seed=args.seed, machine=args.machine, timeout=args.timeout)
    rows = run_study(
        study,
        args.out,
        workers=args.workers,
        scheduler=args.scheduler,
        progress=common.progress_printer(True),
        worker_timeout=args.worker_timeout,
    )
    failed = sum(1 for r in rows if not r.get("converged"))
    if args.json:  # a run's row as results.csv holds it, with its per-parameter columns
        from testbed.lab.study_summary import flat_row

        common.print_json({"folder": str(args.out), "runs": [flat_row(row) for row in rows]})
    print(
        f"study in {args.out}: {len(rows)} runs in {len(study.cells())} cell(s), {failed} failed "
        f"(hexcal study summarize {args.out})"
    )
    return common.EXIT_OK


def run_study_summary(args: argparse.Namespace) -> int:
    from testbed.lab.study_summary import write_summary

    table = write_summary(args.folder)
    # the rows of summary.csv, with each cell's covariance check
    common.print_json({"folder": str(args.folder), "cells": table})
    print(
        f"{'cell':<48} {'runs':>5} {'fail':>5} {'q_off err µm':>14} {'max err µm':>14} "
        f"{'valid. P-V µm':>15} {'spread/pred':>11}"
    )
    print(f"{'':<48} {'':>5} {'':>5} {'med / p95':>14} {'med / p95':>14} {'med / p95':>15}")
    for e in table:

        def pair(metric: str, e: dict = e) -> str:
            median, p95 = e.get(f"{metric}_median"), e.get(f"{metric}_p95")
            return "—" if median is None else f"{median:.3g} / {p95:.3g}"

        ratio = e.get("spread_over_predicted_median")
        print(
            f"{e['label'][:48]:<48} {e['runs']:>5} {e['failure_rate']:>5.0%} {pair('q_off_error_um'):>14} "
            f"{pair('max_param_error_um'):>14} {pair('validation_calibrated_pv_um'):>15} "
            f"{'—' if ratio is None else f'{ratio:.2f}':>11}"
        )
    print(f"written: {Path(args.folder) / 'summary.csv'}, results.csv, distributions.png, predicted-vs-empirical.png")
    return common.EXIT_OK


def add_parsers(commands) -> None:
    serve = commands.add_parser(
        "serve-virtual", help="serve the virtual PMC over the JSON driver protocol", handler=run_serve_virtual
    )
    option = serve.add_argument
    option("--machine", default="pmc-design", help="design machine the truth is drawn around")
    option("--seed", type=int, default=0, help="seeds the true machine and every noise")
    option("--twin", action="store_true", help="the kinematic twin instead of physics")
    option("--ideal", action="store_true", help="flat table, exact indicators and encoders, no backlash")
    option("--backlash", type=float, help="lost motion per leg, µm (default: the profile's)")
    option("--profile", metavar="NAME|FILE", help="the machine's imperfections (default precision; conventions §15)")
    option("--no-backlash", action="store_true", help="no backlash")
    option("--stdio", action="store_true", help="talk on standard input/output instead of TCP")
    option("--host", default="127.0.0.1", help="TCP address (loopback by default)")
    option("--port", type=common.port_number, default=7411, help="TCP port (0: any free port, printed when listening)")
    option("--sessions", type=int, help="exit after this many clients (default: serve until stopped)")
    option("--truth-out", help="write the true machine here, for evaluation (default: not written)")
    option(
        "--setup",
        metavar="NAME|FILE",
        help="serve the machine on a set-up's true references (the operator's place_reference steps; plate and "
        "plate-3, and by default: the plate of the plate's protocol)",
    )

    study = commands.add_parser("study", help="Monte Carlo robustness studies (process pool or Dask)")
    study_commands = study.add_subparsers(dest="study_command", required=True, metavar="ACTION")
    study_run = study_commands.add_parser("run", help="run or resume a study", handler=run_study)
    option = study_run.add_argument
    option("--runs", type=int, required=True, help="seeded runs per cell")
    option(
        "--factor",
        action="append",
        metavar="NAME=V1,V2",
        help="a factor and its values (repeat); e.g. constraint=C1,C3 backlash_um=0,5,20 (default: none: a single "
        "cell, every factor at its default)",
    )
    option("--workers", type=int, help="local processes (default: all cores)")
    option(
        "--scheduler",
        help="'local' (a Dask LocalCluster) or a Dask scheduler address (default: none: a local process pool)",
    )
    option(
        "--worker-timeout",
        type=float,
        default=defaults.WORKER_TIMEOUT_S,
        metavar="S",
        help="--scheduler ADDRESS: give up when no worker has joined within S seconds",
    )
    option("--out", required=True, help="study folder (re-run the same command to resume)")
    option("--seed", type=int, default=0, help="the study's seed")
    option("--machine", default="pmc-design", help="design machine of every run")
    option("--timeout", type=float, default=600.0, help="time limit of one run, s")
    common.add_json_option(study_run, "every run's row (the columns of results.csv)")
    study_summary = study_commands.add_parser(
        "summarize", help="per-cell statistics and plots of a study", handler=run_study_summary
    )
    study_summary.add_argument("folder", metavar="DIR", help="a study folder (hexcal study run --out)")
    common.add_json_option(study_summary, "the per-cell table (the columns of summary.csv)")

    replay = commands.add_parser("replay", help="open a run's recording in the rerun viewer", handler=run_replay)
    replay.add_argument("run", metavar="RUN_DIR", help="a run folder (or a .rrd file)")
