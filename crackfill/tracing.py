"""A thin skeleton traced into a working graph: step 3 of :func:`crackfill.centerline.extract`
after the skeleton (:mod:`crackfill.skeleton`).

``_trace`` puts nodes at tips and junctions and edges along the chains of pixels between
them: pixels with one neighbour are tips, pixels with three or more are junctions (touching
junction pixels make one node at their mean position), every chain of pixels between two
nodes is a branch, a closed loop without a node gets one node of degree 2, isolated pixels
are dropped. ``_Graph`` is the mutable graph that :mod:`crackfill.centerline` then
simplifies, and ``_length``, ``_arc``, ``_cut`` and ``_densify`` measure and resample its
pixel paths.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from crackfill.skeleton import _EIGHT, _RING

__all__: list[str] = []    # nothing public: crackfill.centerline builds on it


# ---- the working graph --------------------------------------------------------------------

class _Graph:
    """Mutable graph used while building: nodes with positions, edges with pixel paths."""

    def __init__(self):
        self.pos: dict[int, np.ndarray] = {}
        self.edges: dict[int, list] = {}      # id -> [a, b, path (M, 2)]
        self.inc: dict[int, list[int]] = {}   # node -> edge ids (a loop twice)
        self._n = 0
        self._e = 0

    def add_node(self, p) -> int:
        n = self._n
        self._n += 1
        self.pos[n] = np.asarray(p, dtype=float)
        self.inc[n] = []
        return n

    def add_edge(self, a: int, b: int, path: np.ndarray) -> int:
        e = self._e
        self._e += 1
        self.edges[e] = [a, b, np.asarray(path, dtype=float)]
        self.inc[a].append(e)
        self.inc[b].append(e)
        return e

    def remove_edge(self, e: int) -> None:
        a, b, _ = self.edges.pop(e)
        self.inc[a].remove(e)
        self.inc[b].remove(e)

    def remove_node(self, n: int) -> None:
        assert not self.inc[n]
        del self.pos[n], self.inc[n]

    def degree(self, n: int) -> int:
        return len(self.inc[n])

    def path_from(self, e: int, n: int) -> np.ndarray:
        """Path of edge e starting at node n."""
        a, _, path = self.edges[e]
        return path if a == n else path[::-1]

    def other(self, e: int, n: int) -> int:
        a, b, _ = self.edges[e]
        return b if a == n else a


def _length(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def _arc(path: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])


def _cut(path: np.ndarray, length: float) -> np.ndarray:
    """The first ``length`` of a path (its last point interpolated)."""
    s = _arc(path)
    k = int(np.searchsorted(s, length))
    if k >= len(path):
        return path
    if k == 0:
        return path[:1]
    t = (length - s[k - 1]) / max(s[k] - s[k - 1], 1e-12)
    return np.vstack([path[:k], path[k - 1] + t * (path[k] - path[k - 1])])


def _densify(path: np.ndarray, step: float = 1.0) -> np.ndarray:
    """Insert points on straight segments so that consecutive points are <= 1.5 px apart
    (gaps over 1.5 px are cut into steps of at most ``step``)."""
    d = np.linalg.norm(np.diff(path, axis=0), axis=1)
    if not np.any(d > 1.5):
        return path
    out = [path[:1]]
    for i, di in enumerate(d):
        if di > 1.5:
            n = int(np.ceil(di / step))
            t = (np.arange(1, n + 1) / n)[:, None]
            out.append(path[i] + t * (path[i + 1] - path[i]))
        else:
            out.append(path[i + 1:i + 2])
    return np.vstack(out)


def _trace(sk: np.ndarray, origin: tuple[int, int] = (0, 0)) -> _Graph:
    """Graph of a thin skeleton: nodes at tips and junction clusters, edges along chains.

    ``sk`` may be a window of the image whose first pixel is ``origin`` (row, col): points
    are in the image's pixels, computed from whole image rows and columns as they would be
    on the whole image.
    """
    g = _Graph()
    pad = np.pad(sk.astype(bool), 1)
    W2 = pad.shape[1]
    r_origin, c_origin = int(origin[0]), int(origin[1])
    flat = pad.ravel()
    count = (ndimage.correlate(pad.astype(np.int32), np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]]),
                               mode="constant") * pad).ravel()
    offsets = [dr * W2 + dc for dr, dc in _RING]

    def rc(p):  # flat index in the padded window -> (row, col) in the image
        r, c = divmod(int(p), W2)
        return np.array((r + r_origin, c + c_origin), dtype=float) - 1.0

    node_of = np.full(flat.size, -1, dtype=np.int64)
    junction = pad & (count >= 3).reshape(pad.shape)
    labels, nj = ndimage.label(junction, structure=_EIGHT)
    if nj:
        idx = np.flatnonzero(labels.ravel())
        lab = labels.ravel()[idx]
        r, c = np.divmod(idx, W2)
        r, c = r + r_origin, c + c_origin
        cnt = np.bincount(lab, minlength=nj + 1)[1:]
        mr = np.bincount(lab, weights=r, minlength=nj + 1)[1:] / cnt - 1.0
        mc = np.bincount(lab, weights=c, minlength=nj + 1)[1:] / cnt - 1.0
        ids = [g.add_node((mr[k], mc[k])) for k in range(nj)]
        node_of[idx] = np.asarray(ids)[lab - 1]
    for p in np.flatnonzero(flat & (count == 1)):
        node_of[p] = g.add_node(rc(p))

    visited = np.zeros(flat.size, dtype=bool)
    direct = set()
    for p in np.flatnonzero(node_of >= 0):
        a = int(node_of[p])
        for o in offsets:
            q = p + o
            if not flat[q]:
                continue
            if node_of[q] >= 0:
                b = int(node_of[q])
                key = (min(p, q), max(p, q))
                if b != a and key not in direct:
                    direct.add(key)
                    g.add_edge(a, b, _densify(np.array([g.pos[a], g.pos[b]])))
                continue
            if visited[q]:
                continue
            chain = [q]
            visited[q] = True
            prev, cur = p, q
            while True:
                nxt = -1
                for o2 in offsets:
                    r = cur + o2
                    if r != prev and flat[r]:
                        nxt = r
                        break
                if nxt < 0:  # cannot happen for a chain pixel (two neighbours); be safe
                    break
                if node_of[nxt] >= 0:
                    break
                visited[nxt] = True
                chain.append(nxt)
                prev, cur = cur, nxt
            if nxt < 0:
                continue
            b = int(node_of[nxt])
            pts = np.vstack([g.pos[a], np.array([rc(x) for x in chain]), g.pos[b]])
            g.add_edge(a, b, _densify(pts))

    # closed loops with no node: one node of degree 2 at the first pixel in raster order
    for p in np.flatnonzero(flat & (count == 2) & ~visited & (node_of < 0)):
        if visited[p]:
            continue
        visited[p] = True
        chain = [p]
        prev = p
        cur = next(p + o for o in offsets if flat[p + o])
        for _ in range(int(pad.sum())):
            if cur == p:
                break
            visited[cur] = True
            chain.append(cur)
            nxt = next((cur + o for o in offsets if flat[cur + o] and cur + o != prev), p)
            prev, cur = cur, nxt
        if len(chain) >= 3:
            n = g.add_node(rc(p))
            g.add_edge(n, n, np.array([rc(x) for x in chain + [p]]))
    return g
