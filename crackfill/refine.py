"""Laser refinement (paper section 3.3, Eq. 8-10 in any direction).

For every waypoint of a route, a scan pose puts the laser line across the crack: the laser
frame's z along the surface normal into the surface, its x across the local tangent, its
origin at the middle of the measuring range above the waypoint. The profile's feature centre
(on the fitted surface line) is carried back into the base frame,

    P_base = T_base_flange @ T_flange_laser @ (centre_x, 0, centre_z)

which corrects the RGB-D waypoint across the crack and in height (the paper corrects x for
horizontal and y for vertical cracks; this is the same for any direction). The open
cross-section area of the profile is the area the fill must supply at that point.

A profile that fails (no feature, occluded, out of range) is first analysed again on the
middle of the line only (a neighbouring groove or the block edge may spoil the whole line).
Flat profiles at the ends of a stroke mean the crack ends sooner than the RGB-D tip, and any
other failed profile at an end has a measured neighbour on one side only: those points are
dropped. A failed point inside a stroke is flagged; its area is taken from its
neighbours on the same stroke only when they agree, otherwise refinement stops with a
message naming the point. Near a junction (a point where branches meet, within
:data:`JUNCTION_RADIUS`) the line also crosses the other branch and the section changes from
one point to the next, so there the neighbours are not expected to agree: a failed point
takes the linear interpolation of its neighbours' areas and stays flagged.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crackfill import geometry, kinematics
from crackfill.errors import CrackfillError, CrackfillWarning
from crackfill.fileio import read_json, write_atomic
from crackfill.profile import ProfileMeasurement, analyze
from crackfill.route import Route, Stroke
from crackfill.sensors import LaserProfile
from crackfill.station import Station

__all__ = ["RefinedStroke", "RefineWarning", "scan_poses", "refine", "tangents", "AGREE",
           "save_waypoints", "load_waypoints", "WAYPOINTS_FORMAT", "junction_points",
           "JUNCTION_RADIUS", "smooth_normals", "scan_pose", "measure"]

#: Version of the waypoints file (``crackfill refine`` writes it, ``crackfill plan`` reads it).
WAYPOINTS_FORMAT = 1

#: Neighbouring areas "agree" when they differ by at most this fraction of their mean.
AGREE = 0.25


@dataclass(frozen=True, eq=False)
class RefinedStroke:
    """A stroke after laser refinement.

    Attributes
    ----------
    points : (N, 3) m
        Laser-corrected waypoints (surface point above the crack centre), base frame.
    rgbd_points : (N, 3) m
        The RGB-D-only waypoints they came from.
    normals : (N, 3)
        Unit surface normals, base frame (from the RGB-D stage, spikes removed by
        :func:`smooth_normals`).
    area : (N,) m^2
        Open cross-section area to fill at each point.
    width, depth : (N,) m
        Measured crack width and depth (NaN where the profile failed).
    measured : (N,) bool
        False where the profile failed and the area came from the neighbours.
    reasons : tuple of str
        Why each failed profile failed ("" where measured).
    component : int
    share : (N,) or None
        The fraction of each point's section that is its own to fill (None: all of it);
        less at a junction, a crossing or a sharp corner, where the line also crosses a part
        of the groove nearer another stretch of the path
        (:func:`crackfill.follow.lay_sections_once`). The plan lays ``area * share``; the
        fill error is measured against the whole ``area``, as the line measured it.
    """

    points: np.ndarray
    rgbd_points: np.ndarray
    normals: np.ndarray
    area: np.ndarray
    width: np.ndarray
    depth: np.ndarray
    measured: np.ndarray
    reasons: tuple[str, ...]
    component: int
    share: np.ndarray | None = None

    @property
    def own_area(self) -> np.ndarray:
        """The area (N,) each point is to fill: ``area * share``."""
        return self.area if self.share is None else self.area * self.share

    def to_dict(self) -> dict:
        return {
            "component": self.component,
            "points_m": self.points.tolist(),
            # a point found by the laser beyond the camera's waypoints has no RGB-D origin
            "rgbd_points_m": np.where(np.isfinite(self.rgbd_points), self.rgbd_points,
                                      None).tolist(),
            "normals": self.normals.tolist(), "area_m2": self.area.tolist(),
            "width_m": np.where(np.isfinite(self.width), self.width, None).tolist(),
            "depth_m": np.where(np.isfinite(self.depth), self.depth, None).tolist(),
            "measured": self.measured.tolist(), "reasons": list(self.reasons),
            **({} if self.share is None else {"share": self.share.tolist()}),
        }

    @classmethod
    def from_dict(cls, data: dict) -> "RefinedStroke":
        def arr(key):
            return np.array([np.nan if v is None else v for v in data[key]], dtype=float)

        rgbd = np.array([[np.nan if v is None else v for v in row] for row in data["rgbd_points_m"]],
                        dtype=float).reshape(-1, 3)
        return cls(np.asarray(data["points_m"], float), rgbd,
                   np.asarray(data["normals"], float), arr("area_m2"), arr("width_m"),
                   arr("depth_m"), np.asarray(data["measured"], bool), tuple(data["reasons"]),
                   int(data["component"]),
                   np.asarray(data["share"], float) if "share" in data else None)


def tangents(points: np.ndarray) -> np.ndarray:
    """Unit tangents (N, 3) of a polyline by central differences (one-sided at the ends)."""
    points = np.asarray(points, dtype=float)
    if len(points) < 2:
        return np.tile([1.0, 0.0, 0.0], (len(points), 1))
    t = np.gradient(points, axis=0)
    norm = np.linalg.norm(t, axis=1, keepdims=True)
    return t / np.where(norm > 0, norm, 1.0)


#: Half window (points) of the running median that cleans the RGB-D normals.
NORMAL_WINDOW = 2


def smooth_normals(normals: np.ndarray, half: int = NORMAL_WINDOW) -> np.ndarray:
    """Unit normals (N, 3) with outliers removed: the component-wise median of each point's
    window of ``2 half + 1`` neighbours, normalised.

    The RGB-D normals scatter by a few degrees and, next to a junction or a depth hole, one
    can tilt by 20-30 deg; the nozzle follows the normal, so such a spike would swing the
    wrist in the middle of a bead. A running median removes spikes and keeps a real bend
    that lasts longer than the window.
    """
    normals = np.asarray(normals, dtype=float)
    n = len(normals)
    if n < 3:
        return normals.copy()
    out = np.empty_like(normals)
    for i in range(n):
        window = normals[max(0, i - half):min(n, i + half + 1)]
        m = np.median(window, axis=0)
        norm = np.linalg.norm(m)
        out[i] = m / norm if norm > 1e-9 else normals[i]
    return out


def _laser_pose(P, n, t, standoff, flip: bool) -> np.ndarray:
    z = -n / np.linalg.norm(n)
    x = np.cross(n, t)
    if np.linalg.norm(x) < 1e-9:  # tangent along the normal: any horizontal direction
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    if flip:
        x = -x
    y = np.cross(z, x)
    return geometry.make_transform(np.column_stack([x, y, z]), P - z * standoff)


def scan_pose(P, n, t, station: Station, q_seed, label: str):
    """The flange pose that lays the laser line across tangent ``t`` over ``P`` (normal
    ``n``), or the same line turned by 180 deg where that one is out of reach; and its joints."""
    robot = station.robot
    T_laser_flange = geometry.invert(station.tool.T_flange_laser)
    return kinematics.solve_first(
        [_laser_pose(P, n, t, station.laser.standoff, flip) @ T_laser_flange
         for flip in (False, True)],
        seed=q_seed, dh=robot.dh, limits=robot.limits, label=label)


def scan_poses(stroke: Stroke, station: Station, *, stroke_index: int = 0,
               seed=None) -> tuple[np.ndarray, np.ndarray]:
    """Flange poses (N, 4, 4) that scan each waypoint across the crack, and the joint
    configurations (N, 6) that reach them (each seeded from the previous one).

    The laser looks along the surface normal from mid-range; if a pose is out of reach or
    beyond the joint limits, the line is turned by 180 deg (same line, opposite direction).

    Raises
    ------
    CrackfillError
        Naming the stroke and point when neither pose is reachable.
    """
    q_seed = np.asarray(station.robot.home if seed is None else seed, dtype=float)
    poses, joints = [], []
    for i, (P, n, t) in enumerate(zip(stroke.points, stroke.normals, tangents(stroke.points))):
        T_base_flange, q = scan_pose(P, n, t, station, q_seed,
                                      f"scan pose of stroke {stroke_index} point {i}")
        poses.append(T_base_flange)
        joints.append(q)
        q_seed = q
    return np.array(poses), np.array(joints)


def route_scan_poses(route: Route, station: Station, *,
                     scan=None) -> list[tuple[np.ndarray, np.ndarray]]:
    """The scan poses of every stroke of a route in order, each stroke's joints seeded from
    the last configuration of the stroke before (the robot scans them one after the other):
    ``[(poses (N, 4, 4), joints (N, 6)), ...]``. ``scan`` makes one stroke's poses (default
    :func:`scan_poses`; the paper's method has its own)."""
    scan = scan_poses if scan is None else scan
    out, seed = [], None
    for k, stroke in enumerate(route.strokes):
        poses, joints = scan(stroke, station, stroke_index=k, seed=seed)
        out.append((poses, joints))
        seed = joints[-1]
    return out


