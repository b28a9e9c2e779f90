"""The ``crackfill`` command.

Each sub-command is one stage or one job; its ``--help`` explains the inputs and outputs
with an example. Errors a user can fix (:class:`~crackfill.errors.CrackfillError`) are
printed as one message without a traceback, with exit status 1.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from crackfill import __version__
from crackfill.errors import CrackfillError

__all__ = ["main", "build_parser"]

_EPILOG = """\
examples:
  crackfill station check stations/ur10e_bench.toml   validate a station file
  crackfill station list                             the stations shipped with crackfill

Run 'crackfill COMMAND --help' for the inputs, outputs and an example of each command.
"""


def _station_check(args: argparse.Namespace) -> int:
    from crackfill.station import load_station

    station = load_station(args.station)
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
        "  crackfill station check ur10e_bench        (a shipped station, by name)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    check.add_argument(
        "station", nargs="?", default=None,
        help="station file or the name of a shipped station (default: the default station)",
    )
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
