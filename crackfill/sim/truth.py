"""The fill scored against the simulator's truth, over the whole of every true crack.

crackfill's own fill error (:mod:`crackfill.validate`, the paper's Eq. 11) is measured where
the path went, at crackfill's own waypoints: a tip the path never reached, an arm it missed,
paste beside the crack are invisible to it. This module scores what the deposition really
left on the specimen against the specimen's exact grooves:

* ``open_volume_fraction``: groove volume left open below the top face / groove volume
  (every groove cell of the heightfield, tips and junctions included);
* ``spill_mm3``: paste that lies outside every groove (on the top face beside the grooves,
  on the table) by the deposition's own volume balance;
* ``eps_mean_dense``, ``eps_p95_dense``: Eq. 11 every :data:`DENSE_STEP` (1 mm) along the true
  centreline of every crack, both tips included, on a line across the crack that reaches
  :data:`ACROSS_MARGIN` beyond the groove's edges: (area left open + area above the top
  face) / open area before the fill, all from the exact floor and the deposited thickness;
* ``length_found_fraction``: the fraction of the true centreline within
  :data:`FOUND_DISTANCE` (2 mm) of where the nozzle went with the extruder commanded on, or,
  across a groove wider than twice :data:`WALL_MARGIN` plus that, within its half width less
  :data:`WALL_MARGIN` (5 mm): passes side by side on a wide groove run beside its centreline.

Only the simulator knows this; the pipeline never sees it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from crackfill.sim.deposition import groove_floor
from crackfill.sim.specimen import Heightfield, Specimen

__all__ = ["FillTruth", "score_fill", "DENSE_STEP", "ACROSS_MARGIN", "FOUND_DISTANCE",
           "WALL_MARGIN", "OPEN", "OVER"]

#: Spacing (m) of the dense stations along each true centreline.
DENSE_STEP = 1e-3
#: How far (m) beyond each groove edge a dense station's line reaches: a bead laid a little
#: to the side of the crack still counts as overfill there, not as nothing.
ACROSS_MARGIN = 4e-3
#: Distance (m) from the extruding nozzle path within which a true centreline point counts
#: as found.
FOUND_DISTANCE = 2e-3
#: On a wide groove, a path this far (m) or more inside its walls counts as along it.
WALL_MARGIN = 5e-3
#: A dense station is "open" when more than this fraction of its section is left open, and
#: "overfilled" when more than ``OVER`` of it lies above the top face.
OPEN = 0.10
OVER = 0.25


@dataclass(frozen=True, eq=False)
class FillTruth:
    """The fill against the truth; see the module docstring.

    Attributes
    ----------
    crack, s : (M,) int, m
        The crack and the arc length of each dense station.
    points : (M, 3) m
        The stations on the true centreline, specimen frame.
    pre, below, above : (M,) m^2
        Open section before the fill, left open after it, above the top face after it.
    found : (M,) bool
        Whether the station is within :data:`FOUND_DISTANCE` of the extruding path.
    groove_volume, open_volume, spill_volume : float
        m^3.
    """

    crack: np.ndarray
    s: np.ndarray
    points: np.ndarray
    pre: np.ndarray
    below: np.ndarray
    above: np.ndarray
    found: np.ndarray
    groove_volume: float
    open_volume: float
    spill_volume: float

    @property
    def eps(self) -> np.ndarray:
        return (self.below + self.above) / self.pre

    @property
    def eps_signed(self) -> np.ndarray:
        return (self.above - self.below) / self.pre

    def status(self) -> np.ndarray:
        """Per station: 0 filled, 1 open (more than :data:`OPEN` of it), 2 overfilled."""
        out = np.zeros(len(self.s), dtype=int)
        out[self.above / self.pre > OVER] = 2
        out[self.below / self.pre > OPEN] = 1
        return out

    def summary(self) -> dict:
        """The report's ``fill.truth`` keys."""
        eps = self.eps
        return {
            "open_volume_fraction": self.open_volume / self.groove_volume,
            "spill_mm3": self.spill_volume * 1e9,
            "groove_volume_mm3": self.groove_volume * 1e9,
            "eps_mean_dense": float(np.mean(eps)),
            "eps_p95_dense": float(np.percentile(eps, 95)),
            "length_found_fraction": float(np.mean(self.found)),
            "n_dense": int(len(eps)),
        }


