"""The stages chained for one job; the command line and the RoboDK add-in call these.

Each function here is glue: it passes one stage's output to the next and turns "nothing
found" into a clear error. The stages themselves live in their own modules.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crackfill import centerline, detect, geometry, localize
from crackfill.recess import Recess, fill_recesses
from crackfill.crackgraph import CrackGraph
from crackfill.errors import CrackfillError
from crackfill.fileio import read_json
from crackfill.follow import drop_reversals, follow_corners, lay_sections_once, straighten
from crackfill.refine import (WAYPOINTS_FORMAT, junction_points, load_waypoints, refine,
                              route_scan_poses)
from crackfill.route import Route, Stroke
from crackfill.route import route as make_route
from crackfill.sensors import RGBDFrame
from crackfill.station import Station
from crackfill.walk import extend_to_tips, join_at_junctions

__all__ = ["Detection", "find_cracks", "capture_pose", "scan_and_refine", "load_route",
           "route_from_refined"]


@dataclass(frozen=True, eq=False)
class Detection:
    """What the camera stage found in one frame."""

    frame: RGBDFrame
    prob: np.ndarray            # (H, W) float32 crack probability
    mask: np.ndarray            # (H, W) bool
    threshold: float
    backend: str
    graph_image: CrackGraph     # pixels
    graph: CrackGraph           # base frame, sampled at the station's spacing
    recesses: tuple[Recess, ...] = ()   # floors the depth image added to ``mask``


def capture_pose(station: Station, *, standoff: float = 0.45) -> np.ndarray:
    """Flange pose that puts the camera straight above the station's specimen, looking down."""
    target = station.specimen.T_base_specimen[:3, 3]
    T_base_camera = geometry.looking_down(target, standoff=standoff)
    return geometry.flange_pose_for_sensor(station.tool.T_flange_camera, T_base_camera)


def find_cracks(frame: RGBDFrame, station: Station, *, backend: str | None = None,
                model: str | None = None, min_length: float = 0.02) -> Detection:
    """Segment, skeletonise and localise the cracks of one RGB-D frame.

    The floor of a wide groove, which the segmenter leaves out between its walls, is added
    from the depth image (:func:`crackfill.recess.fill_recesses`, ``Detection.recesses``).

    ``backend`` names the segmenter (None: :data:`crackfill.detect.DEFAULT_BACKEND`, the
    shipped model); ``min_length`` (m) drops components shorter than that on the surface.

    Raises
    ------
    CrackfillError
        No crack found (with the highest probability seen), image and depth sizes that
        differ, a depth image without measurements.
    """

    h, w = frame.rgb.shape[:2]
    if frame.depth.shape != (h, w):
        raise CrackfillError(f"the depth image is {frame.depth.shape[1]}x{frame.depth.shape[0]} "
                             f"but the colour image is {w}x{h}: align depth to colour")
    valid = np.isfinite(frame.depth) & (frame.depth > 0)
    if not valid.any():
        raise CrackfillError("the depth image has no valid pixel (all 0 or NaN): check that the "
                             "depth stream was recorded and aligned to colour")
    z = float(np.median(frame.depth[valid]))
    # the image's scale on the surface: a network trained at another one sees it resampled
    px_per_mm = frame.K[0, 0] / (z * 1e3)
    seg = detect.segment(frame.rgb, backend=backend or detect.DEFAULT_BACKEND, model=model,
                         px_per_mm=px_per_mm)
    # a wide groove's floor looks like the surface: the depth image finds it beside its walls
    mask, recesses = fill_recesses(seg.mask, frame.depth, px_per_mm=px_per_mm)
    min_length_px = min_length * frame.K[0, 0] / z
    graph_image = centerline.extract(mask, min_length_px=min_length_px,
                                     strong=seg.strong | (mask & ~seg.mask))
    if not graph_image.branches:
        raise CrackfillError(
            f"no crack found: the highest crack probability in the image is "
            f"{float(seg.prob.max()):.2f} (threshold {seg.threshold:.2f}, backend {seg.backend}); "
            "check the image, the lighting, or try another backend")
    graph = dataclasses.replace(
        localize.localize(graph_image, frame, station.tool.T_flange_camera,
                          spacing=station.path.waypoint_spacing, mask=mask),
        weak_fraction=graph_image.weak_fraction)   # the same components, in the base frame
    return Detection(frame, seg.prob, mask, seg.threshold, seg.backend, graph_image, graph,
                     tuple(recesses))


