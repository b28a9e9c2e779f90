"""From a binary crack mask to a graph of branches and junctions, in pixels.

The paper (section 3.2.2) thresholds the segmentation mask, skeletonizes it and keeps the
skeleton pixels. This module does the same for any shape: several cracks per image, branches,
crossings and closed loops, and it returns a :class:`crackfill.crackgraph.CrackGraph` in the
``"image"`` frame whose branches are ordered pixel paths with a width at each point.

Steps of :func:`extract`:

1. validate the mask (2-D, bool or 0/1; :mod:`crackfill.skeleton`);
2. clean it (:func:`crackfill.skeleton.clean`): an opening and a closing with a 3x3 cross
   smooth the outline (parts narrower than the opening, such as thin crack tips, are kept),
   then holes of at most ``fill_holes_px`` pixels are filled;
3. skeletonize (:func:`skimage.morphology.skeletonize`), thin the result to an 8-connected
   curve with no redundant pixels (:func:`crackfill.skeleton.skeleton`), and trace it
   (:mod:`crackfill.tracing`): pixels with one neighbour are tips, pixels
   with three or more are junctions (touching junction pixels make one node at their mean
   position), every chain of pixels between two nodes is a branch, a closed loop without a
   node gets one node of degree 2, isolated pixels are dropped;
4. merge junctions whose inscribed discs overlap (a crossing that the skeleton splits into
   two close junctions becomes one node of degree 4), and prune spurs: a tip branch whose
   other end is a junction and that is shorter than the spur length is removed,
   iteratively; nodes left with degree 2 are dissolved (their two branches joined). A
   junction left with one branch becomes a tip; there the best continuation of that branch
   is kept if it reaches beyond the junction's disc, so a crack's ends are not pruned away;
5. redo the last half-width of every free end, where a skeleton hooks into a corner or
   stops early: the end is the centre of the last inscribed disc, half a width before the
   mask's edge along the branch's own direction (on the image border for a crack leaving
   the image);
6. drop components shorter (total branch length) than ``min_length_px``;
7. smooth each path with a moving average that keeps its end points and sample the width:
   ``2 * EDT - 1`` px of the cleaned mask (the Euclidean distance transform measures to the
   centre of the nearest background pixel, half a pixel beyond the edge), or ``width_map``;
8. number the components 0..C-1 by decreasing total length.

Steps 4-8 are done here, on the working graph of :mod:`crackfill.tracing`.

So a square end of a crack of width w is shortened by w/2 (the medial axis ends there) and a
round end (a cap of radius w/2) keeps its full axis, up to the centre of the cap.
"""

from __future__ import annotations

import heapq

import numpy as np
from scipy import ndimage
from skimage.draw import line as _draw_line

from crackfill.crackgraph import IMAGE, Branch, CrackGraph
from crackfill.errors import CrackfillError
from crackfill.skeleton import _check_mask, _check_number, _skeleton_of, _window, clean
from crackfill.tracing import _arc, _cut, _densify, _Graph, _length, _trace

__all__ = ["extract", "draw_graph", "weak_fractions", "WEAK_REACH_PX"]

_MIN_SPUR_PX = 10.0
_SPUR_FACTOR = 1.5
_TIP_BEND = 0.5
_HOOK_COS = float(np.cos(np.radians(30.0)))


# ---- graph simplification -------------------------------------------------------------------

def _sample(img: np.ndarray, pts: np.ndarray, order: int = 1) -> np.ndarray:
    return ndimage.map_coordinates(img, np.atleast_2d(pts).T, order=order, mode="nearest")


def _at(img: np.ndarray, p) -> float:
    """Bilinear value of an image at one (row, col) point (clamped to the image)."""
    H, W = img.shape
    r = min(max(float(p[0]), 0.0), H - 1.0)
    c = min(max(float(p[1]), 0.0), W - 1.0)
    r0, c0 = min(int(r), H - 2) if H > 1 else 0, min(int(c), W - 2) if W > 1 else 0
    fr, fc = r - r0, c - c0
    r1, c1 = min(r0 + 1, H - 1), min(c0 + 1, W - 1)
    return float((img[r0, c0] * (1 - fc) + img[r0, c1] * fc) * (1 - fr)
                 + (img[r1, c0] * (1 - fc) + img[r1, c1] * fc) * fr)