#: Half width (m) of the part of the line analysed again when the whole line fails: the
#: RGB-D error across the crack (~15 mm) plus the widest crack, so a neighbouring groove or the
#: block's edge farther out cannot spoil the measurement.
WINDOW = 0.03
#: Longest run without returns (m) bridged inside a feature when the default (4 mm) is not
#: enough: the wall shadows of wide grooves near junctions.
MAX_GAP = 0.006


#: Distance (m) from a junction within which a laser line across one branch can also cross
#: another: half the two widths over the tangent of the fork angle (for 12 and 9 mm grooves
#: meeting at 37 deg, 14 mm), with margin for narrower forks.
JUNCTION_RADIUS = 0.03


def junction_points(route: Route) -> np.ndarray:
    """Points (J, 3) where strokes meet: a waypoint that occurs more than once in the route.

    By the route's point rule a node's point appears once per stroke that starts at, passes
    through or ends at it, so a point seen twice is a junction of three or more branches (or
    the start and end of a closed stroke, where the interpolation rule is just as right).
    """
    points = np.concatenate([s.points for s in route.strokes]) if route.strokes else np.zeros((0, 3))
    keys, counts = np.unique(np.round(points / 1e-6).astype(np.int64), axis=0, return_counts=True)
    return keys[counts > 1] * 1e-6