def score_fill(specimen: Specimen, surface: Heightfield, *, spill_volume: float,
               extruding_xy: np.ndarray) -> FillTruth:
    """Score the filled ``surface`` (a heightfield of ``specimen`` after deposition).

    ``spill_volume`` (m^3) is what the deposition put beside every groove; ``extruding_xy``
    (K, 2) are the nozzle positions (specimen frame, m) while the extruder was commanded on.
    """
    floor = groove_floor(specimen, surface)
    fill = np.zeros(surface.shape) if surface.fill is None else surface.fill.astype(float)
    area = surface.cell ** 2
    post = floor + fill
    groove = floor < 0
    groove_volume = float(-floor[groove].sum() * area)
    open_volume = float(np.clip(-post[groove], 0.0, None).sum() * area)
    # only the block's top face is scored across: the table beside it is spill
    xs, ys = surface.coords()
    half = specimen.size[:2] / 2
    on_block = (np.abs(ys)[:, None] <= half[1]) & (np.abs(xs)[None, :] <= half[0])
    post = np.where(on_block, post, 0.0)

    cracks, stations, points, pre, below, above, widths = [], [], [], [], [], [], []
    du = surface.cell / 2
    for i in range(specimen.n_cracks):
        length = specimen.length(i)
        n = max(int(np.ceil(length / DENSE_STEP)), 1)
        # a groove's floor exists for 0 < s < length (square ends): the end stations sit one
        # cell inside it, so that the nearest cell is a groove cell
        s = np.clip(np.linspace(0.0, length, n + 1), surface.cell, length - surface.cell)
        P, T = specimen.point_at(i, s)
        reach = specimen.width(i, s) / 2 + ACROSS_MARGIN
        u = np.arange(-reach.max(), reach.max() + du / 2, du)
        inside = np.abs(u)[None, :] <= reach[:, None]
        across = np.column_stack([-T[:, 1], T[:, 0]])
        X = P[:, 0, None] + u[None, :] * across[:, 0, None]
        Y = P[:, 1, None] + u[None, :] * across[:, 1, None]
        col = np.clip(np.rint((X - surface.x0) / surface.cell).astype(np.int64), 0,
                      surface.shape[1] - 1)
        row = np.clip(np.rint((Y - surface.y0) / surface.cell).astype(np.int64), 0,
                      surface.shape[0] - 1)
        z0 = np.where(inside, np.where(on_block[row, col], floor[row, col], 0.0), 0.0)
        z1 = np.where(inside, post[row, col], 0.0)
        cracks.append(np.full(len(s), i))
        widths.append(specimen.width(i, s))
        stations.append(s)
        points.append(P)
        pre.append(np.clip(-z0, 0.0, None).sum(axis=1) * du)
        below.append(np.clip(-z1, 0.0, None).sum(axis=1) * du)
        above.append(np.clip(z1, 0.0, None).sum(axis=1) * du)
    points = np.concatenate(points)
    path = np.asarray(extruding_xy, dtype=float).reshape(-1, 2)
    if len(path):
        reach = np.maximum(FOUND_DISTANCE, np.concatenate(widths) / 2 - WALL_MARGIN)
        found = cKDTree(path).query(points[:, :2])[0] <= reach
    else:
        found = np.zeros(len(points), bool)
    return FillTruth(np.concatenate(cracks), np.concatenate(stations), points,
                     np.concatenate(pre), np.concatenate(below), np.concatenate(above), found,
                     groove_volume, open_volume, float(spill_volume))