def _local_width(dt: np.ndarray, p) -> float:
    return max(2.0 * _at(dt, p) - 1.0, 1.0)


def _direction(path: np.ndarray, reach: float) -> np.ndarray:
    """Unit direction leaving path[0], from the point at arc length ~reach."""
    k = min(int(np.searchsorted(_arc(path), reach)), len(path) - 1)
    v = path[k] - path[0]
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def _reattach(g: _Graph, e: int, old: int, new: int) -> None:
    """Move the end(s) of edge e at node old to node new, bridging with a straight piece."""
    a, b, path = g.edges[e]
    path = path.copy()
    if a == old:
        path[0] = g.pos[new]
        a = new
        g.inc[old].remove(e)
        g.inc[new].append(e)
    if b == old:
        path[-1] = g.pos[new]
        b = new
        g.inc[old].remove(e)
        g.inc[new].append(e)
    g.edges[e] = [a, b, _densify(path)]


def _merge_close_junctions(g: _Graph, dt: np.ndarray) -> bool:
    """Contract short links between junctions whose inscribed discs overlap (the link is
    shorter than the sum of their distance-transform radii): one crossing, one node.
    Shortest links first."""
    radius: dict[int, float] = {}

    def rad(n):
        if n not in radius:
            radius[n] = _at(dt, g.pos[n])
        return radius[n]

    heap: list[tuple[float, int]] = []

    def push(e):
        a, b, path = g.edges[e]
        if a != b and g.degree(a) >= 3 and g.degree(b) >= 3:
            L = _length(path)
            if L <= rad(a) + rad(b):
                heapq.heappush(heap, (L, e))

    for e in list(g.edges):
        push(e)
    changed = False
    while heap:
        L, e = heapq.heappop(heap)
        if e not in g.edges:
            continue
        a, b, path = g.edges[e]
        if (a == b or g.degree(a) < 3 or g.degree(b) < 3 or _length(path) != L
                or L > rad(a) + rad(b)):
            continue                                    # stale entry
        s = _arc(path)
        mid = np.array([np.interp(s[-1] / 2, s, path[:, k]) for k in range(2)])
        g.remove_edge(e)
        n = g.add_node(mid)
        for old in (a, b):
            for e2 in list(dict.fromkeys(g.inc[old])):
                _reattach(g, e2, old, n)
            g.remove_node(old)
        for e2 in set(g.inc[n]):
            push(e2)
        changed = True
    return changed


def _dissolve(g: _Graph) -> None:
    """Join the two branches at every node of degree 2 that is not a loop's only node."""
    for n in list(g.pos):
        if n not in g.pos:
            continue
        inc = g.inc[n]
        if len(inc) == 0:
            g.remove_node(n)
            continue
        if len(inc) != 2 or inc[0] == inc[1]:
            continue
        e1, e2 = inc
        a = g.other(e1, n)
        b = g.other(e2, n)
        p1 = g.path_from(e1, n)[::-1]      # a -> n
        p2 = g.path_from(e2, n)            # n -> b
        g.remove_edge(e1)
        g.remove_edge(e2)
        g.remove_node(n)
        g.add_edge(a, b, np.vstack([p1, p2[1:]]))