def measure(profile: LaserProfile,
             station: Station) -> tuple[ProfileMeasurement, np.ndarray, bool]:
    """The measurement, its centre in the base frame, and whether it needed a second try."""
    # The line is aimed at the waypoint: the feature at x = 0 is the crack.
    m = analyze(profile.x, profile.z, expect_x=0.0)
    first = m.ok
    if not m.ok and m.reason.startswith("feature spans a gap"):
        # near junctions the groove is wider and its walls hide more of the floor
        m = analyze(profile.x, profile.z, expect_x=0.0, max_gap=MAX_GAP)
    if not m.ok:
        near = np.abs(profile.x) <= WINDOW
        retry = analyze(np.where(near, profile.x, np.nan), np.where(near, profile.z, np.nan),
                        expect_x=0.0, max_gap=MAX_GAP, min_valid=int(near.sum() // 5))
        if retry.ok:
            m = retry
    if not m.ok:
        return m, np.full(3, np.nan), False
    P_laser = np.array([m.centre_x, 0.0, m.centre_z])
    T_base_laser = profile.T_base_flange @ station.tool.T_flange_laser
    return m, geometry.apply(T_base_laser, P_laser), not first


def refine(route: Route, profiles: list[list[LaserProfile]], station: Station, *,
           strict: bool = True, junctions=None, drop_unconfirmed: bool = False,
           skip_failed: bool = False) -> list[RefinedStroke]:
    """Laser-corrected waypoints and areas for every stroke of a route.

    ``profiles[k][i]`` is the profile taken at the scan pose of point ``i`` of stroke ``k``.
    With ``strict=False`` (a pass that will be scanned again) a failed point whose neighbours
    disagree takes their mean instead of stopping. ``junctions`` (J, 3) are the points where
    branches meet (default: :func:`junction_points` of the route); a failed point within
    :data:`JUNCTION_RADIUS` of one takes the interpolation of its neighbours. With
    ``drop_unconfirmed``, a stroke along which no profile finds a crack (an RGB-D detection
    the laser does not confirm: a block edge, a stain) is left out with a
    :class:`RefineWarning` instead of stopping; the result then has fewer strokes. With
    ``skip_failed``, a stroke that would stop refinement (a failed point whose neighbours
    disagree) is left out with a :class:`RefineWarning` naming it, and the others go on.

    Raises
    ------
    CrackfillError
        When a stroke has no usable profile (every stroke, with ``drop_unconfirmed``), or a
        failed point's neighbours disagree on the area (the message names the stroke, the
        point and the reason of the failure).
    """
    if len(profiles) != len(route.strokes):
        raise CrackfillError(f"{len(profiles)} profile lists for {len(route.strokes)} strokes")
    junctions = (junction_points(route) if junctions is None
                 else np.asarray(junctions, dtype=float).reshape(-1, 3))
    refined = []
    for k, (stroke, scans) in enumerate(zip(route.strokes, profiles)):
        try:
            result = _refine_stroke(k, stroke, scans, station, strict=strict,
                                    junctions=junctions, drop_unconfirmed=drop_unconfirmed)
        except CrackfillError as exc:
            if not skip_failed:
                raise
            warnings.warn(f"{exc}; stroke {k} (crack {stroke.component}, "
                          f"{stroke.length * 1e3:.0f} mm, {np.median(stroke.widths) * 1e3:.1f} mm "
                          "wide to the camera) is left out and the others are filled: scan it "
                          "again, or fill it by hand", RefineWarning, stacklevel=2)
            continue
        if result is not None:
            refined.append(result)
    if not refined:
        raise CrackfillError(f"the laser confirmed none of the {len(route.strokes)} stroke(s): "
                             "no crack to fill (see the warnings); check the scan poses and "
                             "the laser, or the detection")
    return refined


def _refine_stroke(k: int, stroke: Stroke, scans, station: Station, *, strict: bool,
                   junctions: np.ndarray, drop_unconfirmed: bool) -> "RefinedStroke | None":
    """One stroke of :func:`refine` (``k`` names it in messages); None when it is left out
    unconfirmed."""
    if len(scans) != len(stroke.points):
        raise CrackfillError(f"stroke {k}: {len(scans)} profiles for {len(stroke.points)} "
                             "waypoints: scan every waypoint once")
    results = [measure(p, station) for p in scans]
    ok = np.array([r[0].ok for r in results])
    # The RGB-D tips can lie past the true crack ends: flat profiles there are not a crack.
    # Any other failure at an end has a measured neighbour on one side only: where the
    # crack curves, carrying that neighbour's correction over puts the point off the
    # crack (tens of mm on an S), so those points are dropped too.
    unconfirmed = None
    if not any(r[0].ok or not r[0].reason.startswith("flat profile") for r in results):
        unconfirmed = (f"stroke {k}: every profile is flat: the laser found no crack "
                       "along this stroke")
    elif not ok.any():
        unconfirmed = (f"stroke {k}: no profile found the crack (first reason: "
                       f"{results[0][0].reason})")
    if unconfirmed and drop_unconfirmed:
        warnings.warn(f"{unconfirmed}; left out ({stroke.length * 1e3:.0f} mm from "
                      f"{_mm(stroke.points[0])} to {_mm(stroke.points[-1])} mm, base "
                      f"frame): the RGB-D detection there is not a crack the laser sees",
                      RefineWarning, stacklevel=3)
        return None
    if unconfirmed:
        raise CrackfillError(f"{unconfirmed}; check the scan poses and the laser")
    keep = np.ones(len(ok), bool)
    for order in (range(len(ok)), range(len(ok) - 1, -1, -1)):
        for i in order:
            if ok[i]:
                break
            keep[i] = False
    results = [r for r, kept in zip(results, keep) if kept]
    ok = ok[keep]
    stroke = Stroke(stroke.points[keep], stroke.normals[keep], stroke.widths[keep],
                    stroke.component, stroke.branches)
    points = np.array([r[1] for r in results])
    area = np.array([r[0].area_below for r in results])
    width = np.array([r[0].width for r in results])
    depth = np.array([r[0].depth for r in results])
    reasons = ["" if r[0].ok else r[0].reason for r in results]
    idx = np.arange(len(ok))
    # A second try (a long shadow bridged, or only the middle of the line) is trusted only
    # if its area agrees with the first-try measurements around it.
    second = np.array([r[2] for r in results])
    for i in idx[ok & second]:
        near = idx[ok & ~second & (np.abs(idx - i) <= 3)]
        if len(near):
            expected = float(np.median(area[near]))
            if abs(area[i] - expected) > AGREE * expected:
                ok[i] = False
                reasons[i] = (f"a second try measured {area[i] * 1e6:.1f} mm^2 where its "
                              f"neighbours measured {expected * 1e6:.1f} mm^2")
    line = np.array([(p.T_base_flange @ station.tool.T_flange_laser)[:3, 0] for p in scans])
    line = line[keep]
    # a rejected second try can leave a failed end again: drop it as above
    first, last = np.flatnonzero(ok)[[0, -1]]
    if first > 0 or last < len(ok) - 1:
        cut = slice(first, last + 1)
        points, area, width, depth, line = (a[cut] for a in (points, area, width, depth,
                                                              line))
        ok, reasons = ok[cut], reasons[cut]
        stroke = Stroke(stroke.points[cut], stroke.normals[cut], stroke.widths[cut],
                        stroke.component, stroke.branches)
        idx = np.arange(len(ok))
    # The line was laid across the RGB-D tangent; where the RGB-D point is off a curved
    # crack, the true crack runs at an angle to that. A straight groove crossed at theta
    # from the perpendicular shows width / cos(theta) and area / cos(theta): take the
    # true direction from the refined points and undo the stretch.
    if ok.sum() >= 2:
        t_true = tangents(points[ok])
        across = np.cross(stroke.normals[ok], t_true)
        across /= np.linalg.norm(across, axis=1, keepdims=True)
        cos = np.clip(np.abs(np.sum(line[ok] * across, axis=1)), 0.5, 1.0)
        area[ok] *= cos
        width[ok] *= cos
    # failed points: the RGB-D point moved by the neighbours' mean correction
    correction = points[ok] - stroke.points[ok]
    for axis in range(3):
        fill = np.interp(idx[~ok], idx[ok], correction[:, axis])
        points[~ok, axis] = stroke.points[~ok, axis] + fill
    near_junction = np.zeros(len(ok), bool)
    if len(junctions):
        gaps = np.linalg.norm(stroke.points[:, None] - junctions[None], axis=2)
        near_junction = gaps.min(axis=1) <= JUNCTION_RADIUS
    for i in idx[~ok]:
        before = idx[ok & (idx < i)]
        after = idx[ok & (idx > i)]
        neighbours = [area[j[-1]] for j in (before,) if len(j)] + \
                     [area[j[0]] for j in (after,) if len(j)]
        mean = float(np.mean(neighbours))
        disagree = len(neighbours) == 2 and abs(neighbours[0] - neighbours[1]) > AGREE * mean
        if disagree and near_junction[i]:
            # the section changes across a fork: interpolate instead of stopping
            area[i] = float(np.interp(i, [before[-1], after[0]], neighbours))
            reasons[i] = f"{reasons[i]} (near a junction: area interpolated)"
            continue
        if strict and disagree:
            raise CrackfillError(
                f"stroke {k} point {i}: the laser profile failed ({reasons[i]}) and its "
                f"neighbours disagree on the area ({neighbours[0] * 1e6:.1f} and "
                f"{neighbours[1] * 1e6:.1f} mm^2): rescan this point")
        area[i] = mean
    lo, hi = _hook_free(points)
    part = slice(lo, hi)
    return RefinedStroke(points[part], stroke.points[part].copy(),
                         smooth_normals(stroke.normals[part]), area[part],
                         width[part], depth[part], ok[part], tuple(reasons[part]),
                         stroke.component)



def _hook_free(points: np.ndarray) -> tuple[int, int]:
    """The slice ``[lo, hi)`` of a refined stroke without end hooks: an end point from which
    the path turns back by more than 90 deg at the next point. Near a groove's square end the
    RGB-D skeleton can curl into a corner, and the laser line there measures the groove a few
    mm back along it (S-curve: 2.9 mm off the centreline, then the tip, then back)."""
    lo, hi = 0, len(points)
    while hi - lo >= 3 and np.dot(points[lo + 1] - points[lo], points[lo + 2] - points[lo + 1]) < 0:
        lo += 1
    while hi - lo >= 3 and np.dot(points[hi - 1] - points[hi - 2],
                                  points[hi - 2] - points[hi - 3]) < 0:
        hi -= 1
    return lo, hi


class RefineWarning(CrackfillWarning):
    """A stroke the laser does not confirm, left out (``refine(drop_unconfirmed=True)``)."""


def _mm(P) -> str:
    return "(" + ", ".join(f"{v * 1e3:.0f}" for v in P) + ")"


def save_waypoints(path, strokes: list[RefinedStroke], *, station: str) -> Path:
    """Write refined strokes as a waypoints file (JSON, SI units, base frame)."""
    data = {"format": WAYPOINTS_FORMAT, "station": station,
            "strokes": [s.to_dict() for s in strokes]}
    return write_atomic(path, json.dumps(data, indent=1) + "\n")


def load_waypoints(path) -> tuple[list[RefinedStroke], str]:
    """Read a waypoints file: the refined strokes and the name of their station.

    Raises
    ------
    CrackfillError
        Naming the file (and the stroke and field) when it is missing or malformed.
    """
    path = Path(path)
    data = read_json(path, missing="no such waypoints file: make one with 'crackfill refine' "
                     "or 'crackfill run'")
    if not isinstance(data, dict) or data.get("format") != WAYPOINTS_FORMAT:
        raise CrackfillError(f"{path}: not a crackfill waypoints file (format "
                             f"{WAYPOINTS_FORMAT} expected)")
    strokes = []
    for k, item in enumerate(data.get("strokes", [])):
        try:
            stroke = RefinedStroke.from_dict(item)
        except KeyError as exc:
            raise CrackfillError(f"{path}: strokes[{k}]: missing field {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise CrackfillError(f"{path}: strokes[{k}]: {exc}") from None
        n = len(stroke.points)
        shapes = {"points_m": stroke.points.shape == (n, 3),
                  "rgbd_points_m": stroke.rgbd_points.shape == (n, 3),
                  "normals": stroke.normals.shape == (n, 3), "area_m2": stroke.area.shape == (n,),
                  "measured": stroke.measured.shape == (n,),
                  "share": stroke.share is None or stroke.share.shape == (n,)}
        bad = [name for name, good in shapes.items() if not good]
        if n == 0 or bad:
            raise CrackfillError(f"{path}: strokes[{k}]: {', '.join(bad) or 'points_m'} must have "
                                 f"one entry per point ({n} points)")
        strokes.append(stroke)
    if not strokes:
        raise CrackfillError(f"{path}: the file has no strokes")
    return strokes, str(data.get("station", ""))
