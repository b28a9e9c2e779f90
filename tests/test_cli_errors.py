"""Issue 22, items 4, 5 and 8: what a user can cause is one line, never a traceback, and a
failure writes nothing.

Every case asserts the exit status, the one ``crackfill: error:`` line (for an option
argparse rejects, ``crackfill: error: crackfill CMD: argument --X: ...``, status 2), no
traceback, and that no file was written.

The tests run as root here, where ``chmod`` does not stop a write: a folder that cannot be
written is made either with a path under a regular FILE (``blocker.txt/out``: the
NotADirectoryError a read-only folder stands for), or by monkeypatching ``os.access`` /
``tempfile.mkstemp`` to answer as a read-only folder would. A real ``chmod`` test runs too
where the tests are not root.
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

from crackfill.cli import main

REPO = Path(__file__).resolve().parents[1]
PROGRAM = REPO / "tests" / "golden" / "straight.script"  # socket form, station ur10e_bench


def one_error(err: str, *, status_line: str = "crackfill: error:", alone: bool = True) -> str:
    """The one error line of ``err`` (asserting there is exactly one, and no traceback);
    ``alone``: and nothing else on stderr but warnings, each one line."""
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.startswith(status_line)]
    assert len(lines) == 1, err
    if alone and status_line == "crackfill: error:":
        assert all(line.startswith("crackfill: ") for line in err.splitlines()), err
    return lines[0]


def listing(folder: Path) -> list[str]:
    """Every path under ``folder`` (hidden ones too), relative, sorted."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.fixture
def blocker(tmp_path) -> Path:
    """A regular file: ``blocker / "out"`` is a folder that cannot be made."""
    path = tmp_path / "blocker.txt"
    path.write_text("not a folder\n")
    return path


# The writing commands, each with its output at {out} (a folder) or {file} (a file); the
# inputs need not exist: the output is checked before anything is read or computed.
WRITERS = {
    "specimen --stl": ["specimen", "straight_horizontal", "--stl", "{file}"],
    "simulate": ["simulate", "--out", "{out}"],
    "simulate FILE.script": ["simulate", str(PROGRAM), "--out", "{out}"],
    "detect": ["detect", "frame_rgb.png", "--depth", "d.png", "--intrinsics", "k.json",
               "--pose", "pose.txt", "--out", "{out}"],
    "run": ["run", "--out", "{out}"],
    "refine --scan-poses": ["refine", "cracks.json", "--scan-poses", "{file}"],
    "refine -o": ["refine", "cracks.json", "--profiles", "scans", "-o", "{file}"],
    "plan": ["plan", "waypoints.json", "--model", "model.json", "-o", "{file}"],
    "compile": ["compile", "plan.json", "-o", "{file}"],
    "calibrate --out": ["calibrate", "--out", "{out}"],
    "calibrate --emit-script": ["calibrate", "--emit-script", "{file}"],
    "bench --out": ["bench", "--out", "{out}"],
    "export": ["export", str(PROGRAM), "--to", "{out}"],
    "eval-segmentation --json": ["eval-segmentation", "imgs", "masks", "--json", "{file}"],
    "eval-segmentation --figure": ["eval-segmentation", "imgs", "masks", "--figure", "{file}"],
    "train-segmentation": ["train-segmentation", "--data", "pool", "--out", "{out}"],
}


def writer_args(name: str, folder: Path) -> list[str]:
    """The command line of ``name`` writing into ``folder``."""
    return [a.format(out=folder / "out", file=folder / "result.out") if "{" in a else a
            for a in WRITERS[name]]


def no_work(monkeypatch):
    """Make the long jobs fail the test if they start: the output is checked first."""
    import crackfill.workflow

    def started(*args, **kwargs):
        raise AssertionError("the work started before the output was checked")

    monkeypatch.setattr(crackfill.workflow, "run_workflow", started)


