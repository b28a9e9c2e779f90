"""Where the shipped templates and stations are, installed or in a checkout.

In a wheel they live inside the package (``crackfill/_data/urscript_templates`` and
``crackfill/_data/stations``, mapped by pyproject.toml); in a source checkout or an editable
install they are the top-level ``urscript_templates/`` and ``stations/`` folders.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["templates_dir", "stations_dir", "specimens_dir", "default_station", "list_stations"]

DEFAULT_STATION = "ur10e_bench.toml"

_PACKAGE = Path(__file__).resolve().parent


def _find(name: str) -> Path:
    for candidate in (_PACKAGE / "_data" / name, _PACKAGE.parent / name):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(
        f"crackfill's {name}/ folder is missing from the installation (looked in "
        f"{_PACKAGE / '_data' / name} and {_PACKAGE.parent / name}); reinstall crackfill"
    )


def templates_dir() -> Path:
    """Folder of the jinja2 URScript templates."""
    return _find("urscript_templates")


def stations_dir() -> Path:
    """Folder of the shipped station files."""
    return _find("stations")


def specimens_dir() -> Path:
    """Folder of the shipped specimen files."""
    return stations_dir() / "specimens"


def default_station() -> Path:
    """The default station file, used when a command names none."""
    return stations_dir() / DEFAULT_STATION


def list_stations() -> list[Path]:
    """Shipped station files, sorted by name."""
    return sorted(stations_dir().glob("*.toml"))
