"""A plain, non-editable install finds its templates and stations from any directory."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _pip(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "pip", "--disable-pip-version-check", *args],
                          capture_output=True, text=True, cwd=cwd, timeout=600)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    result = _pip("wheel", "--no-deps", "--no-build-isolation", "-w", str(out), str(REPO))
    assert result.returncode == 0, result.stderr[-2000:]
    (path,) = out.glob("crackfill-*.whl")
    return path


def test_wheel_ships_templates_stations_and_specimens(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "crackfill/_data/stations/ur10e_bench.toml" in names
    shipped_specimens = {n for n in names if n.startswith("crackfill/_data/stations/specimens/")}
    expected = {f"crackfill/_data/stations/specimens/{p.name}"
                for p in (REPO / "stations" / "specimens").glob("*.toml")}
    assert expected and expected <= shipped_specimens
    templates = {f"crackfill/_data/urscript_templates/{p.relative_to(REPO / 'urscript_templates')}"
                 for p in (REPO / "urscript_templates").rglob("*") if p.is_file()}
    assert templates and templates <= names
    assert {"crackfill/detect/models/crack_seg.onnx", "crackfill/detect/models/crack_seg.json"} \
        <= names


def test_fresh_venv_install_runs_from_any_directory(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    python = venv / "bin" / "python"
    result = _pip("--python", str(python), "install", "--no-deps", "--no-index", str(wheel))
    assert result.returncode == 0, result.stderr[-2000:]
    # Dependencies come from the test environment's site-packages, added as a plain path so
    # that this environment's editable crackfill is not seen.
    fresh_site = Path(subprocess.check_output(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], text=True
    ).strip())
    (fresh_site / "deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    probe = subprocess.run(
        [str(python), "-c",
         "import crackfill, crackfill.resources as r; print(crackfill.__file__); "
         "print(r.templates_dir()); print(r.default_station())"],
        capture_output=True, text=True, cwd=elsewhere, env=env, timeout=120,
    )
    assert probe.returncode == 0, probe.stderr
    module, templates, station = probe.stdout.split()
    assert Path(module).is_relative_to(venv)
    assert Path(templates).is_relative_to(venv) and Path(templates).is_dir()
    assert Path(station).is_relative_to(venv) and Path(station).is_file()
    check = subprocess.run([str(venv / "bin" / "crackfill"), "station", "check"],
                           capture_output=True, text=True, cwd=elsewhere, env=env, timeout=120)
    assert check.returncode == 0, check.stderr
    assert "station ur10e_bench" in check.stdout
