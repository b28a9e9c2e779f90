"""Figures as PNG bytes (matplotlib, no display needed).

Figures are made with matplotlib's object API (:class:`~matplotlib.figure.Figure` drawn by the
Agg canvas), not pyplot: no backend to choose, no figure manager, and 0.1-0.2 s less to
import.
"""

from __future__ import annotations

import io

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy import ndimage as ndi

__all__ = ["simulation_figure", "detection_figure", "calibration_figure",
           "segmentation_figure"]

_DPI = 110


def _figure(**kwargs) -> Figure:
    """A figure on its own Agg canvas at the saving resolution (``kwargs``:
    :class:`~matplotlib.figure.Figure`'s)."""
    fig = Figure(dpi=_DPI, **kwargs)
    FigureCanvasAgg(fig)
    return fig


def _subplots(*args, figsize, layout="constrained", gridspec_kw=None, **kwargs):
    """``(figure, axes)`` as ``pyplot.subplots`` gives them."""
    fig = _figure(figsize=figsize, layout=layout)
    return fig, fig.subplots(*args, gridspec_kw=gridspec_kw, **kwargs)


def _png(fig, *, compress_level: int = 6) -> bytes:
    """The figure as PNG bytes. The layout engine runs once, here, then leaves the figure:
    saving a figure with one would lay it out twice (a dry drawing first, then the drawing),
    a third of the time of most of these figures. ``compress_level`` (zlib, 0-9): 1 for a
    figure that is mostly a photograph, which compresses little and slowly at 6 (the
    detection figure: 0.46 s and 890 kB at 6, 0.10 s and 1,080 kB at 1)."""
    engine = fig.get_layout_engine()
    if engine is not None:
        engine.execute(fig)                 # at fig.dpi, the saving resolution (_figure)
        fig.set_layout_engine(None)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=_DPI, pil_kwargs={"compress_level": compress_level})
    return buffer.getvalue()


def _shown(image: np.ndarray, step: int) -> np.ndarray:
    """``image`` (H, W[, C]) averaged over ``step`` x ``step`` blocks (the rows and columns
    past the last whole block dropped): about the pixels a figure shows of a large frame, so
    matplotlib resamples and compresses a quarter of them (float32)."""
    if step <= 1:
        return np.asarray(image, dtype=np.float32)
    rows, cols = image.shape[0] // step, image.shape[1] // step
    total = np.zeros((rows, cols) + image.shape[2:], dtype=np.float32)
    for i in range(step):               # step^2 strided sums: faster than a mean over axes
        for j in range(step):
            total += image[i:rows * step:step, j:cols * step:step]
    return total / np.float32(step * step)