@pytest.mark.parametrize("name", list(WRITERS))
def test_an_output_under_a_file_is_one_line_before_any_work(name, blocker, tmp_path, capsys,
                                                            monkeypatch):
    no_work(monkeypatch)
    before = listing(tmp_path)
    start = time.perf_counter()
    assert main(writer_args(name, blocker)) == 1
    assert time.perf_counter() - start < 10  # (run took 36 s before it looked at --out)
    line = one_error(capsys.readouterr().err)
    assert line.startswith(f"crackfill: error: {blocker}/")
    assert line.endswith(f": {blocker} is a file, not a folder")
    assert listing(tmp_path) == before
    assert blocker.read_text() == "not a folder\n"


@pytest.mark.parametrize("name", list(WRITERS))
def test_an_output_folder_without_write_permission_is_one_line(name, tmp_path, capsys,
                                                              monkeypatch):
    no_work(monkeypatch)
    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access

    def access(path, mode, *args, **kwargs):  # as a chmod 555 folder answers a non-root user
        if Path(path) == locked and mode & os.W_OK:
            return False
        return real_access(path, mode, *args, **kwargs)

    monkeypatch.setattr(os, "access", access)
    before = listing(tmp_path)
    assert main(writer_args(name, locked)) == 1
    line = one_error(capsys.readouterr().err)
    assert f"cannot write in {locked}: permission denied" in line
    assert listing(tmp_path) == before


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0,
                    reason="root writes through chmod 555 (the monkeypatched test stands in)")
def test_a_read_only_folder_is_one_line(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        assert main(["calibrate", "--emit-script", str(locked / "strips.script")]) == 1
        assert "permission denied" in one_error(capsys.readouterr().err)
        assert main(["export", str(PROGRAM), "--to", str(locked / "usb")]) == 1
        assert "permission denied" in one_error(capsys.readouterr().err)
        assert listing(locked) == []
    finally:
        locked.chmod(0o755)


def test_a_folder_where_the_output_file_goes_is_one_line(tmp_path, capsys):
    (tmp_path / "strips.script").mkdir()
    assert main(["calibrate", "--emit-script", str(tmp_path / "strips.script")]) == 1
    assert "strips.script: is a folder, not a file name" in one_error(capsys.readouterr().err)
    assert main(["simulate", "--out", str(PROGRAM)]) == 1
    assert f"{PROGRAM}: is a file, not a folder" in one_error(capsys.readouterr().err)
    assert listing(tmp_path) == ["strips.script"]


def refuse_temporary_files(monkeypatch, errno_: int = errno.EACCES):
    """``tempfile.mkstemp`` fails as in a folder that cannot be written (or on a full disk)."""

    def mkstemp(*args, **kwargs):
        raise OSError(errno_, os.strerror(errno_), kwargs.get("dir"))

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)


@pytest.mark.parametrize("argv, written", [
    (["calibrate", "--emit-script", "{tmp}/strips.script"], "{tmp}/strips.script"),
    (["specimen", "straight_horizontal", "--stl", "{tmp}/s.stl"], "{tmp}/s.stl"),
    (["simulate", str(PROGRAM), "--out", "{tmp}/sim"], "{tmp}/sim/straight.trajectory.csv"),
    (["export", str(PROGRAM), "--to", "{tmp}/usb"], "{tmp}/usb/straight_pendant.script"),
])
def test_a_permission_error_from_the_temporary_file_is_one_line(argv, written, tmp_path,
                                                                capsys, monkeypatch):
    refuse_temporary_files(monkeypatch)
    argv = [a.format(tmp=tmp_path) for a in argv]
    assert main(argv) == 1
    line = one_error(capsys.readouterr().err)
    assert line == f"crackfill: error: {written.format(tmp=tmp_path)}: cannot write it: " \
                   "Permission denied"
    assert listing(tmp_path) == []  # not even the output folder