def _prune(g: _Graph, dt: np.ndarray, spur_length_px: float | None) -> None:
    """Remove spurs (short tip branches at junctions, short loops at junctions), iteratively."""
    def threshold(j):
        if spur_length_px is not None:
            return spur_length_px
        return max(_MIN_SPUR_PX, _SPUR_FACTOR * _local_width(dt, g.pos[j]))

    while True:
        _merge_close_junctions(g, dt)
        by_junction: dict[int, list[tuple[int, float]]] = {}
        loops = []
        for e, (a, b, path) in g.edges.items():
            if a == b:
                if g.degree(a) > 2 and _length(path) < threshold(a):
                    loops.append(e)
                continue
            for tip, j in ((a, b), (b, a)):
                if g.degree(tip) == 1 and g.degree(j) >= 3:
                    L = _length(path)
                    if L < threshold(j):
                        by_junction.setdefault(j, []).append((e, L))
                    break
        remove = set(loops)
        for j, cands in by_junction.items():
            cand_ids = {e for e, _ in cands}
            others = [e for e in set(g.inc[j]) if e not in cand_ids and e not in remove]
            n_other = sum(2 if g.edges[e][0] == g.edges[e][1] else 1 for e in others)
            if n_other >= 2:
                remove |= cand_ids
                continue
            width = _local_width(dt, g.pos[j])
            if n_other == 1:
                # the junction ends a crack: keep the candidate that best continues the
                # remaining branch if it reaches clearly beyond the junction's disc
                ref = -_direction(g.path_from(others[0], j), width)
                longer = [(e, L) for e, L in cands if L >= width]
                keep = set()
                if longer:
                    keep = {max(longer, key=lambda t: float(
                        np.dot(ref, _direction(g.path_from(t[0], j), width))))[0]}
            else:
                # every branch here is short: keep the two longest (a short crack)
                keep = {e for e, _ in sorted(cands, key=lambda t: -t[1])[:2]}
            remove |= cand_ids - keep
        if not remove:
            break
        for e in remove:
            a, b, _ = g.edges[e]
            g.remove_edge(e)
            for n in {a, b}:
                if g.degree(n) == 0:
                    g.remove_node(n)
        _dissolve(g)
    _dissolve(g)


def _tip_point(cleaned: np.ndarray, dt: np.ndarray, path: np.ndarray):
    """Where the centreline of a free end should stop, from a path that starts at the tip.

    The skeleton's last half-width is unreliable: it may hook into a corner of a square end
    or stop early. So the branch is fitted (a parabola in arc length, with half its bend
    kept when extrapolating) over about three half-widths beyond P, 1.5 half-widths in from
    the tip, and followed from P toward the tip up to the mask's edge; the tip is one
    half-width h (the EDT at P, less half a pixel) before that edge: the end of the medial
    axis for a square end, the centre of the cap for a round one. Where the skeleton's own
    end (from P) leaves in the fitted direction (within 30 deg), its points are kept, cut or
    lengthened to that arc length; where it turns away (a hook into a corner), the fitted
    curve replaces it. Where the
    curve leaves the image first, the tip is on the image border.

    Returns
    -------
    (i, ext) or None
        ``ext`` (K, 2): the new points from the tip up to (not including) ``path[i]``; None
        when the branch is too short or no edge is found.
    """
    s = _arc(path)
    L = s[-1]
    if L < 3.0:
        return None
    h_max = max(float(_sample(dt, path[s <= L / 2]).max()) - 0.5, 0.5)
    i = int(np.searchsorted(s, min(1.5 * h_max, L / 3)))
    if i == 0:
        return None
    fit = (s >= s[i]) & (s <= min(s[i] + 3.0 * h_max + 2.0, L))
    u = s[fit] - s[i]
    if len(u) < 2 or u[-1] <= 0:
        return None
    deg = 2 if len(u) >= 6 and u[-1] >= 4.0 else 1
    coef = np.polyfit(u, path[fit], deg)                 # (deg + 1, 2), highest power first
    if deg == 2:
        d1, d2 = coef[1], 2.0 * coef[0]
        kappa = abs(d1[0] * d2[1] - d1[1] * d2[0]) / max(np.linalg.norm(d1), 1e-9) ** 3
        coef = coef * np.array([[_TIP_BEND], [1.0], [1.0]])
        if kappa > 1.0 / (2.0 * h_max):                  # noise, not a bend: go straight
            coef = np.polyfit(u, path[fit], 1)
    uu = -np.arange(0.0, s[i] + 4.0 * h_max + 8.0, 0.25)
    pts = np.column_stack([np.polyval(coef[:, k], uu) for k in range(2)])
    pts[0] = path[i]
    arc = _arc(pts)
    H, W = cleaned.shape
    inside_img = ((pts[:, 0] > -0.5) & (pts[:, 0] < H - 0.5)
                  & (pts[:, 1] > -0.5) & (pts[:, 1] < W - 0.5))
    ri = np.clip(np.rint(pts[:, 0]).astype(int), 0, H - 1)
    ci = np.clip(np.rint(pts[:, 1]).astype(int), 0, W - 1)
    stop = ~inside_img | ~cleaned[ri, ci]
    if not stop.any():
        return None
    k = int(np.argmax(stop))
    if k == 0:
        return None
    h = max(_at(dt, path[i]) - 0.5, 0.0)
    target = max(arc[k] - h, 0.0) if inside_img[k] else arc[k - 1]

    own = path[:i + 1][::-1]                              # P -> old tip
    chord = own[-1] - own[0]
    ahead = -coef[-2]                                     # tangent at P, toward the tip
    cos = float(np.dot(chord, ahead)) / max(np.linalg.norm(chord) * np.linalg.norm(ahead),
                                           1e-12)
    if cos < _HOOK_COS:                                   # a hook: the fitted curve replaces it
        new = _cut(pts, target)
    else:
        own_len = _arc(own)[-1]
        if own_len >= target:
            new = _cut(own, target)
        else:                                             # lengthen along the fitted curve
            more = _cut(pts, target)
            j = int(np.searchsorted(_arc(more), own_len))
            new = np.vstack([own, more[j:] - more[min(j, len(more) - 1)] + own[-1]])
    new = np.clip(new, [0.0, 0.0], [H - 1.0, W - 1.0])
    return i, new[::-1][:-1] if len(new) > 1 else new


