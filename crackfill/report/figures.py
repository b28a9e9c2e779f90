"""Figures as PNG bytes (matplotlib, no display needed)."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["simulation_figure"]


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    return buffer.getvalue()


def simulation_figure(rgb: np.ndarray, depth: np.ndarray, profile_x: np.ndarray,
                      profile_z: np.ndarray, *, title: str) -> bytes:
    """The simulated camera frame, its depth (holes in black) and one laser profile."""
    fig, axes = plt.subplots(1, 3, figsize=(17, 3.8), layout="constrained",
                             gridspec_kw={"width_ratios": [1, 1.1, 0.9]})
    axes[0].imshow(rgb)
    axes[0].set_title("colour (1920x1080)")
    shown = np.where(depth > 0, depth * 1e3, np.nan)
    cmap = plt.get_cmap("viridis").with_extremes(bad="black")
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
