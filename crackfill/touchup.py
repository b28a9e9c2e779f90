"""The touch-up: what the re-scan after a fill still finds open, laid again.

After a fill the laser re-scans every refined point (:func:`crackfill.validate.fill_errors`):
``post_below`` is the section still open below the surface line there, ``post_above`` the
bead above it. :func:`select` turns that into the strokes of a touch-up:

* A point is **open** where ``post_below`` is more than ``[plan] touch_up_tolerance`` of its
  pre-fill area and more than ``[plan] touch_up_floor_mm2``; every other measured point is
  within tolerance (level, or overfilled) and gets no paste.
* An open point is **skipped, and said so**, where a bead would make it worse:

  - ``small``: the part of the open section the point owns (times its ``share``, as the
    fill laid it) is less than half the smallest bead the model lays (at ``v_max``): laid
    there, more paste would stand above the surface than fills below it;
  - ``beside_overfill``: a neighbour along the stroke has a bead more than the tolerance
    above the surface: the stroke reaches half way to it and the nozzle's disc beyond, and
    would heap paste on it;
  - ``beside``: the open section the line found is centred beyond the crack's own half
    width (another groove the line crosses, the main crack seen from a branch near their
    node): it is that stretch's to lay;
  - ``not_measured``: the re-scan failed there (neither open nor within tolerance);
  - ``not_plannable``: in a stretch the planner refuses (out of reach, a hairline left out
    by ``[plan] hairline``), with the planner's reason as a warning.

* The open points left, in runs along each stroke, become touch-up strokes: a run covers
  its points and reaches half way to the neighbour on either side (the part of the crack
  each point's profile stands for), so a run of one point is a stroke too. Each point's area
  to lay is what it owns of the open section.

A touch-up stroke is kept only where its plan, alone, lays at most :data:`WORTH` times the
open volume it covers (``too_short``: its start and stop alone would overfill more than it
fills: a stroke of a point or two at the fastest speed). The plan is
:func:`crackfill.plan.plan` on the strokes kept, adaptive, one pass along each (no passes
side by side: the paste of the fill already spans the crack), its last stroke holding until
what oozes on the way home is ``[plan] air_ooze`` of the fill's volume (not of the touch-up's
own, a small one); the same compiler, checker, interpreter and upload run it
(:func:`plan_touch_up`).

What the model assumes there: the extrusion model maps speed to the area of a bead laid on
the calibration plate; a touch-up bead lands on the fill's paste, in a groove it partly
fills. The area per speed is the flow over the speed either way (the flow is the
extruder's); what differs is the bead's shape, which a section filled from below does not
see: the model's area is used as it is. What the paste does there is measured by the next
re-scan, which is why the touch-up repeats (``crackfill run --touch-up N``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from crackfill.errors import CrackfillError
from crackfill.plan import PlanWarning, plan, section_volume, true_runs
from crackfill.refine import RefinedStroke
from crackfill.validate import FillErrors

__all__ = ["Selection", "select", "plan_touch_up", "rescan_poses", "from_recorded", "REASONS",
           "WORTH"]

#: Why an open point gets no paste (the keys of :attr:`Selection.skipped`).
REASONS = {
    "small": "smaller than the nozzle lays (less than half the bead at the fastest calibrated "
             "speed: it would overfill more than it fills)",
    "beside_overfill": "next to an overfilled point (the bead would heap paste on it)",
    "beside": "open beside the point, not at it (another stretch's groove on its line)",
    "not_measured": "not measured (the re-scan failed there)",
    "too_short": "in a stretch too short to lay (its plan would lay more than twice what is "
                 "open there)",
    "not_plannable": "in a stretch the planner refused (a warning says why)",
}

#: A touch-up stroke whose plan lays more than this times its open volume is left out.
WORTH = 2.0


@dataclass(frozen=True, eq=False)
class Selection:
    """What a touch-up lays, from one re-scan.

    Attributes
    ----------
    strokes : list of RefinedStroke
        The touch-up strokes: ``area`` the open area each point is to get (its share of the
        open section), ``share`` None.
    spans : list of (int, int, int)
        ``(refined stroke, first point, last point + 1)`` each touch-up stroke covers.
    n_points, n_open : int
        Points re-scanned, and those found open (touched or skipped).
    skipped : dict
        ``{reason: [(refined stroke, point), ...]}`` of the open points left as they are
        (:data:`REASONS`).
    """

    strokes: list = field(default_factory=list)
    spans: list = field(default_factory=list)
    n_points: int = 0
    n_open: int = 0
    skipped: dict = field(default_factory=dict)

    @property
    def n_touched(self) -> int:
        return sum(hi - lo for _, lo, hi in self.spans)

    def describe(self) -> str:
        """One line: what is laid and what is skipped, and why."""
        if not self.n_open:
            return f"all {self.n_points} points within tolerance"
        text = (f"{self.n_open} of {self.n_points} points open; {self.n_touched} touched up in "
                f"{len(self.strokes)} stroke(s)")
        for reason, points in self.skipped.items():
            if points:
                text += f"; {len(points)} skipped: {REASONS[reason]}"
        return text


def select(refined: list[RefinedStroke], fill: FillErrors, model, station) -> Selection:
    """The touch-up strokes from the re-scan ``fill`` of the points of ``refined`` (in order,
    as :func:`crackfill.validate.fill_errors` made it): see the module doc."""
    cfg = station.plan
    smallest = float(model.area(model.v_max))
    strokes, spans, skipped, n_open = [], [], {key: [] for key in REASONS}, 0
    ends = np.cumsum([0] + [len(stroke.points) for stroke in refined])
    for k, stroke in enumerate(refined):
        n, part = len(stroke.points), slice(ends[k], ends[k + 1])
        pre, below, above = fill.pre_area[part], fill.post_below[part], fill.post_above[part]
        centre = np.zeros(n) if fill.centre is None else np.abs(fill.centre[part])
        width = np.asarray(stroke.width, dtype=float)
        half = np.where(np.isfinite(width), width,
                        np.nanmedian(width) if np.isfinite(width).any() else np.inf) / 2
        share = np.ones(n) if stroke.share is None else np.asarray(stroke.share, float)
        measured = np.isfinite(below) & np.isfinite(above)
        limit = np.maximum(cfg.touch_up_tolerance * pre, cfg.touch_up_floor)
        is_open = measured & (below > limit)
        over = measured & (above > cfg.touch_up_tolerance * pre)
        for i in np.flatnonzero(~measured):
            skipped["not_measured"].append((k, int(i)))
        lay = is_open.copy()
        for i in np.flatnonzero(is_open):
            if centre[i] > half[i]:
                skipped["beside"].append((k, int(i)))
                lay[i] = False
            elif below[i] * share[i] < smallest / 2:
                skipped["small"].append((k, int(i)))
                lay[i] = False
            elif over[max(i - 1, 0):i + 2].any():
                skipped["beside_overfill"].append((k, int(i)))
                lay[i] = False
        n_open += int(is_open.sum())
        for lo, hi in true_runs(lay):
            strokes.append(_stretch(stroke, lo, hi, below * share))
            spans.append((k, int(lo), int(hi)))
    return Selection(strokes, spans, len(fill.eps), n_open, skipped)


def _stretch(stroke: RefinedStroke, lo: int, hi: int, area: np.ndarray) -> RefinedStroke:
    """Points ``lo..hi-1`` of ``stroke`` with ``area``, reaching half way to the neighbour
    on either side (where there is one) with the end point's area."""
    n = len(stroke.points)
    index = np.arange(lo, hi, dtype=float)
    if lo > 0:
        index = np.concatenate([[lo - 0.5], index])
    if hi < n:
        index = np.concatenate([index, [hi - 0.5]])

    def at(values):
        values = np.asarray(values, dtype=float)
        j = np.floor(index).astype(int)
        j1 = np.minimum(j + 1, n - 1)
        f = (index - j)[:, None] if values.ndim == 2 else index - j
        return values[j] * (1 - f) + values[j1] * f

    normals = at(stroke.normals)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    nearest = np.clip(np.round(index).astype(int), lo, hi - 1)    # the half ends: their point
    return RefinedStroke(
        points=at(stroke.points), rgbd_points=np.full((len(index), 3), np.nan),
        normals=normals, area=np.asarray(area, dtype=float)[nearest],
        width=np.asarray(stroke.width, dtype=float)[nearest],
        depth=np.asarray(stroke.depth, dtype=float)[nearest],
        measured=np.ones(len(index), dtype=bool), reasons=("",) * len(index),
        component=stroke.component)


