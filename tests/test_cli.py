import subprocess
import sys

import pytest

from crackfill import __version__
from crackfill.cli import main


def run_cli(*args, cwd=None):
    """Run the real console entry point in a child process."""
    return subprocess.run(
        [sys.executable, "-m", "crackfill", *args], capture_output=True, text=True, cwd=cwd,
        timeout=120,
    )


def test_version_and_help(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"crackfill {__version__}"
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "usage: crackfill" in out and "station check" in out


def test_station_check_prints_a_summary(capsys):
    assert main(["station", "check", "stations/ur10e_bench.toml"]) == 0
    out = capsys.readouterr().out
    assert "station ur10e_bench" in out
    assert "UR10e (nominal DH), TCP speed <= 250 mm/s" in out
    assert "ok: " in out


def test_station_check_failure_is_one_message_and_exit_1(write_station, bench_toml, tmp_path):
    path = write_station(bench_toml.replace("fx = 1375.0", "fx = -1"))
    result = run_cli("station", "check", str(path), cwd=tmp_path)
    assert result.returncode == 1
    assert "Traceback" not in result.stderr
    assert result.stderr.strip() == (
        f"crackfill: error: {path}: camera.fx: = -1: expected a number > 0 "
        "(horizontal focal length in pixels)"
    )
    assert result.stdout == ""


def test_station_list_marks_the_default(capsys):
    assert main(["station", "list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    default = [line for line in lines if line.endswith("(default)")]
    assert len(default) == 1 and default[0].startswith("ur10e_bench ")
