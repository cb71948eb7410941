"""``hexcal machine show|check`` and ``hexcal import|export linuxcnc``: machine files in and out."""

from __future__ import annotations

import argparse
import sys
import tomllib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from calib.cli.common import EXIT_OK, add_json_option, float_list, print_json, warn
from calib.errors import HexcalError
from calib.files import check_output, write_text_atomic
from calib.machine.geometry import Geometry, shared_joints
from calib.machine.machine_file import available_machines, controller_unit
from calib.machine.rotation import TWIST_COORDINATES

#: The geometry's arrays in the machine's report, each as ``NAME_mm``.
_ARRAYS = ("base_joints", "platform_joints", "leg_offsets", "stroke", "base_origin", "probe_ball", "indicator_balls")


def _machine_report(geometry: Geometry, source: str) -> dict[str, object]:
    from calib.machine.linuxcnc import recorded_units
    from calib.machine.workspace import workspace_summary

    return {
        "name": geometry.name,
        "source": source,
        "notes": list(geometry.notes),
        **{f"{name}_mm": getattr(geometry, name).tolist() for name in _ARRAYS},
        "parameters": dict(zip(geometry.parameter_names, geometry.parameters().tolist(), strict=True)),
        "assembly": geometry.assembly,
        "shared_joints": "tied" if geometry.tied else shared_joints(geometry),
        "controller": dict(geometry.controller),
        "controller_units": recorded_units(geometry),
        "workspace": workspace_summary(geometry).to_dict(),
    }


def _shared_text(geometry_pairs: object) -> str:
    """``shared_joints`` of the report in words: ``base: legs 1-2; platform: none`` (``none`` if nothing is shared)."""
    if geometry_pairs == "tied":
        return "tied: each shared joint is one point (fewer parameters)"
    pairs = {end: [f"{a}-{b}" for a, b in legs] for end, legs in geometry_pairs.items()}
    if not any(pairs.values()):
        return "none"
    return "; ".join(f"{end}: {'legs ' + ', '.join(p) if p else 'none'}" for end, p in pairs.items())


def _vec(values: Sequence[float]) -> str:
    return "[" + ", ".join(f"{v:.3f}" for v in values) + "]"


def _print_machine(report: dict[str, object]) -> None:
    from calib.machine.linuxcnc import UNITS_KEY

    out = sys.stdout.write
    out(f"machine {report['name']}  ({report['source']})\n")
    for note in report["notes"]:
        out(f"  loader: {note}\n")
    out("\n  i     B_ix      B_iy      B_iz  |    P_ix      P_iy      P_iz  |   q_off   (mm; B in {B}, P in {P})\n")
    legs = zip(report["base_joints_mm"], report["platform_joints_mm"], report["leg_offsets_mm"], strict=True)
    for i, (b, p, q) in enumerate(legs, 1):
        row = " ".join(f"{v:9.3f}" for v in b) + " | " + " ".join(f"{v:9.3f}" for v in p)
        out(f"  {i} {row} | {q:8.3f}\n")
    lower, upper = report["stroke_mm"]
    out(f"\n  stroke (encoder range)    [{lower:g}, {upper:g}] mm\n")
    out(f"  base origin W_B1          {_vec(report['base_origin_mm'])} mm in {{W}}\n")
    out(f"  probe ball P_E            {_vec(report['probe_ball_mm'])} mm in {{P}}\n")
    for k, ball in enumerate(report["indicator_balls_mm"]):
        out(f"  indicator ball {k + 1}          {_vec(ball)} mm in {{P}}\n")
    assembly = report["assembly"]
    side = "above" if assembly == "standing" else "below"
    out(f"  assembly                  {assembly} (the platform {side} its base)\n")
    out(f"  shared joints             {_shared_text(report['shared_joints'])}\n")
    offsets = {key: value for key, value in report["controller"].items() if key != UNITS_KEY}
    if report["controller_units"] is not None:
        out(f"  controller units          {report['controller_units']} (the configuration's; the export's default)\n")
    if offsets:
        settings = ", ".join(f"{k} {v:g} {controller_unit(k)}" for k, v in offsets.items())
        out(f"  controller settings       {settings}\n")
    items = list(report["parameters"].items())
    out(
        f"\n  parameter vector rho ({len(items)}; all but PE* are kinematic, PE* join under C1"
        + ("; shared joints tied" if report.get("shared_joints") == "tied" else "")
        + "), mm:\n"
    )
    for start in range(0, len(items), 6):
        out("   " + "".join(f" {name:>6} {value:10.3f}" for name, value in items[start : start + 6]) + "\n")
    workspace = report["workspace"]
    home = workspace["home_pose"]
    out("\n  workspace\n")
    out(
        "    home pose (encoders at 0): " + ", ".join(f"{n}={home[n]:.6g}" for n in TWIST_COORDINATES) + "  (rad, mm)\n"
    )
    out(f"    probe ball at home:        {_vec(workspace['probe_home_mm'])} mm in {{W}}\n")
    out("    reach from home along one coordinate, within the stroke:\n")
    for name, (low, high) in workspace["reach_from_home"].items():
        out(f"      {name}: [{low:+.4g}, {high:+.4g}] {'rad' if name.startswith('w') else 'mm'}\n")


