"""The ``hexcal`` command line.

Every user error (a bad file, an unreachable request, a solver that did not
converge) is printed as one message naming the input, without a traceback,
and the command exits non-zero. Commands that need the testbed import it
lazily, so that ``calib`` itself never loads MuJoCo.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Callable, Sequence

import numpy as np

from .constraints import TWIST_COORDINATES
from .geometry import PARAMETER_NAMES, Geometry, available_machines
from .workspace import workspace_summary

logger = logging.getLogger("hexcal")

EXIT_OK = 0
EXIT_USER_ERROR = 1
EXIT_INTERNAL_ERROR = 3


def _machine_report(geometry: Geometry, source: str) -> dict[str, object]:
    summary = workspace_summary(geometry)
    return {
        "name": geometry.name,
        "source": source,
        "notes": list(geometry.notes),
        "base_joints_mm": geometry.base_joints.tolist(),
        "platform_joints_mm": geometry.platform_joints.tolist(),
        "leg_offsets_mm": geometry.leg_offsets.tolist(),
        "stroke_mm": geometry.stroke.tolist(),
        "base_origin_mm": geometry.base_origin.tolist(),
        "probe_ball_mm": geometry.probe_ball.tolist(),
        "indicator_balls_mm": geometry.indicator_balls.tolist(),
        "parameters": dict(zip(PARAMETER_NAMES, geometry.parameters().tolist(), strict=True)),
        "workspace": summary.to_dict(),
    }


def _print_machine(report: dict[str, object]) -> None:
    out = sys.stdout.write
    out(f"machine {report['name']}  ({report['source']})\n")
    for note in report["notes"]:
        out(f"  loader: {note}\n")
    out("\n  i     B_ix      B_iy      B_iz  |    P_ix      P_iy      P_iz  |   q_off")
    out("   (mm; B in {B}, P in {P})\n")
    for i in range(6):
        b, p = report["base_joints_mm"][i], report["platform_joints_mm"][i]
        q = report["leg_offsets_mm"][i]
        row = " ".join(f"{v:9.3f}" for v in b) + " | " + " ".join(f"{v:9.3f}" for v in p)
        out(f"  {i + 1} {row} | {q:8.3f}\n")
    lower, upper = report["stroke_mm"]
    out(f"\n  stroke (encoder range)    [{lower:g}, {upper:g}] mm\n")
    out(f"  base origin W_B1          {_vec(report['base_origin_mm'])} mm in {{W}}\n")
    out(f"  probe ball P_E            {_vec(report['probe_ball_mm'])} mm in {{P}}\n")
    for k, ball in enumerate(report["indicator_balls_mm"]):
        out(f"  indicator ball {k + 1}          {_vec(ball)} mm in {{P}}\n")
    out("\n  parameter vector rho (39; the first 36 are kinematic, PE* join under C1), mm:\n")
    items = list(report["parameters"].items())
    for start in range(0, len(items), 6):
        out("   " + "".join(f" {name:>6} {value:10.3f}" for name, value in items[start : start + 6]) + "\n")
    workspace = report["workspace"]
    home = workspace["home_pose"]
    out("\n  workspace\n")
    out(
        "    home pose (encoders at 0): "
        + ", ".join(f"{n}={home[n]:.6g}" for n in TWIST_COORDINATES)
        + "  (rad, mm)\n"
    )
    out(f"    probe ball at home:        {_vec(workspace['probe_home_mm'])} mm in {{W}}\n")
    out("    reach from home along one coordinate, within the stroke:\n")
    for name, (low, high) in workspace["reach_from_home"].items():
        unit = "rad" if name.startswith("w") else "mm"
        out(f"      {name}: [{low:+.4g}, {high:+.4g}] {unit}\n")


def _vec(values: Sequence[float]) -> str:
    return "[" + ", ".join(f"{v:.3f}" for v in values) + "]"


def _cmd_machine_show(args: argparse.Namespace) -> int:
    geometry = Geometry.load(args.machine)
    report = _machine_report(geometry, str(args.machine))
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        _print_machine(report)
    return EXIT_OK


def _cmd_machine_check(args: argparse.Namespace) -> int:
    geometry = Geometry.load(args.path)
    home = geometry.home_pose  # raises if the legs do not close at encoder zero
    summary = workspace_summary(geometry)
    for note in geometry.notes:
        print(f"{args.path}: loader: {note}")
    z_low, z_high = summary.reach[5]
    print(
        f"{args.path}: ok: machine '{geometry.name}', home pose "
        f"[{', '.join(f'{v:.6g}' for v in home)}], platform height reach "
        f"[{z_low:+.1f}, {z_high:+.1f}] mm from home"
    )
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hexcal",
        description="Kinematic calibration of hexapod machine tools with a surface plate and indicators.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress and details")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    machine = commands.add_parser("machine", help="inspect and validate machine files")
    machine_commands = machine.add_subparsers(dest="machine_command", required=True, metavar="ACTION")
    show = machine_commands.add_parser(
        "show", help="geometry, parameter vector and workspace summary of a machine"
    )
    show.add_argument(
        "machine",
        metavar="NAME|PATH",
        help=f"an embedded machine ({', '.join(available_machines())}) or a machine file",
    )
    show.add_argument("--json", action="store_true", help="print a JSON object instead of text")
    show.set_defaults(handler=_cmd_machine_show)
    check = machine_commands.add_parser("check", help="validate a machine file")
    check.add_argument("path", metavar="PATH", help="machine file (TOML)")
    check.set_defaults(handler=_cmd_machine_check)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    np.set_printoptions(suppress=True)
    handler: Callable[[argparse.Namespace], int] = args.handler
    try:
        return handler(args)
    except KeyboardInterrupt:
        print("hexcal: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (e.g. `| head`): stop quietly, as other Unix tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except (ValueError, OSError) as error:
        print(f"hexcal: error: {error}", file=sys.stderr)
        return EXIT_USER_ERROR
    except Exception as error:
        if args.debug:
            raise
        print(
            f"hexcal: internal error: {type(error).__name__}: {error} (run with --debug for the traceback)",
            file=sys.stderr,
        )
        return EXIT_INTERNAL_ERROR


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