def test_a_full_disk_is_one_line_naming_the_file_and_leaves_nothing(tmp_path, capsys,
                                                                    monkeypatch):
    def fsync(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", fsync)
    target = tmp_path / "strips.script"
    assert main(["calibrate", "--emit-script", str(target)]) == 1
    line = one_error(capsys.readouterr().err)
    assert line == f"crackfill: error: {target}: cannot write it: No space left on device"
    assert listing(tmp_path) == []


def fail_on_write(monkeypatch, nth: int):
    """The ``nth`` file written (1-based) fails as on a full disk."""
    import crackfill.fileio

    count = {"n": 0}
    real_fsync = os.fsync

    def fsync(fd):
        count["n"] += 1
        if count["n"] == nth:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_fsync(fd)

    monkeypatch.setattr(crackfill.fileio.os, "fsync", fsync)


def test_export_writes_both_files_or_neither(tmp_path, capsys, monkeypatch):
    usb = tmp_path / "usb"
    fail_on_write(monkeypatch, 2)  # the README, after the program
    assert main(["export", str(PROGRAM), "--to", str(usb)]) == 1
    line = one_error(capsys.readouterr().err)
    assert line == (f"crackfill: error: {usb / 'README.txt'}: cannot write it: No space left "
                    "on device")  # where it was going, not the temporary folder
    assert listing(tmp_path) == []
    # An existing folder keeps what it held, unchanged, and gets no half of the output.
    usb.mkdir()
    (usb / "README.txt").write_text("older")
    (usb / "notes.txt").write_text("mine")
    fail_on_write(monkeypatch, 2)
    assert main(["export", str(PROGRAM), "--to", str(usb)]) == 1
    one_error(capsys.readouterr().err)
    assert listing(usb) == ["README.txt", "notes.txt"]
    assert (usb / "README.txt").read_text() == "older"
    monkeypatch.undo()
    assert main(["export", str(PROGRAM), "--to", str(usb)]) == 0
    assert listing(usb) == ["README.txt", "notes.txt", "straight_pendant.script"]
    assert (usb / "README.txt").read_text() != "older"


@pytest.mark.slow
def test_simulate_writes_all_seven_files_or_none(tmp_path, capsys, monkeypatch):
    import crackfill.report.figures

    def figure(*args, **kwargs):  # the last step, after six files
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), "simulation.png")

    monkeypatch.setattr(crackfill.report.figures, "simulation_figure", figure)
    out = tmp_path / "sim"
    assert main(["simulate", "--out", str(out)]) == 1
    assert one_error(capsys.readouterr().err) == ("crackfill: error: simulation.png: No space "
                                                  "left on device")
    assert listing(tmp_path) == []


@pytest.mark.parametrize("argv, option", [
    (["simulate", "--seed", "-1", "--out", "{tmp}/sim"], "--seed"),
    (["run", "--seed", "-1", "--out", "{tmp}/run"], "--seed"),
    (["calibrate", "--seed", "-1", "--out", "{tmp}/cal"], "--seed"),
    (["train-segmentation", "--data", "d", "--seed", "-1", "--out", "{tmp}/t"], "--seed"),
    (["simulate", "--seed", "x", "--out", "{tmp}/sim"], "--seed"),
    (["upload", str(PROGRAM), "--host", "192.168.1.10", "--timeout", "-1"], "--timeout"),
    (["upload", str(PROGRAM), "--host", "192.168.1.10", "--timeout", "nan"], "--timeout"),
    (["upload", str(PROGRAM), "--host", "192.168.1.10", "--dashboard-port", "-1"],
     "--dashboard-port"),
    (["upload", str(PROGRAM), "--host", "192.168.1.10", "--primary-port", "70000"],
     "--primary-port"),
    (["extruder", "status", "--port", "/dev/null", "--timeout", "-1"], "--timeout"),
    (["upload", str(PROGRAM), "--host", "not..a..host"], "--host"),
    (["upload", str(PROGRAM), "--host", "robot-.local"], "--host"),
    (["upload", str(PROGRAM), "--host", "a" * 64 + ".local"], "--host"),
    (["upload", str(PROGRAM), "--host", ""], "--host"),
])
def test_a_bad_option_is_refused_by_argparse_in_one_line(argv, option, tmp_path, capsys,
                                                        monkeypatch):
    import socket

    def connect(*args, **kwargs):
        raise AssertionError("a connection was tried")

    monkeypatch.setattr(socket, "create_connection", connect)
    with pytest.raises(SystemExit) as exit_info:
        main([a.format(tmp=tmp_path) for a in argv])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    line = one_error(err)
    assert line.startswith(f"crackfill: error: crackfill {argv[0]}: argument {option}: ")
    assert line.endswith(f"(see 'crackfill {argv[0]} --help')")
    assert listing(tmp_path) == []