def run_machine_show(args: argparse.Namespace) -> int:
    report = _machine_report(Geometry.load(args.machine), str(args.machine))
    if args.json:
        print_json(report)
    else:
        _print_machine(report)
    return EXIT_OK


def run_machine_tie(args: argparse.Namespace) -> int:
    """``hexcal machine tie IN --out OUT``: the machine with each shared joint one point (fewer parameters)."""
    geometry = Geometry.load(args.file)
    out = check_output(args.out, inputs=[("machine file", args.file)], force=args.force)
    tied = geometry.with_shared_joints_tied()
    tied.save(out)
    dropped = len(geometry.parameter_names) - len(tied.parameter_names)
    print_json({"written": str(out), "shared_joints": shared_joints(geometry), "parameters": tied.parameter_names})
    print(
        f"machine file written to {out}: shared joints {shared_joints(geometry)} tied, {len(tied.parameter_names)} "
        f"parameters ({dropped} fewer); hexcal observe --setup on the untied machine says what that changes"
    )
    return EXIT_OK


def run_machine_check(args: argparse.Namespace) -> int:
    from calib.machine.workspace import reach_problems, workspace_summary

    geometry = Geometry.load(args.path)
    home = geometry.home_pose  # raises if the legs do not close at encoder zero
    summary = workspace_summary(geometry)
    for note in geometry.notes:
        print(f"{args.path}: loader: {note}")
    problems = reach_problems(geometry, summary)
    if problems:
        raise HexcalError("\n".join(f"{args.path}: {problem}" for problem in problems))
    z_low, z_high = summary.reach[5]
    if args.json:
        print_json({"path": str(args.path), "ok": True, **_machine_report(geometry, str(args.path))})
    print(
        f"{args.path}: ok: machine '{geometry.name}', home pose [{', '.join(f'{v:.6g}' for v in home)}], "
        f"platform height reach [{z_low:+.1f}, {z_high:+.1f}] mm from home"
    )
    return EXIT_OK