def _fix_tips(g: _Graph, cleaned: np.ndarray, dt: np.ndarray) -> None:
    """Replace the last half-width of every free end by the continuation of the branch
    (see :func:`_tip_point`)."""
    for n in list(g.pos):
        if g.degree(n) != 1:
            continue
        e = g.inc[n][0]
        path = g.path_from(e, n)
        found = _tip_point(cleaned, dt, path)
        if found is None:
            continue
        i, ext = found
        new = _densify(np.vstack([ext, path[i:]]))
        g.pos[n] = new[0].copy()
        a, b, _ = g.edges[e]
        g.edges[e] = [a, b, new if a == n else new[::-1]]


# ---- output ----------------------------------------------------------------------------------

def _smooth(path: np.ndarray, half: int, closed: bool) -> np.ndarray:
    """Moving average over 2*half+1 points; open paths keep their end points (the window
    shrinks symmetrically near them), closed ones wrap around."""
    M = len(path)
    if half <= 0 or M < 3:
        return path.copy()
    if closed:
        ring = path[:-1]
        n = len(ring)
        h = min(half, (n - 1) // 2)
        if h <= 0:
            return path.copy()
        ext = np.vstack([ring[-h:], ring, ring[:h]])
        c = np.vstack([np.zeros((1, 2)), np.cumsum(ext, axis=0)])
        out = (c[2 * h + 1:] - c[:-2 * h - 1]) / (2 * h + 1)
        return np.vstack([out, out[:1]])
    i = np.arange(M)
    k = np.minimum(np.minimum(i, M - 1 - i), half)
    c = np.vstack([np.zeros((1, 2)), np.cumsum(path, axis=0)])
    return (c[i + k + 1] - c[i - k]) / (2 * k + 1)[:, None]


def extract(mask, *, min_length_px: float = 40.0, spur_length_px: float | None = None,
            fill_holes_px: int = 64, width_map=None, smoothing: int = 3,
            strong=None) -> CrackGraph:
    """The crack graph (branches between tips and junctions) of a binary crack mask.

    Parameters
    ----------
    mask : (H, W) bool or 0/1 array
        Crack pixels.
    min_length_px : float
        Components (connected cracks) whose total branch length is shorter are dropped, px.
    spur_length_px : float or None
        Tip branches at a junction shorter than this are spurs and removed, px. None: 1.5
        times the local crack width at the junction (``2 * EDT - 1``), at least 10 px.
    fill_holes_px : int
        Holes in the mask of at most this area are filled first, px.
    width_map : (H, W) float array or None
        Crack width at each pixel (px); None: from the distance transform of the mask.
    smoothing : int
        Half window (points) of the moving average applied to the pixel paths; 0 keeps the
        raw 8-connected pixel chain.
    strong : (H, W) bool array or None
        Pixels of strong evidence (:attr:`crackfill.detect.CrackMask.strong`: probability
        above the segmenter's threshold). Given, the graph carries each component's
        ``weak_fraction``: the share of its centreline length with no strong pixel within
        :data:`WEAK_REACH_PX` (a hysteresis band, a filled hole, a gap the cleaning closed).

    Returns
    -------
    CrackGraph
        Frame ``"image"``: nodes (K, 2) and branch paths (M, 2) in (row, col) px, widths in
        px, components numbered 0..C-1 by decreasing total length. Branches are listed by
        component, longest first. Empty (no branches) when nothing long enough is found.
        ``weak_fraction`` (C,) with ``strong``, else None.

    Raises
    ------
    CrackfillError
        A mask that is not 2-D or not 0/1, a negative option, a ``width_map`` of another shape.

    Examples
    --------
    >>> import numpy as np
    >>> m = np.zeros((60, 200), dtype=bool)
    >>> m[25:36, 20:180] = True                        # an 11 px wide, 160 px long band
    >>> g = extract(m)
    >>> len(g.branches), g.degree().tolist()
    (1, [1, 1])
    >>> round(g.components()[0].length)                # 160 - 11 (w/2 at each square end)
    149
    >>> round(float(np.median(g.branches[0].width)))
    11
    """
    m = _check_mask(mask)
    min_len = _check_number("min_length_px", min_length_px)
    spur = _check_number("spur_length_px", spur_length_px, allow_none=True)
    holes = _check_number("fill_holes_px", fill_holes_px)
    try:
        half = int(smoothing)
    except (TypeError, ValueError):
        raise CrackfillError(f"centerline: smoothing = {smoothing!r}; give a whole number of "
                             "points >= 0") from None
    if half < 0 or half != smoothing:
        raise CrackfillError(f"centerline: smoothing = {smoothing!r}; give a whole number of "
                             "points >= 0")
    if width_map is not None:
        width_map = np.asarray(width_map, dtype=float)
        if width_map.shape != m.shape:
            raise CrackfillError(f"centerline: width_map has shape {width_map.shape}, the mask "
                                 f"{m.shape}; give one width per mask pixel")
        if not np.all(np.isfinite(width_map)):
            raise CrackfillError("centerline: width_map has NaN or infinite values; give "
                                 "finite widths in px")
    if strong is not None:
        strong = np.asarray(strong)
        if strong.shape != m.shape or strong.dtype != bool:
            raise CrackfillError(f"centerline: strong must be a bool array of the mask's shape "
                                 f"{m.shape}, got {strong.dtype} {strong.shape}; pass "
                                 "CrackMask.strong (prob > threshold)")

    empty = CrackGraph(IMAGE, np.zeros((0, 2)), (), np.zeros(0, dtype=int),
                       weak_fraction=None if strong is None else np.zeros(0))
    window = _window(m)
    if window is None:
        return empty
    cleaned_w = clean(m[window], fill_holes_px=int(round(holes)))
    if not cleaned_w.any():
        return empty
    cleaned = np.zeros(m.shape, dtype=bool)
    cleaned[window] = cleaned_w
    dt = np.zeros(m.shape)
    dt[window] = ndimage.distance_transform_edt(cleaned_w)
    g = _trace(_skeleton_of(cleaned_w), (window[0].start, window[1].start))
    _prune(g, dt, spur)
    _fix_tips(g, cleaned, dt)

    # components: union-find over edges
    parent = {n: n for n in g.pos}

    def find(n):
        while parent[n] != n:
            parent[n] = parent[parent[n]]
            n = parent[n]
        return n

    for a, b, _ in g.edges.values():
        parent[find(a)] = find(b)

    # smooth and measure
    final = {}
    for e, (a, b, path) in g.edges.items():
        closed = a == b and g.degree(a) == 2
        p = _smooth(path, half, closed)
        if closed:
            g.pos[a] = p[0].copy()
        final[e] = p
    groups: dict[int, list[int]] = {}
    for e, (a, _, _) in g.edges.items():
        groups.setdefault(find(a), []).append(e)
    comps = []
    for es in groups.values():
        total = sum(_length(final[e]) for e in es)
        if total >= min_len and total > 0:
            first = min(tuple(g.pos[g.edges[e][0]]) for e in es)
            comps.append((-total, first, es))
    comps.sort(key=lambda t: (t[0], t[1]))

    node_index: dict[int, int] = {}
    nodes, branches, comp_ids = [], [], []
    for cid, (_, _, es) in enumerate(comps):
        for e in sorted(es, key=lambda e: (-_length(final[e]), e)):
            a, b, _ = g.edges[e]
            for n in (a, b):
                if n not in node_index:
                    node_index[n] = len(nodes)
                    nodes.append(g.pos[n])
            p = final[e]
            p[0] = g.pos[a]
            p[-1] = g.pos[b]
            if width_map is not None:
                w = _sample(width_map, p, order=0)
            else:
                w = np.maximum(2.0 * _sample(dt, p) - 1.0, 1.0)
            branches.append(Branch(node_index[a], node_index[b], p, np.asarray(w, dtype=float)))
            comp_ids.append(cid)
    weak = None if strong is None else weak_fractions(branches, comp_ids, len(comps), strong)
    return CrackGraph(IMAGE, np.array(nodes, dtype=float).reshape(-1, 2), tuple(branches),
                      np.array(comp_ids, dtype=int), weak_fraction=weak)


#: A centreline point is strong evidence when a strong pixel lies within this reach (px,
#: Chebyshev): a smoothed path may run half a pixel beside a one-pixel crack.
WEAK_REACH_PX = 1


def weak_fractions(branches, component, n_components: int, strong: np.ndarray) -> np.ndarray:
    """Share of each component's centreline length (image px) that is weak evidence.

    Parameters
    ----------
    branches : sequence of Branch
        Image-frame branches, paths (M, 2) in (row, col) px.
    component : (B,) int
        Component id of each branch, 0..n_components-1.
    n_components : int
    strong : (H, W) bool
        Pixels of strong evidence.

    Returns
    -------
    (n_components,) float in [0, 1]
        Each point of a path weighs half of each step beside it; a point is weak when no
        strong pixel lies within :data:`WEAK_REACH_PX` of its nearest pixel (a point
        outside the image is weak).

    Examples
    --------
    >>> import numpy as np
    >>> from crackfill.crackgraph import Branch
    >>> strong = np.zeros((5, 21), bool)
    >>> strong[2, :6] = strong[2, 15:] = True        # no strong pixel near cols 7-13
    >>> path = np.column_stack([np.full(21, 2.0), np.arange(21.0)])
    >>> weak_fractions([Branch(0, 1, path, np.ones(21))], [0], 1, strong).round(2).tolist()
    [0.35]
    """
    near = ndimage.binary_dilation(strong, structure=np.ones((2 * WEAK_REACH_PX + 1,) * 2,
                                                             dtype=bool))
    h, w = near.shape
    weak_len = np.zeros(n_components)
    total = np.zeros(n_components)
    for b, cid in zip(branches, component):
        step = np.linalg.norm(np.diff(b.path, axis=0), axis=1)
        weight = np.r_[step, 0.0] / 2 + np.r_[0.0, step] / 2
        rc = np.rint(b.path).astype(int)
        inside = (rc[:, 0] >= 0) & (rc[:, 0] < h) & (rc[:, 1] >= 0) & (rc[:, 1] < w)
        is_weak = np.ones(len(rc), bool)
        is_weak[inside] = ~near[rc[inside, 0], rc[inside, 1]]
        weak_len[cid] += float(weight[is_weak].sum())
        total[cid] += float(weight.sum())
    return np.divide(weak_len, total, out=np.zeros(n_components), where=total > 0)


def draw_graph(shape, graph: CrackGraph) -> np.ndarray:
    """Rasterise the branch paths of an image-frame graph (8-connected lines).

    Parameters
    ----------
    shape : (H, W)
    graph : CrackGraph
        Frame ``"image"``.

    Returns
    -------
    (H, W) bool
        True on the pixels the paths pass through (points outside the image are clipped).
    """
    if graph.frame != IMAGE:
        raise CrackfillError(f"draw_graph: the graph is in the {graph.frame!r} frame; draw "
                             "an image-frame graph (from centerline.extract)")
    H, W = (int(v) for v in shape)
    out = np.zeros((H, W), dtype=bool)
    for b in graph.branches:
        p = np.rint(b.path).astype(int)
        for (r0, c0), (r1, c1) in zip(p[:-1], p[1:]):
            rr, cc = _draw_line(r0, c0, r1, c1)
            ok = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
            out[rr[ok], cc[ok]] = True
    return out
