"""Shared fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True, scope="session")
def _own_cache_folder(tmp_path_factory):
    """The tests keep what crackfill caches (crackfill.sim.cache) in a folder of their own,
    never in the user's cache; worker processes inherit it."""
    import os

    before = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(tmp_path_factory.mktemp("cache"))
    yield
    if before is None:
        del os.environ["XDG_CACHE_HOME"]
    else:
        os.environ["XDG_CACHE_HOME"] = before


@pytest.fixture
def bench_toml() -> str:
    """Text of the default station file."""
    return (REPO / "stations" / "ur10e_bench.toml").read_text()


@pytest.fixture
def with_sim(bench_toml: str):
    """The default station's text with its [sim] table (the last in the file) replaced."""

    def replace(sim_table: str) -> str:
        head = bench_toml.split("\n[sim]\n")[0]
        return head.rstrip("\n") + "\n\n[sim]\n" + sim_table

    return replace


@pytest.fixture
def write_station(tmp_path: Path, bench_toml: str):
    """Write an edited copy of the default station next to a copy of its specimens."""
    import shutil

    shutil.copytree(REPO / "stations" / "specimens", tmp_path / "specimens")

    def write(text: str | None = None, name: str = "edited.toml") -> Path:
        path = tmp_path / name
        path.write_text(bench_toml if text is None else text)
        return path

    return write


def pytest_addoption(parser):
    parser.addoption(
        "--update-golden", action="store_true", default=False,
        help="rewrite tests/golden/*.script from the current compiler instead of comparing "
        "(review the diff before committing)",
    )


@pytest.fixture
def update_golden(request) -> bool:
    """True when pytest runs with --update-golden."""
    return bool(request.config.getoption("--update-golden"))


#: A specimen with one short straight V crack (70 mm), for quick end-to-end runs.
SHORT_CRACK = '''name = "short"
[block]
size_mm = [160, 120, 40]
[[crack]]
id = "short"
centerline_mm = [[-35, 0], [35, 0]]
shape = "V"
width_mm = 10
depth_mm = 8
'''


#: Lines of the default station that make its camera half-resolution (quicker detection).
HALF_CAMERA = (("width = 1920", "width = 960"), ("height = 1080", "height = 540"),
               ("fx = 1375.0", "fx = 687.5"), ("fy = 1375.0", "fy = 687.5"),
               ("cx = 960.0", "cx = 480.0"), ("cy = 540.0", "cy = 270.0"))


def small_station(folder: Path, specimen: str, *, name: str = "small",
                  replace: tuple = HALF_CAMERA) -> Path:
    """Write a copy of the default station over ``specimen`` (a specimen file's text) into
    ``folder``, with ``replace``'s (old, new) lines changed; return the station's path."""
    text = (REPO / "stations" / "ur10e_bench.toml").read_text()
    text = text.replace('file = "specimens/straight_horizontal.toml"', f'file = "{name}_specimen.toml"')
    for old, new in replace:
        assert old in text, old
        text = text.replace(old, new)
    (folder / f"{name}_specimen.toml").write_text(specimen)
    station = folder / f"{name}.toml"
    station.write_text(text.replace('name = "ur10e_bench"', f'name = "{name}"'))
    return station
