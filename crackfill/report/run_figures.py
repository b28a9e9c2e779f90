"""Figures of one fill run (the paper's Fig. 13-14 redone), as PNG bytes.

Each function takes plain arrays that the run already computed; nothing is measured here.
"""

from __future__ import annotations

import numpy as np

from crackfill.report.figures import _png, _shown, _step, _subplots

__all__ = ["path_speed_figure", "profile_overlay_figure", "filled_surface_figure",
           "fill_error_figure", "fill_truth_figure"]


def _top_view(points_mm: list[np.ndarray], *, margin_mm: float = 6.0,
              min_ratio: float = 0.3) -> tuple[tuple, tuple, tuple]:
    """Equal-aspect top-view limits around (N, 2) point sets in mm that keep a long thin
    crack readable, and a figure size for them: ``(xlim, ylim, figsize)``.

    The shorter side is widened to ``min_ratio`` of the longer one (a 160 mm straight crack
    gets a 48 mm tall view, not a 10 mm strip), and the figure takes the view's shape plus
    room for the title, the axis labels, the colour bar and the legend below the axes.
    """
    P = np.concatenate([p.reshape(-1, 2) for p in points_mm if len(p)] or [np.zeros((1, 2))])
    P = P[np.all(np.isfinite(P), axis=1)]
    lo, hi = P.min(axis=0) - margin_mm, P.max(axis=0) + margin_mm
    span = hi - lo
    wanted = np.maximum(span, min_ratio * span.max())
    centre = (lo + hi) / 2
    lo, hi = centre - wanted / 2, centre + wanted / 2
    ratio = wanted[1] / wanted[0]          # height / width of the view
    if ratio <= 1.0:
        width = 10.0
        height = float(np.clip(0.92 * width * ratio + 2.1, 4.0, 9.0))
    else:
        height = 9.0
        width = float(np.clip((height - 2.1) / (0.92 * ratio) + 0.8, 6.5, 10.0))
    return (lo[0], hi[0]), (lo[1], hi[1]), (width, height)