def test_good_hosts_pass_the_check():
    from crackfill.cli.args import host_arg

    for host in ("192.168.1.10", "::1", "fe80::1", "ur10e", "ur10e.local", "robot_2.lab.",
                 "a" * 63 + ".example.com"):
        assert host_arg(host) == host


def test_compile_of_a_folder_or_a_binary_file_is_one_line(tmp_path, capsys):
    folder = tmp_path / "plan_dir"
    folder.mkdir()
    binary = tmp_path / "plan.bin"
    binary.write_bytes(bytes(range(256)) * 4)
    out = tmp_path / "fill.script"
    assert main(["compile", str(folder), "-o", str(out)]) == 1
    assert one_error(capsys.readouterr().err) == (f"crackfill: error: {folder}: is a folder, "
                                                  "not a JSON file")
    assert main(["compile", str(binary), "-o", str(out)]) == 1
    assert one_error(capsys.readouterr().err) == (f"crackfill: error: {binary}: not a text "
                                                  "(UTF-8) JSON file")
    assert listing(tmp_path) == ["plan.bin", "plan_dir"]


def test_a_binary_station_or_specimen_file_is_one_line(tmp_path, capsys):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)))
    for argv, what in ((["station", "check", str(binary)], "station"),
                       (["specimen", str(binary)], "specimen")):
        assert main(argv) == 1
        line = one_error(capsys.readouterr().err)
        assert line.startswith(f"crackfill: error: {binary}: cannot read the {what} file: ")


NESTED = {
    "brackets": "x = " + "(" * 1000 + "1" + ")" * 1000,
    "lists": "x = " + "[" * 1000 + "1" + "]" * 1000,
    "calls": "x = " + "abs(" * 1000 + "1" + ")" * 1000,
    "signs": "x = " + "-" * 1000 + "1",
    "nots": "x = " + "not " * 1000 + "True",
    "a long sum": "x = " + " + ".join(["1"] * 5000),
    "blocks": "\n".join(["if True:"] * 1000 + ["x = 1"] + ["end"] * 1000),
}


@pytest.mark.parametrize("what", list(NESTED))
def test_check_of_a_program_nested_1000_deep_is_one_line(what, tmp_path, capsys):
    path = tmp_path / "deep.script"
    path.write_text("def deep():\n" + NESTED[what] + "\nend\n")
    assert main(["check", str(path)]) == 1
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err and captured.err == ""
    errors = [line for line in captured.out.splitlines() if ": error: " in line]
    assert len(errors) == 1
    assert errors[0].startswith(f"{path}:")
    assert ": error: nested too deeply: more than 100 " in errors[0]
    # simulate parses the same way: one crackfill: error: line with FILE:LINE:COL
    assert main(["simulate", str(path), "--out", str(tmp_path / "sim")]) == 1
    line = one_error(capsys.readouterr().err)
    assert line.startswith(f"crackfill: error: {path}:") and "nested too deeply" in line
    assert listing(tmp_path) == ["deep.script"]


