"""The extruder's contract and its flow model.

- :class:`ExtrusionModel`: bead cross-section area as a function of TCP speed, valid on the
  calibrated speeds (fitted by :mod:`crackfill.calibrate`, read by the planner); model files
  are JSON in mm and s for people, SI inside. Its two kinds (:data:`MODEL_KINDS`) are
  ``A = Q / v`` and ``A = c v^-p``.
- The flow as the planner predicts it: the fraction of the steady flow after the on and off
  commands (dead time and first-order lag), the material delivered, the end blob.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from crackfill.errors import CrackfillError
from crackfill.fileio import read_json, write_atomic

__all__ = ["MODEL_KINDS", "CalibrationRow", "ExtrusionModel", "is_number", "R0_MAX", "delivered",
           "flow_fraction", "delivered_until", "end_blob", "end_ooze", "after_run",
           "after_run_hold"]


MODEL_KINDS = ("flow", "power")


@dataclass(frozen=True)
class CalibrationRow:
    """One speed of a calibration run (a row of the paper's Table 1), SI units."""

    speed: float          # m/s
    area_mean: float      # m^2
    area_std: float       # m^2
    n: int                # profiles measured
    width: float = math.nan   # m, the bead's mean width (edge to edge); NaN: not measured


@dataclass(frozen=True)
class ExtrusionModel:
    """Bead cross-section area as a function of TCP speed, valid on ``[v_min, v_max]``.

    Attributes
    ----------
    kind : str
        ``"flow"`` (``A = Q / v``) or ``"power"`` (``A = c * v ** -p``).
    params : dict
        ``{"Q": m^3/s}`` or ``{"c": ..., "p": ...}`` with A in m^2 and v in m/s.
    param_std : dict
        One-sigma uncertainty of each parameter (same keys), from the fit.
    v_min, v_max : float
        Calibrated speed range, m/s.
    residual_rms : float
        RMS of (measured mean area - model area) over the calibration rows, m^2.
    rows : tuple of CalibrationRow
        The calibration data the model was fitted to.
    source : str
        Where it came from (for messages and reports).

    Examples
    --------
    >>> m = ExtrusionModel("flow", {"Q": 919e-9}, {"Q": 0.0}, 0.006, 0.020)
    >>> round(float(m.area(0.010)) * 1e6, 1)
    91.9
    >>> round(float(m.speed(91.9e-6)) * 1e3, 3)
    10.0
    """

    kind: str
    params: dict
    param_std: dict
    v_min: float
    v_max: float
    residual_rms: float = 0.0
    rows: tuple[CalibrationRow, ...] = field(default=())
    source: str = ""

    def __post_init__(self):
        where = self.source or "extrusion model"
        if self.kind not in MODEL_KINDS:
            raise CrackfillError(f"{where}: kind {self.kind!r} is not one of {MODEL_KINDS}")
        needed = ("Q",) if self.kind == "flow" else ("c", "p")
        missing = [k for k in needed if k not in self.params]
        if missing:
            raise CrackfillError(f"{where}: a {self.kind!r} model needs the parameters "
                                 f"{needed}; missing {missing}")
        values = [float(self.params[k]) for k in needed]
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise CrackfillError(f"{where}: parameters {dict(zip(needed, values))} must be "
                                 "positive numbers")
        if not (math.isfinite(self.v_min) and math.isfinite(self.v_max)
                and 0 < self.v_min < self.v_max):
            raise CrackfillError(f"{where}: calibrated speed range {self.v_min * 1e3:g}-"
                                 f"{self.v_max * 1e3:g} mm/s must be two positive speeds, "
                                 "lowest first: calibrate at two speeds at least")

    # ---- the model ----------------------------------------------------------------------

    def area(self, v):
        """Bead area (m^2) laid at speed ``v`` (m/s); array in, array out."""
        v = np.asarray(v, dtype=float)
        if self.kind == "flow":
            return self.params["Q"] / v
        return self.params["c"] * v ** -self.params["p"]

    def speed(self, area):
        """Speed (m/s) that lays bead area ``area`` (m^2), not limited to the range; an area
        of 0 (nothing left to lay there) gives an infinite speed, which the planner clips to
        the calibrated range."""
        area = np.asarray(area, dtype=float)
        with np.errstate(divide="ignore"):
            if self.kind == "flow":
                return self.params["Q"] / area
            return (area / self.params["c"]) ** (-1.0 / self.params["p"])

    def bead_width(self, v):
        """Bead width (m) at speed ``v`` (m/s) as the calibration measured it: interpolated
        between the rows' speeds (linearly in log speed), the nearest row's outside them;
        NaN where the rows carry no width (a model file from before widths were kept)."""
        rows = sorted((r for r in self.rows if math.isfinite(r.width)), key=lambda r: r.speed)
        v = np.asarray(v, dtype=float)
        if not rows:
            return np.full(v.shape, math.nan)
        return np.interp(np.log(v), [math.log(r.speed) for r in rows], [r.width for r in rows])

    def flow(self, v):
        """Effective volumetric flow ``area(v) * v`` (m^3/s) at speed ``v``."""
        return self.area(v) * np.asarray(v, dtype=float)

    def in_range(self, v, *, tol: float = 1e-9):
        """Whether speeds lie inside the calibrated range (bool array)."""
        v = np.asarray(v, dtype=float)
        return (v >= self.v_min - tol) & (v <= self.v_max + tol)

    @property
    def area_range(self) -> tuple[float, float]:
        """Smallest and largest bead area (m^2) inside the calibrated range."""
        return float(self.area(self.v_max)), float(self.area(self.v_min))

    def describe(self) -> str:
        """One line for people, in mm and s."""
        rng = f"{self.v_min * 1e3:g}-{self.v_max * 1e3:g} mm/s"
        if self.kind == "flow":
            q, s = self.params["Q"] * 1e9, self.param_std.get("Q", 0.0) * 1e9
            return f"A = Q / v, Q = {q:.1f} +- {s:.1f} mm^3/s, calibrated {rng}"
        c_mm, p = self._c_mm(), self.params["p"]
        return (f"A = {c_mm:.1f} * v^-{p:.4f} (mm^2, mm/s), p +- "
                f"{self.param_std.get('p', 0.0):.4f}, calibrated {rng}")

    def _c_mm(self) -> float:
        # A_mm2 = c_mm * v_mm_s ** -p  <=>  A = c_mm * 1e-6 * (1e3 v) ** -p
        return self.params["c"] * 1e6 * 1e3 ** self.params["p"]

    # ---- files --------------------------------------------------------------------------

    def to_dict(self) -> dict:
        """JSON-ready, in mm and s."""
        if self.kind == "flow":
            params = {"flow_mm3_s": self.params["Q"] * 1e9}
            std = {"flow_mm3_s": self.param_std.get("Q", 0.0) * 1e9}
        else:
            c_mm = self._c_mm()
            params = {"c_mm2": c_mm, "p": self.params["p"]}
            rel = self.param_std.get("c", 0.0) / self.params["c"]
            std = {"c_mm2": rel * c_mm, "p": self.param_std.get("p", 0.0)}
        return {
            "kind": self.kind,
            "params": params,
            "param_std": std,
            "speed_range_mm_s": [self.v_min * 1e3, self.v_max * 1e3],
            "residual_rms_mm2": self.residual_rms * 1e6,
            "rows": [{"speed_mm_s": r.speed * 1e3, "area_mean_mm2": r.area_mean * 1e6,
                      "area_std_mm2": r.area_std * 1e6, "n": r.n}
                     | ({"width_mm": r.width * 1e3} if math.isfinite(r.width) else {})
                     for r in self.rows],
            "source": self.source,
        }

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "extrusion model") -> "ExtrusionModel":
        """Inverse of :meth:`to_dict`; every problem names ``source`` (the file), the field
        and its value in the file's units (mm, s)."""
        if not isinstance(data, dict):
            raise CrackfillError(f"{source}: expected a JSON object, got {type(data).__name__}")
        for key in ("kind", "params", "speed_range_mm_s"):
            if key not in data:
                hint = (": run 'crackfill calibrate' to make a model with its calibrated range"
                        if key == "speed_range_mm_s" else "")
                raise CrackfillError(f"{source}: missing field {key!r}{hint}")
        kind, p = data["kind"], data["params"]
        if kind not in MODEL_KINDS:
            raise CrackfillError(f"{source}: kind {kind!r} is not one of {MODEL_KINDS}")
        rng = data["speed_range_mm_s"]
        if not (isinstance(rng, list) and len(rng) == 2 and all(map(is_number, rng))):
            raise CrackfillError(f"{source}: speed_range_mm_s must be [lowest, highest] in mm/s, "
                                 f"got {rng!r}")
        if not (math.isfinite(rng[0]) and math.isfinite(rng[1]) and 0 < rng[0] < rng[1]):
            raise CrackfillError(f"{source}: speed_range_mm_s = {rng!r}: the calibrated range "
                                 "must be two positive speeds in mm/s, lowest first (calibrate "
                                 "at two speeds at least)")
        needed = ("flow_mm3_s",) if kind == "flow" else ("c_mm2", "p")
        units = {"flow_mm3_s": "mm^3/s", "c_mm2": "mm^2", "p": ""}
        if not isinstance(p, dict):
            raise CrackfillError(f"{source}: params must be an object with "
                                 f"{', '.join(needed)}, got {p!r}")
        std = data.get("param_std", {})
        if not isinstance(std, dict):
            raise CrackfillError(f"{source}: param_std must be an object like params, got {std!r}")
        for name in needed:
            if name not in p:
                raise CrackfillError(f"{source}: params lacks {name!r} for a {kind!r} model "
                                     f"(needs {', '.join(needed)})")
            value = p[name]
            if not (is_number(value) and math.isfinite(value) and value > 0):
                raise CrackfillError(f"{source}: params.{name} = {value!r}"
                                     f"{' ' + units[name] if units[name] and is_number(value) else ''}"
                                     ": must be a positive number")
            spread = std.get(name, 0.0)
            if not (is_number(spread) and math.isfinite(spread) and spread >= 0):
                raise CrackfillError(f"{source}: param_std.{name} = {spread!r}: must be a number "
                                     "0 or more")
        if kind == "flow":
            params = {"Q": float(p["flow_mm3_s"]) * 1e-9}
            pstd = {"Q": float(std.get("flow_mm3_s", 0.0)) * 1e-9}
        else:
            expo = float(p["p"])
            c = float(p["c_mm2"]) * 1e-6 * 1e3 ** -expo
            params = {"c": c, "p": expo}
            pstd = {"c": c * float(std.get("c_mm2", 0.0)) / float(p["c_mm2"]),
                    "p": float(std.get("p", 0.0))}
        residual = data.get("residual_rms_mm2", 0.0)
        if not (is_number(residual) and math.isfinite(residual) and residual >= 0):
            raise CrackfillError(f"{source}: residual_rms_mm2 = {residual!r}: must be a number "
                                 "0 or more (mm^2)")
        rows = data.get("rows", [])
        if not isinstance(rows, list):
            raise CrackfillError(f"{source}: rows must be a list of Table 1 rows, got {rows!r}")
        parsed = []
        row_keys = ("speed_mm_s", "area_mean_mm2", "area_std_mm2", "n")
        for i, r in enumerate(rows):
            where = f"{source}: rows[{i}]"
            if not isinstance(r, dict):
                raise CrackfillError(f"{where}: expected an object with {', '.join(row_keys)}, "
                                     f"got {r!r}")
            missing = [k for k in row_keys if k not in r]
            if missing:
                raise CrackfillError(f"{where}: missing {', '.join(missing)} (a row has "
                                     f"{', '.join(row_keys)})")
            for k in row_keys:
                if not (is_number(r[k]) and math.isfinite(r[k])):
                    raise CrackfillError(f"{where}: {k} = {r[k]!r}: must be a number")
            if r["n"] != int(r["n"]) or r["n"] < 1:
                raise CrackfillError(f"{where}: n = {r['n']!r}: the number of profiles must be a "
                                     "whole number 1 or more")
            width = r.get("width_mm", math.nan)          # optional: older files lack it
            if "width_mm" in r and not (is_number(width) and math.isfinite(width)
                                        and width > 0):
                raise CrackfillError(f"{where}: width_mm = {width!r}: the bead's width must be "
                                     "a positive number (mm), or leave it out")
            parsed.append(CalibrationRow(r["speed_mm_s"] * 1e-3, r["area_mean_mm2"] * 1e-6,
                                         r["area_std_mm2"] * 1e-6, int(r["n"]),
                                         float(width) * 1e-3))
        return cls(kind, params, pstd, float(rng[0]) * 1e-3, float(rng[1]) * 1e-3,
                   float(residual) * 1e-6, tuple(parsed), str(data.get("source", "")) or source)

    def save(self, path) -> Path:
        """Write the model as JSON (atomically)."""
        return write_atomic(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path) -> "ExtrusionModel":
        data = read_json(path, missing="no such extrusion model file: run 'crackfill "
                         "calibrate' first")
        return cls.from_dict(data, source=str(path))


