"""A strict, declarative TOML schema on frozen dataclasses.

A config section is a frozen dataclass; each field declares its file key with :func:`key`.
The unit is read from the key's suffix (``standoff_min_mm`` is stored in m as
``standoff_min``), bounds are checked in the file's units, unknown keys are refused with the
nearest valid name, and every problem names the file, the key path, the value and what was
expected. All problems of a file are reported at once.

Used by :mod:`crackfill.station`; stages that add config sections reuse it.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from pathlib import Path

import numpy as np

from crackfill import geometry
from crackfill.errors import CrackfillError

__all__ = ["key", "parse_section", "POSE", "unit_scale", "ConfigProblem"]

REQUIRED = object()
POSE = "pose"

# File-key suffix -> factor to SI. Longest suffix wins, so "_mm_s2" is not read as "_s2".
_SCALES = {
    "_mm3_s": 1e-9,
    "_mm_s2": 1e-3,
    "_mm_s": 1e-3,
    "_deg_s": math.pi / 180.0,
    "_mm2": 1e-6,
    "_mm": 1e-3,
    "_um": 1e-6,
    "_deg": math.pi / 180.0,
}


def unit_scale(file_key: str) -> float:
    """Factor that converts a value of ``file_key`` (unit in its suffix) to SI."""
    for suffix in sorted(_SCALES, key=len, reverse=True):
        if file_key.endswith(suffix):
            return _SCALES[suffix]
    return 1.0


def key(
    file_key: str,
    *,
    doc: str,
    default=REQUIRED,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    length: int | None = None,
    choices: tuple[str, ...] | None = None,
    kind: str | None = None,
    parser=None,
):
    """Declare a dataclass field read from ``file_key``; bounds are in the file's units.

    ``parser(raw, scale)`` reads a value that no built-in type describes (a number or a
    table, say); it raises ``ValueError`` with what was expected, reported at the key path.
    A field typed ``tuple[SomeSection, ...]`` reads a TOML array of tables (``[[crack]]``).
    Defaults are given in SI units and are not checked against the bounds.
    """
    meta = dict(
        file_key=file_key, doc=doc, gt=gt, ge=ge, lt=lt, le=le, length=length, choices=choices,
        kind=kind, parser=parser, required=default is REQUIRED,
    )
    if default is REQUIRED:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (list, dict, np.ndarray)):
        raise TypeError("use a tuple, not a mutable default")
    return dataclasses.field(default=default, metadata=meta)


@dataclasses.dataclass(frozen=True)
class ConfigProblem:
    path: str
    message: str


class _Context:
    def __init__(self, source: Path):
        self.source = source
        self.problems: list[ConfigProblem] = []

    def add(self, path: str, message: str) -> None:
        self.problems.append(ConfigProblem(path, message))

    def raise_if_any(self) -> None:
        if not self.problems:
            return
        lines = [f"{p.path}: {p.message}" if p.path else p.message for p in self.problems]
        if len(lines) == 1:
            raise CrackfillError(f"{self.source}: {lines[0]}")
        raise CrackfillError(f"{self.source}: {len(lines)} problems:\n  " + "\n  ".join(lines))


def _describe(meta) -> str:
    bounds = []
    for name, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if meta.get(name) is not None:
            bounds.append(f"{sym} {meta[name]:g}")
    return " and ".join(bounds)


def _number_problem(value, meta, integer: bool) -> str | None:
    expected = " ".join(filter(None, ["expected", "an integer" if integer else "a number",
                                      _describe(meta)]))
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (
        integer and not isinstance(value, int)
    ):
        return expected
    if not math.isfinite(value):
        return "expected a finite number"
    checks = (
        ("gt", lambda b: value > b), ("ge", lambda b: value >= b),
        ("lt", lambda b: value < b), ("le", lambda b: value <= b),
    )
    for name, ok in checks:
        bound = meta.get(name)
        if bound is not None and not ok(bound):
            return expected
    return None


def _unwrap_optional(ftype):
    if isinstance(ftype, types.UnionType) or typing.get_origin(ftype) is typing.Union:
        args = [a for a in typing.get_args(ftype) if a is not type(None)]
        return args[0], True
    return ftype, False


def _parse_pose(raw, path: str, ctx: _Context):
    if not isinstance(raw, dict):
        ctx.add(path, f"= {raw!r}: expected a table {{ xyz_mm = [x, y, z], rpy_deg = [roll, pitch, yaw] }}")
        return None
    unknown = sorted(set(raw) - {"xyz_mm", "rpy_deg"})
    for name in unknown:
        near = difflib.get_close_matches(name, ["xyz_mm", "rpy_deg"], n=1)
        hint = f"; did you mean '{path}.{near[0]}'?" if near else "; valid keys: xyz_mm, rpy_deg"
        ctx.add(f"{path}.{name}", f"unknown key{hint}")
    parts = {}
    for name, default in (("xyz_mm", (0.0, 0.0, 0.0)), ("rpy_deg", (0.0, 0.0, 0.0))):
        value = raw.get(name, default)
        if (not isinstance(value, (list, tuple)) or len(value) != 3
                or any(_number_problem(v, {}, False) for v in value)):
            ctx.add(f"{path}.{name}", f"= {value!r}: expected a list of 3 numbers")
            return None
        parts[name] = np.array(value, dtype=float) * unit_scale(name)
    if unknown:
        return None
    return geometry.from_xyz_rpy(parts["xyz_mm"], parts["rpy_deg"])


def _parse_value(ftype, meta, raw, path: str, ctx: _Context, base_dir: Path):
    scale = unit_scale(meta["file_key"])
    if meta.get("parser") is not None:
        try:
            return meta["parser"](raw, scale)
        except ValueError as exc:
            ctx.add(path, f"= {raw!r}: {exc}")
            return None
    if meta.get("kind") == POSE:
        return _parse_pose(raw, path, ctx)
    if dataclasses.is_dataclass(ftype):
        if not isinstance(raw, dict):
            ctx.add(path, f"= {raw!r}: expected a table [{path}]")
            return None
        return _parse_section(ftype, raw, path, ctx, base_dir)
    if ftype is float or ftype is int:
        problem = _number_problem(raw, meta, integer=ftype is int)
        if problem:
            ctx.add(path, f"= {raw!r}: {problem} ({meta['doc']})")
            return None
        return raw * scale if ftype is float else raw
    if ftype is str:
        if not isinstance(raw, str):
            ctx.add(path, f"= {raw!r}: expected a string ({meta['doc']})")
            return None
        if meta.get("choices") and raw not in meta["choices"]:
            ctx.add(path, f"= {raw!r}: expected one of {', '.join(map(repr, meta['choices']))}")
            return None
        return raw
    if ftype is bool:
        if not isinstance(raw, bool):
            ctx.add(path, f"= {raw!r}: expected true or false ({meta['doc']})")
            return None
        return raw
    if ftype is Path:
        if not isinstance(raw, str):
            ctx.add(path, f"= {raw!r}: expected a file path (string)")
            return None
        resolved = (base_dir / raw).resolve()
        if not resolved.is_file():
            ctx.add(path, f"= {raw!r}: no such file {resolved} (paths are relative to the station file)")
            return None
        return resolved
    if ftype is dict:
        if not isinstance(raw, dict):
            ctx.add(path, f"= {raw!r}: expected a table")
            return None
        return raw
    args = typing.get_args(ftype)
    if typing.get_origin(ftype) is tuple and args and dataclasses.is_dataclass(args[0]):
        if not isinstance(raw, list) or not all(isinstance(item, dict) for item in raw):
            ctx.add(path, f"expected an array of tables [[{path}]] ({meta['doc']})")
            return None
        if not raw:
            ctx.add(path, f"expected at least one [[{path}]] table ({meta['doc']})")
            return None
        items = [_parse_section(args[0], item, f"{path}[{i}]", ctx, base_dir)
                 for i, item in enumerate(raw)]
        return None if any(item is None for item in items) else tuple(items)
    if typing.get_origin(ftype) is tuple:
        n = meta.get("length")
        if not isinstance(raw, (list, tuple)) or (n is not None and len(raw) != n):
            what = f"a list of {n} numbers" if n else "a list of numbers"
            ctx.add(path, f"= {raw!r}: expected {what} ({meta['doc']})")
            return None
        out = []
        for i, value in enumerate(raw):
            problem = _number_problem(value, meta, integer=False)
            if problem:
                ctx.add(f"{path}[{i}]", f"= {value!r}: {problem} ({meta['doc']})")
                return None
            out.append(float(value) * scale)
        return tuple(out)
    raise TypeError(f"schema: unsupported field type {ftype!r} at {path}")


def _parse_section(cls, raw: dict, prefix: str, ctx: _Context, base_dir: Path):
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if "file_key" in f.metadata]
    by_key = {f.metadata["file_key"]: f for f in fields}
    join = (lambda k: f"{prefix}.{k}") if prefix else (lambda k: k)
    for name in raw:
        if name not in by_key:
            near = difflib.get_close_matches(name, list(by_key), n=1, cutoff=0.6)
            where = f"[{prefix}]" if prefix else "the top level"
            hint = (f"; did you mean '{join(near[0])}'?" if near
                    else f"; valid keys in {where}: {', '.join(by_key)}")
            ctx.add(join(name), f"unknown key{hint}")
    problems_before = len(ctx.problems)
    values = {}
    for f in fields:
        meta = f.metadata
        fkey = meta["file_key"]
        ftype, optional = _unwrap_optional(hints[f.name])
        if fkey not in raw:
            if meta["required"]:
                if dataclasses.is_dataclass(ftype):
                    ctx.add(join(fkey), f"missing required section [{join(fkey)}] ({meta['doc']})")
                else:
                    ctx.add(join(fkey), f"missing required key ({meta['doc']})")
            continue
        value = _parse_value(ftype, meta, raw[fkey], join(fkey), ctx, base_dir)
        if value is None and not optional and f.default is dataclasses.MISSING:
            continue
        values[f.name] = value
    missing = [f.name for f in fields if f.name not in values and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        return None
    obj = cls(**values)
    validate = getattr(obj, "validate", None)
    # Checks across fields only make sense once every field of the section parsed.
    if validate is not None and len(ctx.problems) == problems_before:
        for fkey, message in validate():
            ctx.add(join(fkey), message)
    return obj


def parse_section(cls, raw: dict, *, source: Path | str, base_dir: Path | None = None,
                  prefix: str = ""):
    """Parse the table ``raw`` into ``cls`` or raise one CrackfillError listing every problem.

    ``prefix`` is the key path of ``raw`` in its file (``"sim"`` for a ``[sim]`` table), so
    messages name the full path. A dataclass may define
    ``validate(self) -> list[tuple[file_key, message]]`` for checks across fields; its keys
    are reported relative to the section.
    """
    ctx = _Context(source)
    obj = _parse_section(cls, raw, prefix, ctx, base_dir or Path(source).parent)
    ctx.raise_if_any()
    return obj