def scan_and_refine(route, sensors, station: Station, *, passes: int = 2, tips: bool = True):
    """Scan every waypoint of a route with the laser and refine it.

    ``sensors`` is anything with ``profile(T_base_flange)`` (:class:`crackfill.sensors.Sensors`).
    The first pass aims the line with the RGB-D waypoints, which can be ~15 mm off; on a
    curved crack such a line crosses it at an angle, or misses a junction. Each further pass
    aims again at the refined points and their tangents (the default 2 passes double the scan
    time, a few seconds on a real scanner, and make curved and branching cracks measurable).
    A stroke along which the first pass finds no crack is left out with a
    :class:`crackfill.refine.RefineWarning` (the camera proposes, the laser confirms).
    With ``tips``, the laser then walks on past every stroke end that is not at a junction
    to the crack's own tip (:func:`crackfill.walk.extend_to_tips`); a stroke end at a
    junction is first carried on to the centreline of the stroke that passes through it
    (:func:`crackfill.walk.join_at_junctions`), and before that a stroke is led into
    each sharp corner along its legs (:func:`crackfill.follow.follow_corners`). After each
    pass, points
    whose line crossed two grooves (at a fork or a sharp corner) follow their own crack
    (:func:`crackfill.follow.straighten`), and a stroke never turns back on itself
    (:func:`crackfill.follow.drop_reversals`). Last, the points whose line also crosses
    groove nearer another stretch of the path (a junction, a crossing, a sharp corner's
    other leg) keep only their own share of the section to fill
    (:func:`crackfill.follow.lay_sections_once`).
    Returns the refined strokes of the last pass (:class:`crackfill.refine.RefinedStroke`),
    whose ``rgbd_points`` are still the RGB-D waypoints.
    """
    if passes < 1:
        raise CrackfillError(f"passes = {passes}: at least one laser pass is needed")
    current, rgbd = route, None
    junctions = junction_points(route)  # refined passes no longer share node points exactly
    for n in range(passes):
        profiles = [[sensors.profile(T) for T in poses]
                    for poses, _ in route_scan_poses(current, station)]
        refined = refine(current, profiles, station, strict=n == passes - 1,
                         junctions=junctions, drop_unconfirmed=n == 0, skip_failed=True)
        if rgbd is not None:  # keep the RGB-D origin of each point for the comparison
            refined = [dataclasses.replace(r, rgbd_points=_nearest_rows(r.points, original))
                       for r, original in zip(refined, rgbd)]
        refined = drop_reversals(straighten(refined, sensors, station, junctions))
        if rgbd is None:
            rgbd = [(r.points, r.rgbd_points) for r in refined]
        current = route_from_refined(refined, current.method)
    refined = follow_corners(refined, sensors, station)
    refined = join_at_junctions(refined, sensors, station, junctions=junctions)
    if tips:
        refined = extend_to_tips(refined, sensors, station, junctions=junctions)
    return lay_sections_once(refined, sensors, station)


def route_from_refined(refined, method: str = "graph"):
    """The route a further laser pass follows: the refined points and their tangents."""
    return Route(tuple(Stroke(r.points, r.normals,
                              np.where(np.isfinite(r.width), r.width, np.nanmedian(r.width)
                                       if np.isfinite(r.width).any() else 0.0),
                              r.component, ()) for r in refined), method)


def load_route(path, *, method: str = "graph"):
    """The route to scan from a file: a crack graph (``crackfill detect``'s cracks.json, base
    frame), routed with ``method``, or a waypoints file (``crackfill refine``'s output), whose
    refined strokes are scanned again as they are.

    Raises
    ------
    CrackfillError
        Naming the file when it is neither, or is a graph in image pixels.
    """
    path = Path(path)
    data = read_json(path)
    if isinstance(data, dict) and data.get("format") == WAYPOINTS_FORMAT and "strokes" in data:
        strokes, _ = load_waypoints(path)
        return route_from_refined(strokes, method)
    if not (isinstance(data, dict) and "branches" in data and "nodes" in data):
        raise CrackfillError(f"{path}: neither a crack graph (crackfill detect's cracks.json) "
                             "nor a waypoints file (crackfill refine's output)")
    try:
        graph = CrackGraph.from_dict(data)
    except (KeyError, TypeError, ValueError) as exc:
        raise CrackfillError(f"{path}: not a valid crack graph: {exc}") from None
    if graph.frame != "base":
        raise CrackfillError(f"{path}: the crack graph is in image pixels; use the base-frame "
                             "graph that crackfill detect writes")
    return make_route(graph, method=method)


def _nearest_rows(points, original):
    """The RGB-D point of each refined point: that of the nearest first-pass refined point."""
    first_refined, first_rgbd = original
    idx = np.argmin(np.linalg.norm(points[:, None] - first_refined[None], axis=2), axis=1)
    return first_rgbd[idx]