def test_the_nesting_limit_leaves_room_for_the_checker_and_the_interpreter():
    """At the limit the parser, check and the interpreter (all recursive) still run, with
    the stack of a deep caller (pytest's, a plugin's) already used."""
    from crackfill.station import load_station
    from crackfill.urscript.check import check
    from crackfill.urscript.interpret import interpret
    from crackfill.urscript.parser import MAX_NESTING

    station = load_station(None)
    n = MAX_NESTING - 3
    move = "  movel(p[0.1, -0.6, 0.3, 0, 3.1416, 0], a=0.1, v=0.05)\n"
    k = n // 2  # a call is two levels: the call and its argument
    m = n - 3  # the program and the def are two blocks, the condition y > 0 two levels
    bodies = ["x = " + "(" * n + "1" + ")" * n, "x = " + "-" * n + "y",
              "x = " + " + ".join(["y"] * n), "x = " + "floor(" * k + "y" + ")" * k,
              "\n".join(["if y > 0:"] * m + ["x = 1"] + ["end"] * m)]

    def deep(k, job):
        return deep(k - 1, job) if k else job()

    for body in bodies:
        text = "def f():\n  y = 1\n  x = 0\n" + move + body + "\n" + move + "end\n"
        diagnostics = deep(150, lambda: check(text, filename="f.script", station=station))
        assert not [d for d in diagnostics if d.severity == "error"], body[:40]
        deep(150, lambda: interpret(text, station=station, filename="f.script"))


def test_output_into_a_closed_pipe_ends_quietly_with_status_1():
    """`crackfill check long.script | head -1`: the reader goes away; no traceback."""
    program = REPO / "tests" / "golden" / "long_5000.script"
    for argv in (["check", str(program)], ["station", "list"]):
        child = subprocess.Popen([sys.executable, "-m", "crackfill", *argv],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
        child.stdout.close()  # the reader is gone before the first line
        err = child.stderr.read().decode()
        assert child.wait(timeout=120) == 1, err
        assert err == "", err


def test_the_command_ends_at_once_with_its_whole_output_and_status(capsys, tmp_path):
    """console() leaves with os._exit: what main() printed is all there, piped, and the
    status is main()'s (0, or 1 for an error)."""
    for argv, status in ((["station", "list"], 0), (["check", str(tmp_path / "no.script")], 1)):
        assert main(argv) == status
        said = capsys.readouterr()
        child = subprocess.run([sys.executable, "-m", "crackfill", *argv], capture_output=True,
                               text=True, cwd=REPO, timeout=120)
        assert (child.returncode, child.stdout, child.stderr) == (status, said.out, said.err)
        assert said.out or said.err


def test_os_errors_that_escape_become_one_line(capsys, monkeypatch):
    """The last line of defence in main(): an OSError, a RecursionError or a UnicodeError
    from anywhere is one line naming the path where it has one."""
    import crackfill.cli.station

    def raises(exc):
        def handler(args):
            raise exc
        return handler

    cases = [
        (OSError(errno.ENOSPC, "No space left on device", "seg/last.pt"),
         "crackfill: error: seg/last.pt: No space left on device"),
        (PermissionError(errno.EACCES, "Permission denied", "a.tmp", None, "b"),
         "crackfill: error: a.tmp -> b: Permission denied"),
        (RecursionError("maximum recursion depth exceeded"),
         "crackfill: error: the input is nested too deeply to read (brackets, blocks or "
         "operators inside each other)"),
        (UnicodeError("encoding with 'idna' codec failed"),
         "crackfill: error: text that cannot be read or encoded: encoding with 'idna' codec "
         "failed"),
    ]
    for exc, expected in cases:
        monkeypatch.setattr(crackfill.cli.station, "_station_list", raises(exc))  # bound by main()
        assert main(["station", "list"]) == 1
        assert one_error(capsys.readouterr().err) == expected


# --------------------------------------------------------------------------- fuzzing
@contextmanager
def no_hang(seconds: int):
    """Fail (instead of hanging the suite) when the body runs past ``seconds``."""
    def alarm(signum, frame):
        raise AssertionError(f"no answer within {seconds} s: a hang")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _fuzz_settings(examples: int):
    from hypothesis import HealthCheck, settings

    return settings(max_examples=examples, deadline=20_000, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])


