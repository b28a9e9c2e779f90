"""Extrusion calibration (paper section 3.1, Table 1): bead area as a function of speed.

At a constant volumetric flow ``Q`` a bead laid at TCP speed ``v`` has the cross-section
``A = Q / v`` (continuity). Real extruders deviate from it (the paper fits ``A = 1143 v^-1.093``
in mm^2 and mm/s), so two models are fitted and the better one by residual is kept:

``"flow"``
    ``A = Q / v``, one parameter ``Q``.
``"power"``
    ``A = c * v ** -p``, two parameters.

A model is valid only over the speeds it was calibrated on: :meth:`ExtrusionModel.speed`
returns the unconstrained inverse and :meth:`ExtrusionModel.in_range` says whether a speed is
inside the calibrated range; the planner decides what to do outside it, never silently.

Model files are JSON in mm and s for people (``flow_mm3_s``, ``speed_range_mm_s``); inside,
everything is SI.

Fitting (:func:`fit_models`, :func:`fit`)
-----------------------------------------
Rows with the same speed are merged first (pooled mean and standard deviation of all their
profiles); the mean area must then fall strictly with speed, or the data are refused. Both
models are least-squares fits of ``log A`` against ``log v``, each row weighing the same: a
residual is a relative error, so the fast end of the range (small beads, where narrow cracks
are laid) counts as much as the slow end, and the two fits are judged on one scale. This is
the fit the paper's ``A = 1143 v^-1.093`` is: its Table 1 gives ``1142.4 v^-1.0926`` here
(a least-squares fit of the areas themselves, dominated by the large slow beads, gave
``1200.7 v^-1.1156`` and missed the fast end by several per cent).

* ``flow``: ``log A = log Q - log v``: ``Q`` is the geometric mean of ``A_i v_i``, its
  relative standard deviation ``s / sqrt(n)``; at least 2 speeds.
* ``power``: ``log A_mm2 = log c_mm2 - p log v_mm_s``, the straight line through the rows,
  with the usual standard deviations of its slope and intercept. At least 3 speeds.
  ``param_std["c"]`` is ``c`` times the relative uncertainty of ``c_mm2``, so the model file
  reports ``c_mm2 +- its std`` (``c`` and ``p`` are strongly correlated; the std of ``c`` in
  other units differs).

``s = sqrt(RSS / (n - k))`` (of the log residuals, a relative error) is the residual
standard error of a fit with ``k`` parameters to ``n`` speeds. The model with the smaller
``s`` is kept (the flow law on a tie): the power law's second parameter has to lower the
residual sum of squares by more than the share of one degree of freedom to win (the
adjusted-R^2 rule). The residuals reported (:attr:`CalibrationFit.residuals`) and
``ExtrusionModel.residual_rms`` (``sqrt(RSS / n)``) are areas: measured minus model.

The procedure that measures the rows is :mod:`crackfill.strips`; on the simulated station,
:func:`crackfill.sim.calibration.calibrate_on_sim`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from crackfill.errors import CrackfillError
from crackfill.extrusion import MODEL_KINDS, CalibrationRow, ExtrusionModel

__all__ = ["CalibrationFit", "merge_rows", "fit_models", "fit", "table1_text", "table1_csv",
           "residuals_text", "SAME_SPEED"]


#: Speeds closer than this (m/s) are one speed: their rows are merged.
SAME_SPEED = 1e-9


def _check_row(row, i: int, source: str) -> CalibrationRow:
    where = f"{source}: row {i + 1}"
    if not isinstance(row, CalibrationRow):
        raise CrackfillError(f"{where}: expected a CalibrationRow, got {type(row).__name__}")
    values = {"speed": row.speed, "area_mean": row.area_mean, "area_std": row.area_std}
    for name, value in values.items():
        try:
            ok = math.isfinite(float(value))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise CrackfillError(f"{where}: {name} = {value!r} is not a finite number")
    if row.speed <= 0:
        raise CrackfillError(f"{where}: speed {row.speed * 1e3:g} mm/s must be positive")
    if row.area_mean <= 0:
        raise CrackfillError(f"{where}: mean area {row.area_mean * 1e6:g} mm^2 at "
                             f"{row.speed * 1e3:g} mm/s must be positive: no bead was measured")
    if row.area_std < 0:
        raise CrackfillError(f"{where}: area std {row.area_std * 1e6:g} mm^2 is negative")
    if isinstance(row.n, bool) or not isinstance(row.n, (int, np.integer)) or row.n < 1:
        raise CrackfillError(f"{where}: n = {row.n!r}: the number of profiles must be an "
                             "integer >= 1")
    return row


def merge_rows(rows: Sequence[CalibrationRow], *,
               source: str = "calibration") -> tuple[CalibrationRow, ...]:
    """Rows sorted by speed, those of one speed (within :data:`SAME_SPEED`) merged.

    A merged row pools every profile: ``n = sum n_i``, the mean weighted by ``n_i`` and the
    sample standard deviation of all the profiles together (within-row spread plus the spread
    of the row means).

    Raises
    ------
    CrackfillError
        A row with a non-positive or non-finite speed or area, a negative std, or n < 1.
    """
    checked = sorted((_check_row(r, i, source) for i, r in enumerate(rows)),
                     key=lambda r: r.speed)
    groups: list[list[CalibrationRow]] = []
    for row in checked:
        if groups and row.speed - groups[-1][0].speed <= SAME_SPEED:
            groups[-1].append(row)
        else:
            groups.append([row])
    out = []
    for group in groups:
        if len(group) == 1:
            out.append(group[0])
            continue
        n = np.array([r.n for r in group], dtype=float)
        mean = np.array([r.area_mean for r in group])
        std = np.array([r.area_std for r in group])
        total = float(n.sum())
        pooled = float(np.dot(n, mean) / total)
        ss = float(np.dot(n - 1.0, std ** 2) + np.dot(n, (mean - pooled) ** 2))
        widths = np.array([r.width for r in group])
        known = np.isfinite(widths)
        width = float(np.dot(n[known], widths[known]) / n[known].sum()) if known.any() else math.nan
        out.append(CalibrationRow(float(np.dot(n, [r.speed for r in group]) / total), pooled,
                                  math.sqrt(ss / (total - 1.0)) if total > 1 else 0.0,
                                  int(total), width))
    return tuple(out)


def _check_falling(rows: tuple[CalibrationRow, ...], source: str) -> None:
    for a, b in zip(rows[:-1], rows[1:]):
        if not b.area_mean < a.area_mean:
            raise CrackfillError(
                f"{source}: the mean bead area does not fall with speed: "
                f"{a.area_mean * 1e6:.2f} mm^2 at {a.speed * 1e3:g} mm/s but "
                f"{b.area_mean * 1e6:.2f} mm^2 at {b.speed * 1e3:g} mm/s; at one flow a faster "
                "strip lays a smaller bead: check those two strips (was the flow steady? was "
                "the right strip scanned?) and print them again")


@dataclass(frozen=True, eq=False)
class CalibrationFit:
    """Both fits of a calibration and the choice between them.

    Attributes
    ----------
    chosen : ExtrusionModel
        The model kept (the smaller residual standard error; the flow law on a tie).
    alternative : ExtrusionModel or None
        The other model, for reports; None when it could not be fitted (``note`` says why).
    rows : tuple of CalibrationRow
        The rows fitted, merged and sorted by speed.
    residuals : dict
        ``kind -> (n,) array``: measured mean area minus model area at each row, m^2.
    stderr : dict
        ``kind -> sqrt(RSS / (n - k))`` of the log residuals, a relative error (the
        selection criterion).
    note : str
        Why the chosen model won, or why there is no alternative.
    """

    chosen: ExtrusionModel
    alternative: ExtrusionModel | None
    rows: tuple[CalibrationRow, ...]
    residuals: dict
    stderr: dict
    note: str

    @property
    def models(self) -> dict:
        """``kind -> ExtrusionModel`` of every fitted model."""
        out = {self.chosen.kind: self.chosen}
        if self.alternative is not None:
            out[self.alternative.kind] = self.alternative
        return out


def _fit_flow(v, A):
    """Flow law in log space: params, std (SI), area residuals (SI), s (relative)."""
    y = np.log(A * v)
    Q = math.exp(float(y.mean()))
    dof = len(v) - 1
    s = math.sqrt(float(np.sum((y - y.mean()) ** 2)) / dof)
    return {"Q": Q}, {"Q": Q * s / math.sqrt(len(v))}, A - Q / v, s


def _fit_power(v, A):
    """Power law in log space, in mm and mm/s: params (SI), std (see the module notes),
    area residuals (SI), s (relative)."""
    x, y = np.log(v * 1e3), np.log(A * 1e6)
    n = len(v)
    sxx = float(np.sum((x - x.mean()) ** 2))
    slope = float(np.sum((x - x.mean()) * (y - y.mean())) / sxx)
    intercept = float(y.mean() - slope * x.mean())
    r_log = y - (intercept + slope * x)
    s = math.sqrt(float(np.dot(r_log, r_log)) / (n - 2))
    p, c_mm = -slope, math.exp(intercept)
    if not (math.isfinite(c_mm) and p > 0):
        raise ValueError(f"c_mm2 = {c_mm:g}, p = {p:g}")
    p_std = s / math.sqrt(sxx)
    log_c_std = s * math.sqrt(1.0 / n + x.mean() ** 2 / sxx)
    c = c_mm * 1e-6 * 1e3 ** -p
    return {"c": c, "p": p}, {"c": c * log_c_std, "p": p_std}, A - c * v ** -p, s


def fit_models(rows: Sequence[CalibrationRow], *, source: str = "") -> CalibrationFit:
    """Fit ``A = Q / v`` and ``A = c v^-p`` to calibration rows and choose (module notes).

    Parameters
    ----------
    rows : sequence of CalibrationRow
        Mean bead area per speed (SI). Rows of one speed are merged.
    source : str
        Where the rows came from: stored in the models and named in errors.

    Returns
    -------
    CalibrationFit

    Raises
    ------
    CrackfillError
        Fewer than 2 speeds, a mean area that does not fall strictly with speed (naming the
        two speeds), or a bad row.

    Examples
    --------
    >>> rows = [CalibrationRow(v * 1e-3, 900e-9 / (v * 1e-3), 1e-6, 10) for v in (6, 10, 20)]
    >>> result = fit_models(rows)
    >>> result.chosen.kind, round(result.chosen.params["Q"] * 1e9, 3)
    ('flow', 900.0)
    """
    where = source or "calibration"
    merged = merge_rows(rows, source=where)
    if len(merged) < 2:
        speeds = ", ".join(f"{r.speed * 1e3:g}" for r in merged) or "none"
        raise CrackfillError(f"{where}: {len(merged)} distinct speed(s) ({speeds} mm/s): the "
                             "calibration needs at least 2 speeds (3 for the power law)")
    _check_falling(merged, where)
    v = np.array([r.speed for r in merged])
    A = np.array([r.area_mean for r in merged])
    n = len(merged)

    def model(kind, params, std, r):
        return ExtrusionModel(kind, params, std, float(v[0]), float(v[-1]),
                              math.sqrt(float(np.dot(r, r)) / n), merged, source)

    params, std, r_flow, s_flow = _fit_flow(v, A)
    flow = model("flow", params, std, r_flow)
    residuals, stderr = {"flow": r_flow}, {"flow": s_flow}
    power = None
    if n < 3:
        note = f"flow law: {n} speeds fit the power law exactly (it needs at least 3)"
    else:
        try:
            params, std, r_power, s_power = _fit_power(v, A)
        except (RuntimeError, ValueError, CrackfillError) as exc:
            note = f"flow law: the power law could not be fitted ({exc})"
        else:
            power = model("power", params, std, r_power)
            residuals["power"], stderr["power"] = r_power, s_power
            better = "power law" if s_power < s_flow else "flow law"
            note = (f"{better}: residual standard error {s_power:.2%} ({n - 2} dof) for the "
                    f"power law, {s_flow:.2%} ({n - 1} dof) for the flow law")
    if power is not None and stderr["power"] < stderr["flow"]:
        return CalibrationFit(power, flow, merged, residuals, stderr, note)
    return CalibrationFit(flow, power, merged, residuals, stderr, note)


def fit(rows: Sequence[CalibrationRow], *, source: str = "") -> ExtrusionModel:
    """The better of the two models for these rows (:func:`fit_models`)."""
    return fit_models(rows, source=source).chosen


def table1_text(rows: Sequence[CalibrationRow]) -> str:
    """The rows as the paper's Table 1, for people (mm, s), with A*v (the flow each implies)."""
    lines = [f"{'speed mm/s':>10}  {'area mm^2':>10}  {'std mm^2':>9}  {'n':>3}  "
             f"{'A*v mm^3/s':>10}"]
    for r in rows:
        lines.append(f"{r.speed * 1e3:10.3f}  {r.area_mean * 1e6:10.3f}  {r.area_std * 1e6:9.3f}  "
                     f"{r.n:3d}  {r.area_mean * r.speed * 1e9:10.1f}")
    return "\n".join(lines)


