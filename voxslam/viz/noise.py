"""Figures of the noise chapter (thesis 4.1.2): before/after views, displacement histograms,
fraction of points touched, and the depth-dependent sensor model."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .common import subsample

__all__ = [
    "before_after_figure",
    "plot_displacement_histograms",
    "plot_fraction_touched",
    "plot_sensor_model",
]


def before_after_figure(points: np.ndarray, noisy: np.ndarray, touched: np.ndarray, *,
                        max_points: int = 20000, seed: int = 0, title: str = ""):
    """Plotly 3D view of a cloud (grey) and its noisy version's moved points (red).

    Args:
        points, noisy: (N, 3) row-aligned clouds (m, same frame).
        touched: (N,) bool, the points the noise moved.
    """
    import plotly.graph_objects as go

    pts, moved, mask = subsample(np.asarray(points), max_points, seed, np.asarray(noisy), np.asarray(touched))
    fig = go.Figure()
    fig.add_trace(go.Scatter3d(x=pts[:, 0], y=pts[:, 1], z=pts[:, 2], mode="markers", name="original",
                               marker=dict(size=1.2, color="lightgrey")))
    m = moved[mask]
    fig.add_trace(go.Scatter3d(x=m[:, 0], y=m[:, 1], z=m[:, 2], mode="markers", name="perturbed (noisy)",
                               marker=dict(size=1.5, color="crimson")))
    fig.update_layout(title=title or f"{mask.sum()} of {len(mask)} shown points perturbed",
                      scene=dict(aspectmode="data"), margin=dict(l=0, r=0, t=30, b=0), height=480,
                      legend=dict(itemsizing="constant"))
    return fig


def plot_displacement_histograms(displacement: np.ndarray, mean: float | None = None, std: float | None = None,
                                 axes=None, bins: int = 60, title: str = "per-axis displacement"):
    """Matplotlib histograms of (K, 3) displacements (m) per axis, with the N(mean, std^2)
    density overlaid when given. Returns the three axes."""
    d = np.asarray(displacement, dtype=np.float64).reshape(-1, 3)
    if axes is None:
        _, axes = plt.subplots(1, 3, figsize=(12, 3.2), sharey=True)
    span = 4 * std if std else (np.abs(d).max() if len(d) else 0.01) or 0.01
    centre = mean or 0.0
    edges = np.linspace(centre - span, centre + span, bins + 1)
    for k, (ax, name) in enumerate(zip(axes, "xyz")):
        if len(d):
            ax.hist(d[:, k] * 1000, bins=edges * 1000, density=True, alpha=0.7, color=f"C{k}",
                    label=f"measured: mean {d[:, k].mean() * 1000:.2f}, std {d[:, k].std() * 1000:.2f} mm")
        if std:
            x = np.linspace(edges[0], edges[-1], 400)
            pdf = np.exp(-0.5 * ((x - centre) / std) ** 2) / (std * np.sqrt(2 * np.pi))
            ax.plot(x * 1000, pdf / 1000, "k--", lw=1, label=f"N({centre * 1000:.1f}, {std * 1000:.1f}$^2$) mm")
        ax.set_xlabel(f"d{name} [mm]")
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("density [1/mm]")
    axes[1].set_title(title)
    return axes


def plot_fraction_touched(probabilities: np.ndarray, fractions: np.ndarray, ax=None, *,
                          per_frame: np.ndarray | None = None, p_chosen: float | None = None):
    """Fraction of points perturbed versus the mask probability p (should lie on y = p).

    ``per_frame`` (optional) adds the fractions measured on several frames at ``p_chosen``.
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(4.5, 4))
    p = np.asarray(probabilities)
    ax.plot([0, 1], [0, 1], "k:", lw=1, label="expected: fraction = p")
    ax.plot(p, fractions, "o-", ms=4, label="measured on the frame")
    if per_frame is not None and p_chosen is not None:
        ax.scatter(np.full(len(per_frame), p_chosen), per_frame, s=10, color="C3", zorder=3,
                   label=f"{len(per_frame)} frames at p = {p_chosen:g}")
    ax.set_xlabel("mask probability p")
    ax.set_ylabel("fraction of points perturbed")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def plot_sensor_model(depth: np.ndarray, depth_change: np.ndarray, sigma, ax=None, *, max_points: int = 20000,
                      seed: int = 0):
    """Sensor-model noise: depth change (m) of each point versus its depth (m), with the
    model's +-sigma(z) and +-3 sigma(z) envelopes (``sigma``: callable depth -> std)."""
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4))
    z, dz = subsample(np.asarray(depth), max_points, seed, np.asarray(depth_change))
    ax.scatter(z, dz * 1000, s=1, alpha=0.3, color="C0", label="points")
    if len(z):
        grid = np.linspace(max(z.min(), 0.05), z.max(), 200)
        s = np.asarray(sigma(grid)) * 1000
        for k, style in ((1, "-"), (3, "--")):
            ax.plot(grid, k * s, "k" + style, lw=1, label=f"$\\pm{k}\\sigma(z)$" if k else None)
            ax.plot(grid, -k * s, "k" + style, lw=1)
    ax.set_xlabel("depth z [m]")
    ax.set_ylabel("depth change along the ray [mm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    return ax