def _volume(stroke: RefinedStroke) -> float:
    return section_volume(stroke.points, stroke.own_area)


def plan_touch_up(selection: Selection, refined: list[RefinedStroke], model, station):
    """``(plan or None, selection)``: the touch-up plan of :func:`select`'s strokes worth
    laying (module doc), and the selection with the others moved to ``too_short``. None when
    no stroke is left."""
    fill_volume = sum(_volume(stroke) for stroke in refined)
    keep, spans, skipped = [], [], {k: list(v) for k, v in selection.skipped.items()}
    for stroke, span in zip(selection.strokes, selection.spans):
        points = [(span[0], i) for i in range(span[1], span[2])]
        try:
            with warnings.catch_warnings():        # a trial: the plan laid warns once, below
                warnings.simplefilter("ignore")
                alone = plan([stroke], model, station, side_by_side=False, ooze_of=fill_volume)
        except CrackfillError as exc:
            warnings.warn(f"touch-up of stroke {span[0]} points {span[1]}-{span[2] - 1}: {exc}; "
                          "left out", PlanWarning, stacklevel=2)
            skipped["not_plannable"] += points
            continue
        if alone.volume <= WORTH * _volume(stroke):
            keep.append(stroke)
            spans.append(span)
        else:
            skipped["too_short"] += points
    kept = Selection(keep, spans, selection.n_points, selection.n_open, skipped)
    if not keep:
        return None, kept
    return plan(keep, model, station, side_by_side=False, ooze_of=fill_volume), kept


def rescan_poses(refined: list[RefinedStroke], station) -> tuple[list, list]:
    """``(poses, joints)`` per stroke: where the re-scan after the fill takes a profile at each
    refined point (as ``crackfill run`` re-scans), for recording them on the real cell."""
    from crackfill.pipeline import route_from_refined
    from crackfill.refine import route_scan_poses, scan_poses

    pairs = route_scan_poses(route_from_refined(refined), station, scan=scan_poses)
    return [p for p, _ in pairs], [q for _, q in pairs]


def from_recorded(refined: list[RefinedStroke], folder, model, station):
    """``(plan or None, selection, fill errors)`` of a touch-up from profiles recorded after
    the fill in ``folder`` (the layout :func:`crackfill.recorded.read_scan_profiles` reads,
    at :func:`rescan_poses`): what ``crackfill touch-up`` and the RoboDK add-in run."""
    from crackfill.recorded import read_scan_profiles
    from crackfill.validate import fill_errors

    fill = fill_errors(refined, read_scan_profiles(folder, rescan_poses(refined, station)[0]))
    result, selection = plan_touch_up(select(refined, fill, model, station), refined, model,
                                      station)
    return result, selection, fill
