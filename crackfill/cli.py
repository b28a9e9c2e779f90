"""The ``crackfill`` command.

Each sub-command is one stage or one job; its ``--help`` explains the inputs and outputs
with an example. Errors a user can fix (:class:`~crackfill.errors.CrackfillError`) are
printed as one message without a traceback, with exit status 1.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from crackfill import __version__
from crackfill.errors import CrackfillError

__all__ = ["main", "build_parser"]

_EPILOG = """\
examples:
  crackfill station check stations/ur10e_bench.toml   validate a station file
  crackfill station list                             the stations shipped with crackfill
  crackfill specimen y_branch --stl y_branch.stl      a crack specimen to 3D-print
  crackfill bench                                    speed of the simulator and kinematics

Run 'crackfill COMMAND --help' for the inputs, outputs and an example of each command.
"""


def _station_check(args: argparse.Namespace) -> int:
    from crackfill.station import load_station

    station = load_station(args.station, specimen=args.specimen)
    print(station.summary())
    print(f"ok: {station.source}")
    return 0


def _station_list(args: argparse.Namespace) -> int:
    from crackfill import resources

    default = resources.default_station()
    for path in resources.list_stations():
        mark = "  (default)" if path == default else ""
        print(f"{path.stem:24s} {path}{mark}")
    return 0


def _specimen(args: argparse.Namespace) -> int:
    from crackfill.sim.mesh import specimen_mesh, write_stl
    from crackfill.sim.specimen import load_specimen

    specimen = load_specimen(args.spec)
    size = specimen.size * 1e3
    print(f"specimen {specimen.name}: block {size[0]:g} x {size[1]:g} x {size[2]:g} mm")
    for i, crack in enumerate(specimen.spec.cracks):
        s = np.linspace(0.0, specimen.length(i), 201)
        area = specimen.area(i, s) * 1e6
        width = specimen.width(i, s) * 1e3
        print(f"  crack {crack.id}: {crack.shape}, length {specimen.length(i) * 1e3:.1f} mm, "
              f"width {width.min():.1f}-{width.max():.1f} mm, "
              f"area {area.min():.1f}-{area.max():.1f} mm^2")
    if args.stl:
        vertices, faces = specimen_mesh(specimen, resolution=args.resolution_mm * 1e-3)
        path = write_stl(args.stl, vertices, faces)
        print(f"wrote {path} ({len(faces)} triangles, mm)")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from crackfill.bench import BENCHES

    names = args.only or list(BENCHES)
    unknown = [n for n in names if n not in BENCHES]
    if unknown:
        raise CrackfillError(f"unknown bench {', '.join(unknown)}; choose from {', '.join(BENCHES)}")
    for name in names:
        what, run = BENCHES[name]
        print(f"{name:11s} {what}", flush=True)
        figures = run(args.quick)
        for key_, value in figures.items():
            text = f"{value:.4g}" if isinstance(value, float) else str(value)
            print(f"{'':11s} {key_} = {text}")
    return 0


def _add_station_commands(sub) -> None:
    station = sub.add_parser(
        "station",
        help="check or list station files",
        description="Station files describe one work cell: robot, tool, camera, laser, "
        "extruder, specimen and safety limits.",
    )
    station_sub = station.add_subparsers(dest="station_command", metavar="ACTION", required=True)
    check = station_sub.add_parser(
        "check",
        help="validate a station file and print a summary",
        description="Validate a station file: every unknown, missing or out-of-range key is "
        "reported with the file and key path. Exit status 1 on any problem.",
        epilog="example:\n  crackfill station check stations/ur10e_bench.toml\n"
        "  crackfill station check ur10e_bench        (a shipped station, by name)\n"
        "  crackfill station check --specimen s_curve (the default station, another specimen)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    check.add_argument(
        "station", nargs="?", default=None,
        help="station file or the name of a shipped station (default: the default station)",
    )
    check.add_argument("--specimen", metavar="NAME",
                       help="use this specimen (file or shipped name) instead of the station's")
    check.set_defaults(func=_station_check)
    listing = station_sub.add_parser("list", help="list the shipped station files")
    listing.set_defaults(func=_station_list)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="crackfill",
        description="Robotic crack repair: find a crack with an RGB-D camera, measure it with a "
        "laser line scanner, plan a fill with a speed at every point and write a checked "
        "URScript program for a UR10e.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"crackfill {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_station_commands(sub)

    specimen = sub.add_parser(
        "specimen",
        help="summarise a crack specimen and write its STL for 3D printing",
        description="Read a specimen file (block, cracks, width and depth profiles, shape), print "
        "its cracks, and with --stl write a watertight binary STL in mm for a 3D printer.",
        epilog="examples:\n  crackfill specimen stations/specimens/y_branch.toml --stl y_branch.stl\n"
        "  crackfill specimen s_curve        (a shipped specimen, by name)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    specimen.add_argument("spec", help="specimen file (.toml) or the name of a shipped specimen")
    specimen.add_argument("--stl", metavar="OUT.stl", help="write the mesh to this file")
    specimen.add_argument("--resolution-mm", type=float, default=0.25,
                          help="vertex spacing along the grooves in mm (default 0.25)")
    specimen.set_defaults(func=_specimen)

    bench = sub.add_parser(
        "bench",
        help="measure the speed of the parts that have a speed target",
        description="Time each part on this machine and print the figures (simulated camera "
        "frame, laser profile, deposition, kinematics, specimen mesh).",
        epilog="examples:\n  crackfill bench\n  crackfill bench --only camera laser --quick",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    bench.add_argument("--only", nargs="+", metavar="NAME", help="run only these benches")
    bench.add_argument("--quick", action="store_true", help="fewer repeats")
    bench.set_defaults(func=_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except CrackfillError as exc:
        print(f"crackfill: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("crackfill: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
