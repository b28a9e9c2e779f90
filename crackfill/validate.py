"""Measurements of how good a run was: localisation differences and the fill error.

Pure functions of results (and, for the simulator, of its truth); reports only print them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crackfill.profile import analyze

__all__ = ["rgbd_vs_laser", "FillErrors", "fill_errors"]


def rgbd_vs_laser(strokes) -> dict:
    """RGB-D-only minus laser-refined waypoints, like the paper's Table 3.

    ``strokes`` are :class:`crackfill.refine.RefinedStroke`; only measured points with an
    RGB-D origin count. Returns mean and std (m) of ``|dx|``, ``|dy|``, ``|dz|`` and the
    distance, and ``n``.
    """
    compared = [s.measured & np.isfinite(s.rgbd_points).all(axis=1) for s in strokes]
    rgbd = np.concatenate([s.rgbd_points[c] for s, c in zip(strokes, compared)])
    laser = np.concatenate([s.points[c] for s, c in zip(strokes, compared)])
    d = rgbd - laser
    out = {"n": int(len(d))}
    for name, values in (("x", np.abs(d[:, 0])), ("y", np.abs(d[:, 1])), ("z", np.abs(d[:, 2])),
                         ("distance", np.linalg.norm(d, axis=1))):
        out[name] = {"mean": float(values.mean()), "std": float(values.std())}
    return out


@dataclass(frozen=True, eq=False)
class FillErrors:
    """The fill error at every waypoint (paper Eq. 11), from the re-scan after filling.

    Attributes
    ----------
    points : (N, 3) m
        The waypoints (base frame) where the pre- and post-fill profiles were taken.
    pre_area : (N,) m^2
        Open cross-section before filling.
    post_below, post_above : (N,) m^2
        What the post-fill profile still has below the surface line (underfill) and above it
        (overfill); on a profile flat to the analysis (no feature above its threshold) the
        residual within the crack's width; NaN where the re-scan failed.
    eps : (N,) float
        ``(post_below + post_above) / pre_area``: Eq. 11 with ``A_post`` the area between the
        filled profile and the surface, on either side.
    eps_signed : (N,) float
        ``(post_above - post_below) / pre_area``: positive overfilled, negative underfilled.
    reasons : tuple of str
        Why a re-scan failed ("" where it measured, "flat profile" is a measurement of 0).
    centre : (N,) m
        Where along the line the feature measured lies (its centre; 0 on a flat profile,
        whose residual is taken over the crack's width; NaN where the re-scan failed).
    """

    points: np.ndarray
    pre_area: np.ndarray
    post_below: np.ndarray
    post_above: np.ndarray
    eps: np.ndarray
    eps_signed: np.ndarray
    reasons: tuple[str, ...]
    centre: np.ndarray | None = None

    @property
    def measured(self) -> np.ndarray:
        return np.isfinite(self.eps)

    def summary(self) -> dict:
        """``eps_mean``, ``eps_std``, ``eps_median``, ``eps_signed_mean``, ``n_points`` (the
        points the re-scan measured) and ``n_failed``."""
        ok = self.measured
        e, s = self.eps[ok], self.eps_signed[ok]
        if not ok.any():
            nan = float("nan")
            return {"eps_mean": nan, "eps_std": nan, "eps_median": nan, "eps_signed_mean": nan,
                    "n_points": 0, "n_failed": int(len(ok))}
        return {"eps_mean": float(e.mean()), "eps_std": float(e.std()),
                "eps_median": float(np.median(e)), "eps_signed_mean": float(s.mean()),
                "n_points": int(ok.sum()), "n_failed": int((~ok).sum())}


def fill_errors(strokes, post_profiles) -> FillErrors:
    """Fill error per point from post-fill profiles taken at the refined waypoints.

    ``strokes`` are :class:`crackfill.refine.RefinedStroke` (their ``area`` is ``A_pre``);
    ``post_profiles[k][i]`` is the re-scan of point ``i`` of stroke ``k`` with the line across
    the crack at the same place (the scan pose of that point). Points whose pre-fill area came
    from neighbours are measured too: the fill covers them as well.
    """
    points, pre, below, above, reasons, centre = [], [], [], [], [], []
    for stroke, profiles in zip(strokes, post_profiles, strict=True):
        if len(profiles) != len(stroke.points):
            raise ValueError(f"{len(profiles)} post-fill profiles for {len(stroke.points)} points")
        widths = np.where(np.isfinite(stroke.width), stroke.width,
                          np.nanmedian(stroke.width) if np.isfinite(stroke.width).any()
                          else FLAT_HALF_WIDTH * 2)
        for P, area, width, profile in zip(stroke.points, stroke.area, widths, profiles):
            x, z = profile.x, profile.z
            m = analyze(x, z, expect_x=0.0)
            elsewhere = m.ok and (m.left_x > width / 2 or m.right_x < -width / 2)
            if elsewhere or (not m.ok and not m.reason.startswith("flat profile")):
                # another groove or a shadow farther along the line can spoil the whole line
                # (the arms of an S, a branch), or be the only feature on it once the crack is
                # level (a branch's line reaching the main crack): look again at the crack and
                # its bead only
                near = np.abs(profile.x) <= width / 2 + RESCAN_MARGIN
                near_x = np.where(near, profile.x, np.nan)
                near_z = np.where(near, profile.z, np.nan)
                retry = analyze(near_x, near_z, expect_x=0.0,
                                min_valid=max(int(near.sum() // 3), 10))
                if retry.ok or retry.reason.startswith("flat profile"):
                    m, x, z = retry, near_x, near_z
            if m.ok:
                b, a, why, c = m.area_below, m.area_above, "", m.centre_x
            elif m.reason.startswith("flat profile"):
                # no feature above the analysis threshold (0.05 mm): what is left over the
                # crack's width is still counted, not rounded to 0
                b, a = _residual_areas(x, z, width / 2)
                why, c = "flat profile", 0.0
            else:
                b, a, why, c = np.nan, np.nan, m.reason, np.nan
            points.append(P)
            pre.append(area)
            below.append(b)
            above.append(a)
            reasons.append(why)
            centre.append(c)
    pre, below, above = (np.asarray(v, dtype=float) for v in (pre, below, above))
    return FillErrors(np.asarray(points, dtype=float).reshape(-1, 3), pre, below, above,
                      (below + above) / pre, (above - below) / pre, tuple(reasons),
                      np.asarray(centre, dtype=float))


#: Margin (m) beside the crack's edges that a second look at a failed re-scan keeps: room
#: for an overfill bead spread wider than the crack.
RESCAN_MARGIN = 0.008

#: Distance (m) from the fitted surface line within which a point beside the crack counts as
#: the surface when a flat post-fill profile's residual is measured.
SURFACE_TOLERANCE = 5e-4

#: Half width (m) over which a flat post-fill profile is integrated when the crack's width is
#: unknown.
FLAT_HALF_WIDTH = 0.006


def _residual_areas(x, z, half_width: float) -> tuple[float, float]:
    """Area below and above a straight surface line (m^2) within ``|x| <= half_width`` of a
    profile aimed at the crack; the line is fitted to the points beside that, up to 30 mm."""
    x = np.asarray(x, dtype=float)
    z = np.asarray(z, dtype=float)
    valid = np.isfinite(x) & np.isfinite(z)
    beside = valid & (np.abs(x) > half_width + 1e-3) & (np.abs(x) < 0.03)
    inside = valid & (np.abs(x) <= half_width)
    if beside.sum() < 10 or inside.sum() < 3:
        return 0.0, 0.0
    slope, intercept = np.polyfit(x[beside], z[beside], 1)
    # a block edge or another groove beside the crack is not the surface: fit again to the
    # points near the first line
    near = beside & (np.abs(z - (intercept + slope * x)) < SURFACE_TOLERANCE)
    if near.sum() >= 10:
        slope, intercept = np.polyfit(x[near], z[near], 1)
        near = beside & (np.abs(z - (intercept + slope * x)) < SURFACE_TOLERANCE)
        if near.sum() >= 10:
            slope, intercept = np.polyfit(x[near], z[near], 1)
    xi = x[inside]
    r = z[inside] - (intercept + slope * xi)
    dx = np.gradient(xi) if len(xi) > 1 else np.array([0.0])
    return float(np.sum(np.clip(r, 0, None) * dx)), float(np.sum(np.clip(-r, 0, None) * dx))