def _mutated(st, text: str):
    """Strategy: ``text`` with lines dropped, duplicated, swapped or replaced by noise, and
    numbers replaced by others (negative, zero, huge, nan, inf)."""
    import re

    lines = text.splitlines()
    noise = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs",)),
                    max_size=40)
    numbers = st.one_of(st.sampled_from(["0", "-1", "1e308", "-1e-300", "nan", "inf", "-inf",
                                         "1e400", "99999999999999999999", "0.0"]),
                        st.floats(allow_nan=True, allow_infinity=True).map(repr),
                        st.integers(-10**6, 10**6).map(str))
    number = re.compile(r"-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?")

    @st.composite
    def build(draw):
        out = list(lines)
        for _ in range(draw(st.integers(1, 6))):
            if not out:
                break
            i = draw(st.integers(0, len(out) - 1))
            action = draw(st.sampled_from(["drop", "dup", "noise", "cut", "swap", "number",
                                           "number"]))
            if action == "number":
                spans = [m.span() for m in number.finditer(out[i])]
                if spans:
                    a, b = spans[draw(st.integers(0, len(spans) - 1))]
                    out[i] = out[i][:a] + draw(numbers) + out[i][b:]
            elif action == "drop":
                del out[i]
            elif action == "dup":
                out.insert(i, out[i])
            elif action == "noise":
                out[i] = draw(noise)
            elif action == "cut":
                out[i] = out[i][:draw(st.integers(0, len(out[i])))]
            else:
                j = draw(st.integers(0, len(out) - 1))
                out[i], out[j] = out[j], out[i]
        return "\n".join(out) + draw(st.sampled_from(["", "\n"]))

    return build()


@pytest.fixture(scope="module")
def fuzz_folder(tmp_path_factory):
    """A folder with the shipped specimens beside the fuzzed station file."""
    import shutil

    folder = tmp_path_factory.mktemp("fuzz")
    shutil.copytree(REPO / "stations" / "specimens", folder / "specimens")
    return folder


@pytest.mark.slow
def test_fuzz_station_files_never_raise(fuzz_folder, bench_toml, capsys):
    from hypothesis import given, strategies as st

    station = fuzz_folder / "fuzzed.toml"

    @_fuzz_settings(150)
    @given(st.one_of(_mutated(st, bench_toml), st.text(max_size=200)))
    def run(text):
        station.write_text(text, encoding="utf-8", errors="surrogatepass")
        with no_hang(30):
            status = main(["station", "check", str(station)])
        err = capsys.readouterr().err
        assert status in (0, 1)
        assert "Traceback" not in err
        if status == 1:  # one error, which may list a station file's problems below it
            one_error(err, alone=False)

    run()


_URSCRIPT_WORDS = ["def", "end", "if", "elif", "else", "while", "return", "thread", "run",
                   "join", "global", "local", "True", "False", "not", "and", "or", "halt",
                   "movel", "movej", "sleep", "set_standard_digital_out", "textmsg", "f", "x",
                   "p[", "[", "]", "(", ")", ",", ":", "=", "+", "-", "*", "/", "%", "==",
                   "<", ".", "$", "#", '"s"', "'", "0", "1", "-0.5", "1e400", "0.25", "\n",
                   "\n  ", " "]


@pytest.mark.slow
def test_fuzz_urscript_text_never_raises(tmp_path, capsys):
    from hypothesis import given, strategies as st

    program = PROGRAM.read_text()
    path = tmp_path / "fuzzed.script"
    tokens = st.lists(st.sampled_from(_URSCRIPT_WORDS), max_size=80).map("".join)
    wrapped = tokens.map(lambda body: "def fuzz():\n" + body + "\nend\n")
    # deep nesting, past the parser's limit and Python's recursion limit
    deep = st.builds(lambda opener, n, inner: ("def deep():\n  x = " + opener * n + inner
                                               + {"(": ")", "[": "]", "floor(": ")"}.get(
                                                   opener, "") * n + "\nend\n"),
                     st.sampled_from(["(", "[", "floor(", "-", "not ", "1 + "]),
                     st.integers(0, 1500), st.sampled_from(["1", "x", "", "(", "1)"]))

    @_fuzz_settings(300)
    @given(st.one_of(_mutated(st, program), tokens, wrapped, deep, st.text(max_size=200)))
    def run(text):
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        with no_hang(60):
            status = main(["check", str(path)])
        err = capsys.readouterr().err
        assert status in (0, 1, 2)
        assert "Traceback" not in err

    run()