def run_import_linuxcnc(args: argparse.Namespace) -> int:
    from calib.machine.linuxcnc import read_configuration

    probe = tuple(float_list(args.probe)) if args.probe else (0.0, 0.0, 0.0)
    if len(probe) != 3:
        raise HexcalError("--probe: expected x,y,z in mm (the tool point in the platform frame)")
    default = Path(args.file).with_suffix(".toml").name  # FILE's name, in the working directory
    out = check_output(Path(args.out or default), inputs=[("FILE", args.file), ("--ini", args.ini)], force=args.force)
    imported = read_configuration(args.file, args.ini, probe=probe, units=args.units)
    warn(imported.warnings)
    geometry = imported.machine  # the configuration's units recorded: the export writes them again
    for note in geometry.notes:
        print(f"{args.file}: {note}")
    if not args.probe:
        print(
            f"hexcal: warning: {args.file}: no --probe given: the probe ball (the tool point, a calibration "
            "parameter under C1) is put at the origin of the HAL file's platform frame (LinuxCNC's controlled "
            "point); give --probe x,y,z (mm, in that frame) or edit [probe] ball in the machine file",
            file=sys.stderr,
        )
    geometry.save(out)
    if args.json:  # the machine file's tables, as it was written
        tables = tomllib.loads(out.read_text(encoding="utf-8"))
        print_json({"written": str(out), "notes": list(geometry.notes), "warnings": list(imported.warnings), **tables})
    print(f"machine file written to {out} (the configuration's units, {imported.units}, recorded for the export)")
    return EXIT_OK


def _setp_values(hal: str) -> dict[str, float]:
    """The ``setp`` pins and values of an exported HAL snippet (what genhexkins reads)."""
    lines = (line.split("#", 1)[0].split() for line in hal.splitlines())
    return {words[1]: float(words[2]) for words in lines if len(words) == 3 and words[0] == "setp"}


def run_export_linuxcnc(args: argparse.Namespace) -> int:
    from calib.machine import linuxcnc

    out = Path(args.out or ".")
    hal_file, ini_file = out / "genhexkins.hal", out / "genhexkins-joints.ini"
    for path in (hal_file, ini_file):
        check_output(path, inputs=[("MACHINE", args.machine)], force=args.force)
    geometry = Geometry.load(args.machine)
    recorded = linuxcnc.recorded_units(geometry)
    units = args.units or recorded or "mm"
    if recorded is not None and units != recorded:
        warn(
            [
                f"{args.machine} came from a configuration in {recorded} ([controller] {linuxcnc.UNITS_KEY}); "
                f"writing {units} as --units asks: the INI's [TRAJ] LINEAR_UNITS must then be {units}"
            ]
        )
    hal, ini = linuxcnc.export_hal(
        geometry, source=str(args.machine), run=args.run or "", units=units, controlled_point=args.controlled_point
    )
    if args.controlled_point == "probe":
        geometry = linuxcnc.controlled_at_probe(geometry)
    tables = {out / name: text for name, text in linuxcnc.compensation_files(geometry, units).items()}
    for path in tables:
        check_output(path, inputs=[("MACHINE", args.machine)], force=args.force)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(hal_file, hal)
    write_text_atomic(ini_file, ini + "\n")
    for path, text in tables.items():
        write_text_atomic(path, text)
    written = [str(hal_file), str(ini_file), *map(str, tables)]
    print_json(
        {"written": written, "units": units, "controlled_point": args.controlled_point, "setp": _setp_values(hal)}
    )
    print(
        f"written: {hal_file} (setp lines to include), {ini_file} ([TRAJ] HOME; HOME_OFFSET, HOME and limits per joint)"
    )
    if tables:
        print(
            f"  {len(tables)} compensation tables (COMP_FILE, the screws' lead and the play per joint): copy them "
            "beside your INI file"
        )
    for note in linuxcnc.home_moved_note(geometry, units):
        print(f"  {note.removeprefix('# NOTE: ')}: copy the new one into your INI file")
    tool = linuxcnc.user_point(geometry, geometry.probe_ball)
    if float(np.hypot(tool[0], tool[1])) > linuxcnc.ON_AXIS:  # no tool offset reaches it: say what does
        print(
            f"  the probe/tool point is off the platform frame's Z axis ({_vec(tool)} mm): genhexkins' tool-offset "
            "acts along Z only; --controlled-point probe makes it LinuxCNC's controlled point"
        )
    return EXIT_OK


