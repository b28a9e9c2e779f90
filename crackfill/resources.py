"""Where the shipped templates and stations are, installed or in a checkout.

In a wheel they live inside the package (``crackfill/_data/urscript_templates`` and
``crackfill/_data/stations``, mapped by pyproject.toml); in a source checkout or an editable
install they are the top-level ``urscript_templates/`` and ``stations/`` folders.
"""

from __future__ import annotations

from pathlib import Path

from crackfill.errors import CrackfillError

__all__ = ["templates_dir", "stations_dir", "specimens_dir", "default_station", "list_stations",
           "find_shipped"]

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


def find_shipped(name_or_path: str | Path, folder: Path, what: str) -> Path:
    """A file given by path, or by the name of one shipped in ``folder`` (``"y_branch"``).

    Raises CrackfillError listing the shipped names when neither exists.
    """
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = folder / f"{path.stem}.toml"
    if path.suffix in ("", ".toml") and path.parent == Path(".") and shipped.is_file():
        return shipped
    names = ", ".join(p.stem for p in sorted(folder.glob("*.toml")))
    raise CrackfillError(
        f"{name_or_path}: no such {what} file; give a path to a .toml file or one of the "
        f"shipped {what}s: {names}"
    )