def path_speed_figure(strokes: list[tuple[np.ndarray, np.ndarray]], rgbd_points: np.ndarray,
                      truth: list[np.ndarray], *, title: str) -> bytes:
    """Top view of the planned path coloured by TCP speed, with the RGB-D-only waypoints and
    the true centrelines.

    ``strokes`` holds ``(points (N, 3) m, speed (N,) m/s)`` per plan stroke; ``truth`` one
    (M, 3) polyline per true crack (empty when there is no truth). The view keeps a long
    thin crack readable (:func:`_top_view`); the colour bar and the legend sit below it.
    """
    xlim, ylim, figsize = _top_view([P[:, :2] * 1e3 for P, _ in strokes]
                                    + [line[:, :2] * 1e3 for line in truth]
                                    + [rgbd_points[:, :2] * 1e3])
    fig, ax = _subplots(figsize=figsize)
    for line in truth:
        ax.plot(line[:, 0] * 1e3, line[:, 1] * 1e3, "-", color="0.75", linewidth=6,
                solid_capstyle="round", label="true centreline" if line is truth[0] else None)
    if len(rgbd_points):
        ax.plot(rgbd_points[:, 0] * 1e3, rgbd_points[:, 1] * 1e3, "x", color="tab:red",
                markersize=3.5, label="RGB-D-only waypoints")
    speeds = np.concatenate([s[1:] for _, s in strokes]) * 1e3
    vmin, vmax = (float(speeds.min()), float(speeds.max())) if len(speeds) else (0.0, 1.0)
    if vmax - vmin < 1e-6:
        vmin, vmax = vmin - 0.5, vmax + 0.5
    scatter = None
    for k, (P, v) in enumerate(strokes):
        ax.plot(P[:, 0] * 1e3, P[:, 1] * 1e3, "-", color="0.3", linewidth=0.6,
                label="planned path" if k == 0 else None)
        scatter = ax.scatter(P[1:, 0] * 1e3, P[1:, 1] * 1e3, c=v[1:] * 1e3, cmap="viridis",
                             vmin=vmin, vmax=vmax, s=14, zorder=3)
        ax.annotate(f"stroke {k}", (P[0, 0] * 1e3, P[0, 1] * 1e3), xytext=(4, 4),
                    textcoords="offset points", fontsize=8)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xlabel("base x, mm")
    ax.set_ylabel("base y, mm")
    ax.grid(alpha=0.3)
    ax.set_title(title)
    if scatter is not None:
        fig.colorbar(scatter, ax=ax, location="bottom", shrink=0.5, aspect=40, pad=0.02,
                     label="planned TCP speed, mm/s")
    fig.legend(loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    return _png(fig)


def profile_overlay_figure(pairs: list[tuple[str, tuple, tuple]], *, title: str) -> bytes:
    """Pre-fill against post-fill laser profiles at a few points (paper Fig. 14).

    ``pairs`` holds ``(label, (x_pre, z_pre), (x_post, z_post))`` with m in the laser frame.
    """
    n = max(len(pairs), 1)
    fig, axes = _subplots(1, n, figsize=(4.2 * n, 3.4), squeeze=False)
    for ax, (label, pre, post) in zip(axes[0], pairs):
        ax.plot(pre[0] * 1e3, pre[1] * 1e3, ".", markersize=1.5, color="tab:blue",
                label="pre-fill")
        ax.plot(post[0] * 1e3, post[1] * 1e3, ".", markersize=1.5, color="tab:orange",
                label="post-fill")
        ax.set_xlim(-25, 25)
        ax.invert_yaxis()
        ax.set_xlabel("x along the line, mm")
        ax.set_title(label, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("range z, mm (up = nearer)")
    axes[0][0].legend(fontsize=8, markerscale=6)
    fig.suptitle(title)
    return _png(fig)


def filled_surface_figure(height: np.ndarray, fill: np.ndarray, extent: tuple, *,
                          title: str) -> bytes:
    """Shaded top view of the specimen after filling, and the filler thickness.

    ``height`` and ``fill`` are (rows, cols) in m on the specimen grid (rows along y);
    ``extent`` is ``(x_min, x_max, y_min, y_max)`` in m.
    """
    fig, axes = _subplots(1, 2, figsize=(15, 4.6))
    step = max(1, int(np.ceil(max(height.shape) / 1600)))   # keep the figure light
    h, f = height[::step, ::step], fill[::step, ::step]
    gy, gx = np.gradient(h)
    shade = np.clip(0.6 - 40.0 * (gx + gy), 0.0, 1.0)
    # each panel shows about 700 px of the block's length: average the images down to
    # that first (a quarter of the pixels to resample and compress), over the same extent
    shown = _step(shade.shape[1], 700)
    shade, f = _shown(shade, shown), _shown(f, shown) * np.float32(1e3)   # f in mm
    mm = [v * 1e3 for v in extent]
    axes[0].imshow(shade, cmap="gray", origin="lower", extent=mm, vmin=0, vmax=1)
    filled = np.ma.masked_where(f <= 1e-3, f)
    axes[0].imshow(filled, cmap="autumn", origin="lower", extent=mm, alpha=0.55)
    axes[0].set_title("filled specimen (shaded; filler tinted)")
    image = axes[1].imshow(filled, cmap="magma", origin="lower", extent=mm)
    fig.colorbar(image, ax=axes[1], label="filler thickness, mm")
    axes[1].set_title("filler thickness")
    for ax in axes:
        ax.set_xlabel("specimen x, mm")
        ax.set_ylabel("specimen y, mm")
    fig.suptitle(title)
    return _png(fig)


def fill_error_figure(series: list[tuple[str, np.ndarray, np.ndarray]], *, title: str) -> bytes:
    """Signed fill error along the crack: one ``(label, arc length m, eps_signed)`` per run
    (over 0: overfilled, under 0: underfilled)."""
    fig, ax = _subplots(figsize=(9, 3.6))
    for label, s, e in series:
        ax.plot(s * 1e3, e, ".-", markersize=3, linewidth=0.8, label=label)
    ax.axhline(0.0, color="black", linewidth=0.8)
    ax.set_xlabel("point along the route, mm")
    ax.set_ylabel("signed fill error (A_above - A_below) / A_pre")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    return _png(fig)


def fill_truth_figure(points: np.ndarray, status: np.ndarray, eps_signed: np.ndarray,
                      s: np.ndarray, crack: np.ndarray, block: tuple[float, float], *,
                      title: str) -> bytes:
    """The true crack coloured by what the fill left: top view of the dense stations
    (``points`` (M, 3) m, specimen frame; ``status`` 0 filled, 1 open, 2 overfilled) on the
    block's top face (``block``: its length and width, m) and the signed fill error along
    each true crack (``s`` m, ``crack`` index per station)."""
    fig, (top, along) = _subplots(1, 2, figsize=(15, 4.6),
                                  gridspec_kw={"width_ratios": [1.1, 1]})
    colours = {0: ("tab:green", "filled"), 1: ("tab:red", "open"),
               2: ("tab:blue", "overfilled")}
    for value, (colour, label) in colours.items():
        mine = status == value
        top.scatter(points[mine, 0] * 1e3, points[mine, 1] * 1e3, s=10, color=colour,
                    label=f"{label}: {int(mine.sum())} of {len(status)} stations")
    sx, sy = block[0] * 500, block[1] * 500
    top.plot([-sx, sx, sx, -sx, -sx], [-sy, -sy, sy, sy, -sy], color="0.5", linewidth=0.8)
    top.set_xlim(-sx * 1.05, sx * 1.05)
    top.set_ylim(-sy * 1.05, sy * 1.05)
    top.set_aspect("equal")
    top.set_xlabel("specimen x, mm")
    top.set_ylabel("specimen y, mm")
    # below the block, not over the crack
    top.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3,
               frameon=False)
    top.grid(alpha=0.3)
    top.set_title("the true centreline on the block, every 1 mm")
    for i in np.unique(crack):
        mine = crack == i
        along.plot(s[mine] * 1e3, eps_signed[mine], ".-", markersize=2, linewidth=0.8,
                   label=f"crack {i}")
    along.axhline(0.0, color="black", linewidth=0.8)
    along.axhline(-1.0, color="tab:red", linewidth=0.6, linestyle="--")
    along.set_xlabel("arc length along the true crack, mm")
    along.set_ylabel("signed fill error (A_above - A_below) / A_pre")
    along.grid(alpha=0.3)
    along.legend(fontsize=8)
    along.set_title("signed fill error along the true crack (-1: empty)")
    fig.suptitle(title)
    return _png(fig)