def add_parsers(commands) -> None:
    machine = commands.add_parser("machine", help="inspect and validate machine files")
    machine_commands = machine.add_subparsers(dest="machine_command", required=True, metavar="ACTION")
    show = machine_commands.add_parser(
        "show", help="geometry, parameter vector and workspace summary of a machine", handler=run_machine_show
    )
    show.add_argument(
        "machine",
        metavar="NAME|PATH",
        help=f"an embedded machine ({', '.join(available_machines())}) or a machine file",
    )
    add_json_option(show, "the machine's report")
    tie = machine_commands.add_parser(
        "tie",
        help="tie a machine's shared joints: legs sharing a joint end on one point (fewer parameters)",
        handler=run_machine_tie,
    )
    tie.add_argument("file", help="machine file (or embedded name)")
    tie.add_argument("--out", required=True, help="the tied machine file")
    tie.add_argument("--force", action="store_true", help="replace an existing file")
    add_json_option(tie, "the machine file written and its parameters")
    check = machine_commands.add_parser("check", help="validate a machine file", handler=run_machine_check)
    check.add_argument("path", metavar="PATH", help="machine file (TOML)")
    add_json_option(check, "the verdict and the machine's report (machine show's keys)")

    importer = commands.add_parser("import", help="import a machine from another format")
    formats = importer.add_subparsers(dest="import_kind", required=True, metavar="FORMAT")
    import_cnc = formats.add_parser("linuxcnc", help="genhexkins setp lines of a HAL file", handler=run_import_linuxcnc)
    import_cnc.add_argument("file", help="HAL file")
    import_cnc.add_argument(
        "--ini",
        required=True,
        help="INI file with HOME_OFFSET per [JOINT_n] (the leg offsets), [TRAJ] LINEAR_UNITS and the joints' limits",
    )
    import_cnc.add_argument(
        "--units",
        choices=("mm", "inch"),
        help="the configuration's length unit, for an INI without [TRAJ] LINEAR_UNITS (default: the INI's; "
        "refused without either, and beside a LINEAR_UNITS that differs)",
    )
    import_cnc.add_argument(
        "--probe",
        help="tool point in the platform frame, x,y,z mm (default: P1, the platform frame's origin, with a warning)",
    )
    import_cnc.add_argument("--out", help="machine file to write (default: FILE's name with .toml)")
    import_cnc.add_argument("--force", action="store_true", help="replace an existing --out file")
    add_json_option(import_cnc, "the machine file written (its tables) and the import's notes")

    exporter = commands.add_parser("export", help="export a machine to another format")
    formats = exporter.add_subparsers(dest="export_kind", required=True, metavar="FORMAT")
    export_cnc = formats.add_parser(
        "linuxcnc", help="genhexkins HAL snippet and INI joint offsets", handler=run_export_linuxcnc
    )
    export_cnc.add_argument("machine", help="machine file (e.g. a run's calibrated.toml)")
    export_cnc.add_argument("--out", help="folder for genhexkins.hal and genhexkins-joints.ini (default: .)")
    export_cnc.add_argument("--run", help="the run it came from, written into the comments (default: none)")
    export_cnc.add_argument(
        "--units",
        choices=("mm", "inch"),
        help="the configuration's [TRAJ] LINEAR_UNITS (default: the units the machine file recorded at import, "
        "else mm)",
    )
    export_cnc.add_argument(
        "--controlled-point",
        choices=("frame", "probe"),
        default="frame",
        help="LinuxCNC's controlled point: the platform frame's origin (kept from the import), or the probe/tool "
        "point (the platform joints written relative to it: genhexkins' tool-offset reaches only along Z)",
    )
    export_cnc.add_argument("--force", action="store_true", help="replace existing files in --out")
    add_json_option(export_cnc, "the files written and the genhexkins pins' values")
