"""The ``crackfill`` command.

Each sub-command is one stage or one job; its ``--help`` explains the inputs and outputs
with an example. Errors a user can fix (:class:`~crackfill.errors.CrackfillError`) are
printed as one message without a traceback, with exit status 1.

One module per group of sub-commands, each with its arguments beside its handler
(``add_commands(sub)`` adds the group's sub-commands to the parser):

- :mod:`.station`: ``station check``, ``station list``, ``specimen``
- :mod:`.capture`: ``simulate``, ``detect``, ``refine`` (the sensors to refined waypoints)
- :mod:`.fill`: ``calibrate``, ``plan``, ``compile`` (the extrusion model to a program)
- :mod:`.check`: ``check``, ``preview`` (a URScript program)
- :mod:`.run`: ``run``, ``bench`` (the whole job, the measurements)
- :mod:`.robot`: ``upload``, ``export``, ``extruder``, ``extruder-sim``
- :mod:`.segmentation`: ``train-segmentation``, ``eval-segmentation``
- :mod:`.args`: the argument types and readers the groups share

A group module imports only :mod:`argparse` at its top; a handler imports the stages it calls
when it runs, so that ``crackfill --help`` and ``crackfill check`` start without numpy, scipy
or the simulator. Handlers only read their arguments, call a stage and print.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from collections.abc import Sequence

from crackfill import __version__
from crackfill.cli import capture, check, fill, robot, run, segmentation, station
from crackfill.errors import CrackfillError, CrackfillWarning

__all__ = ["main", "build_parser"]

#: The groups in the order ``crackfill --help`` lists them.
GROUPS = (station, capture, fill, check, run, robot, segmentation)

_EPILOG = """\
examples:
  crackfill station check stations/ur10e_bench.toml   validate a station file
  crackfill station list                             the stations shipped with crackfill
  crackfill specimen y_branch --stl y_branch.stl      a crack specimen to 3D-print
  crackfill simulate --specimen s_curve --out sim/   a simulated RGB-D frame and laser profile
  crackfill detect sim/frame_rgb.png --depth sim/frame_depth.png \\
      --intrinsics sim/frame_intrinsics.json --pose sim/frame_pose.txt --out det/
  crackfill refine det/cracks.json --profiles scans/ -o waypoints.json
  crackfill calibrate --out cal/                     extrusion calibration: Table 1, model.json
  crackfill plan waypoints.json --model model.json -o plan.json   speeds, flow, moves
  crackfill touch-up scans/ --waypoints waypoints.json --model model.json -o touch.json
                                                     touch up what a fill left open
  crackfill check fill.script                        check a URScript program
  crackfill simulate fill.script --out sim/          run it: cycle time, TCP trajectory
  crackfill preview fill.script -o preview.html      watch it in 3D in a browser, offline
  crackfill bench                                    speed of the simulator and kinematics
  crackfill eval-segmentation imgs/ masks/ --json eval.json   score the segmentation model
  crackfill train-segmentation --data ../shared/data/cracks --out seg/   train it (train extra)

Run 'crackfill COMMAND --help' for the inputs, outputs and an example of each command.
"""


class _Parser(argparse.ArgumentParser):
    """Keeps the line breaks of descriptions and example epilogs (for every sub-command), and
    says a bad command line in one ``crackfill: error:`` line (exit status 2, as argparse)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message):
        self.exit(2, f"crackfill: error: {self.prog}: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="crackfill",
        description="Robotic crack repair: find a crack with an RGB-D camera, measure it with a "
        "laser line scanner, plan a fill with a speed at every point and write a checked "
        "URScript program for a UR10e.",
        epilog=_EPILOG,
    )
    parser.add_argument("--version", action="version", version=f"crackfill {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for group in GROUPS:
        group.add_commands(sub)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """A crackfill warning as one line on stderr; any other the usual way."""
    if issubclass(category, CrackfillWarning):
        print(f"crackfill: warning: {message}", file=sys.stderr, flush=True)
    else:
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings():   # restores showwarning and the filters on exit
            warnings.simplefilter("always", CrackfillWarning)
            warnings.showwarning = _show_warning
            status = args.func(args)
            sys.stdout.flush()  # a closed pipe shows here, not at the interpreter's exit
            return status
    except CrackfillError as exc:
        return _error(str(exc))
    except BrokenPipeError:
        # The reader went away (`crackfill check x.script | head`): stop quietly, as the
        # Python docs recommend, with stdout on devnull so that the exit's flush is silent.
        _stdout_to_devnull()
        return 1
    except KeyboardInterrupt:
        print("crackfill: interrupted", file=sys.stderr)
        return 130
    # Anything else a user can cause: one line, never a traceback. The inputs are guarded
    # where they are read (the URScript parser limits nesting, --host is checked); these
    # are the last line of defence.
    except RecursionError:
        return _error("the input is nested too deeply to read (brackets, blocks or "
                      "operators inside each other)")
    except UnicodeError as exc:
        return _error(f"text that cannot be read or encoded: {exc}")
    except OSError as exc:
        return _error(_os_error_text(exc))


def console() -> None:
    """The ``crackfill`` command and ``python -m crackfill``: :func:`main`, then out of the
    process at once.

    A ``crackfill run`` leaves about 1.2 GB of arrays and a few thousand modules' objects;
    the interpreter's own shutdown frees them one by one, 0.3-0.4 s of the few seconds a
    second run takes (docs/speed.md). By the time main() returns every file is written
    (atomically, closed), every worker pool joined and stdout flushed, so the process ends
    with :func:`os._exit` after flushing stderr too. atexit handlers do not run: crackfill
    registers none, and whatever must be cleaned up is closed by its ``with``. Tests and
    other callers use :func:`main`, which returns.
    """
    status = main()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (BrokenPipeError, ValueError):       # the reader went away, or closed
            pass
    os._exit(0 if status is None else int(status))


def _error(message: str) -> int:
    """Print one ``crackfill: error:`` line; status 1."""
    try:
        print(f"crackfill: error: {message}", file=sys.stderr, flush=True)
    except BrokenPipeError:  # stderr gone too
        pass
    return 1


def _os_error_text(exc: OSError) -> str:
    """``PATH: reason`` for an OS error (``PATH -> OTHER`` for a rename), else the reason."""
    why = exc.strerror or str(exc)
    if exc.filename is None:
        return why
    where = str(exc.filename) + (f" -> {exc.filename2}" if exc.filename2 is not None else "")
    return f"{where}: {why}"


def _stdout_to_devnull() -> None:
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # no file descriptor (stdout replaced in-process)
        pass