def _step(width: int, shown: int) -> int:
    """The block size :func:`_shown` uses for an image ``width`` px wide shown about
    ``shown`` px wide (the next smaller whole factor: never fewer pixels than shown)."""
    return max(1, int(width // shown))


def simulation_figure(rgb: np.ndarray, depth: np.ndarray, profile_x: np.ndarray,
                      profile_z: np.ndarray, *, title: str) -> bytes:
    """The simulated camera frame, its depth (holes in black) and one laser profile."""
    fig, axes = _subplots(1, 3, figsize=(17, 3.8), gridspec_kw={"width_ratios": [1, 1.1, 0.9]})
    axes[0].imshow(rgb)
    axes[0].set_title("colour (1920x1080)")
    shown = np.where(depth > 0, depth * 1e3, np.nan)
    cmap = colormaps["viridis"].with_extremes(bad="black")
    image = axes[1].imshow(shown, cmap=cmap)
    axes[1].set_title("aligned depth, mm (black: no measurement)")
    fig.colorbar(image, ax=axes[1], fraction=0.04, pad=0.02)
    for ax in axes[:2]:
        ax.set_xticks([])
        ax.set_yticks([])
    axes[2].plot(profile_x * 1e3, profile_z * 1e3, ".", markersize=1.5)
    axes[2].invert_yaxis()
    axes[2].set_xlabel("x along the laser line, mm")
    axes[2].set_ylabel("range z, mm (up = nearer)")
    axes[2].set_title(f"laser profile across the crack ({np.isfinite(profile_z).sum()} points)")
    axes[2].grid(alpha=0.3)
    fig.suptitle(title)
    return _png(fig)


def segmentation_figure(panels: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]], *,
                        title: str, tolerance_px: float = 2.0) -> bytes:
    """Predicted against true crack pixels, one panel per image: ``(name, rgb, pred, true)``.

    Green: predicted within ``tolerance_px`` of a true pixel; red: predicted, far from any true
    pixel (false positive); blue: true, far from any prediction (missed).
    """

    cols = min(3, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = _subplots(rows, cols, figsize=(5.2 * cols, 3.9 * rows), squeeze=False)
    for ax in axes.flat:
        ax.set_axis_off()
    for ax, (name, rgb, pred, true) in zip(axes.flat, panels):
        near_true = ndi.distance_transform_edt(~true) <= tolerance_px if true.any() else \
            np.zeros_like(true)
        near_pred = ndi.distance_transform_edt(~pred) <= tolerance_px if pred.any() else \
            np.zeros_like(pred)
        shown = rgb.astype(float) / 255.0 * 0.6
        shown[pred & near_true] = (0.1, 0.9, 0.2)
        shown[pred & ~near_true] = (1.0, 0.15, 0.1)
        shown[true & ~near_pred] = (0.2, 0.4, 1.0)
        ax.imshow(shown)
        ax.set_title(name, fontsize=9)
    fig.suptitle(f"{title}\ngreen: found (within {tolerance_px:g} px), red: false crack, "
                 f"blue: missed")
    return _png(fig)


def detection_figure(rgb: np.ndarray, mask: np.ndarray, graph_image, waypoints_rc: list,
                     labels: list[str], *, title: str) -> bytes:
    """Segmentation overlay and the centreline graph with its waypoints (paper Fig. 4-5).

    ``waypoints_rc`` holds one (N, 2) array of (row, col) per branch, ``labels`` one text per
    component.
    """
    fig, axes = _subplots(1, 2, figsize=(16, 4.8))
    # each panel shows the frame about 780 px wide: average it down first (same look, a
    # quarter of the pixels to resample and compress); drawn over the frame's pixel grid
    step = _step(rgb.shape[1], 780)
    colour = _shown(rgb, step) / np.float32(255.0)
    share = _shown(mask, step)[..., None]            # crack pixels in each block
    tint = np.array([1.0, 0.15, 0.1], dtype=np.float32)
    overlay = np.clip(colour * (1.0 - 0.55 * share) + 0.55 * tint * share, 0.0, 1.0)
    extent = (-0.5, colour.shape[1] * step - 0.5, colour.shape[0] * step - 0.5, -0.5)
    axes[0].imshow(overlay, extent=extent)
    axes[0].set_title(f"segmentation ({int(mask.sum())} crack pixels)")
    axes[1].imshow(np.clip(0.55 * colour + 0.45, 0.0, 1.0), extent=extent)   # faded on white
    colours = colormaps["tab10"]
    for branch, cid, rc in zip(graph_image.branches, graph_image.component, waypoints_rc):
        colour = colours(int(cid) % 10)
        axes[1].plot(branch.path[:, 1], branch.path[:, 0], "-", color=colour, linewidth=1.2)
        axes[1].plot(rc[:, 1], rc[:, 0], "o", color=colour, markersize=2.5)
    nodes = graph_image.nodes
    if len(nodes):
        axes[1].plot(nodes[:, 1], nodes[:, 0], "s", color="black", markersize=4,
                     markerfacecolor="none")
    for cid, text in enumerate(labels):
        idx = np.flatnonzero(graph_image.component == cid)
        if len(idx):
            start = graph_image.branches[idx[0]].path[0]
            axes[1].annotate(text, (start[1], start[0]), xytext=(4, -8),
                             textcoords="offset points", color=colours(cid % 10), fontsize=9,
                             weight="bold")
    axes[1].set_title("centreline graph, nodes (squares) and waypoints")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(title)
    return _png(fig, compress_level=1)


def calibration_figure(model, alternative=None, *, title: str | None = None) -> bytes:
    """Extrusion calibration like the paper's Fig. 12: mean bead area +- std per speed, the
    fitted curve (and the other model's, dashed), and the residuals of each below.

    ``model`` (and ``alternative``) are :class:`crackfill.extrusion.ExtrusionModel` s; the
    points are ``model.rows``.
    """
    rows = model.rows
    v = np.array([r.speed for r in rows]) * 1e3
    mean = np.array([r.area_mean for r in rows]) * 1e6
    std = np.array([r.area_std for r in rows]) * 1e6
    fig, (top, bottom) = _subplots(2, 1, figsize=(7.5, 6.5), sharex=True,
                                   gridspec_kw={"height_ratios": [3, 1.3]})
    top.errorbar(v, mean, yerr=std, fmt="o", color="black", capsize=4, markersize=5,
                 label="measured (mean +- std)", zorder=3)
    lo, hi = model.v_min * 1e3, model.v_max * 1e3
    grid = np.linspace(lo - 0.08 * (hi - lo), hi + 0.08 * (hi - lo), 200)
    grid = grid[grid > 0]
    styles = [(model, "-", "tab:blue", "chosen")]
    if alternative is not None:
        styles.append((alternative, "--", "tab:orange", "alternative"))
    for m, line, colour, role in styles:
        top.plot(grid, m.area(grid * 1e-3) * 1e6, line, color=colour,
                 label=f"{role}: {m.describe().split(', calibrated')[0]}")
        residual = mean - m.area(v * 1e-3) * 1e6
        bottom.plot(v, residual, line + "o", color=colour, markersize=4,
                    label=f"{m.kind}: RMS {m.residual_rms * 1e6:.2f} mm^2")
    bottom.axhline(0.0, color="grey", linewidth=0.8)
    top.set_ylabel("bead cross-section, mm^2")
    top.grid(alpha=0.3)
    top.legend(fontsize=8)
    bottom.set_xlabel("robot speed, mm/s")
    bottom.set_ylabel("residual, mm^2")
    bottom.grid(alpha=0.3)
    bottom.legend(fontsize=8)
    top.set_title(title or f"extrusion calibration ({len(rows)} speeds)")
    return _png(fig)