def is_number(value) -> bool:
    """A JSON number: int or float, not a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


#: Largest flow fraction the priming dwell waits for (three lags).
R0_MAX = 1.0 - math.exp(-3.0)


def delivered(t: float, t_off: float, dead: float, lag: float) -> float:
    """Material delivered ``t`` s after the flow-on command, in seconds of steady flow.

    The integral from the on command to ``t`` of the flow fraction ``r`` (:func:`flow_fraction`),
    with the off command at ``t_off`` s (``inf``: still on). Its limit for ``t -> inf`` is
    ``t_off``: the lag withholds at the start what it gives back after the off.
    """
    u = max(t - dead, 0.0)
    x = min(u, t_off)
    if lag <= 0.0:
        return x
    rising = x + lag * math.expm1(-x / lag)               # x - lag (1 - e^(-x / lag))
    if u <= x:
        return rising
    r_off = -math.expm1(-t_off / lag)                     # the fraction reached at the off
    return rising - r_off * lag * math.expm1(-(u - x) / lag)


def flow_fraction(t: float, t_off: float, dead: float, lag: float) -> float:
    """Predicted flow ``t`` s after the on command, as a fraction of the steady flow:
    ``r = 1 - exp(-(t - dead) / lag)`` once the dead time has passed, then, from ``dead``
    after the off command at ``t_off``, ``r_off exp(-(t - t_off - dead) / lag)`` (``r_off``:
    the fraction reached by then)."""
    u = max(t - dead, 0.0)
    x = min(u, t_off)
    if lag <= 0.0:
        return 1.0 if 0.0 < u < t_off else 0.0
    return -math.expm1(-x / lag) * math.exp(-(u - x) / lag)


def delivered_until(volume: float, dead: float, lag: float) -> float:
    """The time after the on command (and no off) at which :func:`delivered` reaches
    ``volume`` (s of steady flow)."""
    if volume <= 0.0:
        return 0.0
    lo, hi = dead, dead + volume + lag + 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if delivered(mid, math.inf, dead, lag) < volume else (lo, mid)
    return hi


def end_blob(area: float, nozzle_diameter: float) -> float:
    """Material (m^3) an end point needs from the nozzle resting on it, for a bead of
    ``area`` (m^2): ``pi D A / 8``.

    The nozzle spreads what it lays over its disc of diameter ``D``: a bead that starts or
    ends at a point gives that point only half the area it gives the points it passes (the
    other half of the disc lies beyond the end). A volume ``V`` laid at rest there adds
    ``V 4 / (pi D)`` per unit length at the point (the disc's middle chord over its area), so
    ``V = pi D A / 8`` makes up the missing half.
    """
    return math.pi * nozzle_diameter * max(area, 0.0) / 8.0


def end_ooze(model, ex, v_last: float, t_end: float, t_off: float, t_retract: float) -> float:
    """Material (m^3) the model predicts onto the last point during the retract (the TCP
    arrives ``t_end`` s after the on command)."""
    d, lag = ex.dead_time, ex.lag
    return float(model.flow(v_last)) * (delivered(t_end + t_retract, t_off, d, lag)
                                        - delivered(t_end, t_off, d, lag))


def after_run(model, ex, v_last: float, t: float, t_off: float) -> float:
    """Material (m^3) the model predicts still to leave the nozzle ``t`` s after the on
    command, the off at ``t_off``, the flow that of speed ``v_last``."""
    return float(model.flow(v_last)) * (t_off - delivered(t, t_off, ex.dead_time, ex.lag))


def after_run_hold(model, ex, v_last: float, t_end: float, t_off: float, t_retract: float,
                   most: float) -> float:
    """Seconds (rounded up to 1 ms) to hold the nozzle at a stroke's last point, reached
    ``t_end`` s after the on command (the off at ``t_off``), before the retract of
    ``t_retract`` s, so that the model predicts at most ``most`` m^3 to leave the nozzle after
    the retract (over the air moves).

    From the dead time ``d`` after the off the flow falls as ``q r_off exp(-(t - t_off - d) /
    tau)``, so what is still to come at ``T >= t_off + d`` is ``q r_off tau exp(-(T - t_off -
    d) / tau)``: the retract must end at ``T = t_off + d + tau ln(q r_off tau / most)``. When
    that tail is ``most`` or less already, ``T`` lies in the dead time, where the flow still
    runs: found by bisection of :func:`after_run`. No hold when the retract ends late enough
    already.
    """
    start = t_end + t_retract
    if after_run(model, ex, v_last, start, t_off) <= most:
        return 0.0
    d, lag = ex.dead_time, ex.lag
    end = t_off + d
    tail = float(model.flow(v_last)) * -math.expm1(-t_off / lag) * lag if lag > 0.0 else 0.0
    if tail > most:
        end += lag * math.log(tail / most)
    else:
        lo, hi = start, end
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if after_run(model, ex, v_last, mid, t_off) > most else (lo, mid)
        end = hi
    return math.ceil(max(end - start, 0.0) * 1e3 - 1e-9) / 1e3