def table1_csv(rows: Sequence[CalibrationRow]) -> str:
    """Table 1 as CSV: ``speed_mm_s,area_mean_mm2,area_std_mm2,n,flow_mm3_s``."""
    lines = ["speed_mm_s,area_mean_mm2,area_std_mm2,n,flow_mm3_s"]
    for r in rows:
        lines.append(f"{r.speed * 1e3:.4f},{r.area_mean * 1e6:.4f},{r.area_std * 1e6:.4f},{r.n},"
                     f"{r.area_mean * r.speed * 1e9:.3f}")
    return "\n".join(lines) + "\n"


def residuals_text(result: CalibrationFit) -> str:
    """Each model's residual (measured - model, mm^2) at each speed, for people."""
    kinds = [k for k in MODEL_KINDS if k in result.residuals]
    lines = [f"{'speed mm/s':>10}" + "".join(f"  {k + ' mm^2':>11}" for k in kinds)]
    for i, r in enumerate(result.rows):
        lines.append(f"{r.speed * 1e3:10.3f}" + "".join(
            f"  {result.residuals[k][i] * 1e6:+11.3f}" for k in kinds))
    lines.append(f"{'RMS':>10}" + "".join(
        f"  {math.sqrt(float(np.mean(result.residuals[k] ** 2))) * 1e6:11.3f}" for k in kinds))
    return "\n".join(lines)
