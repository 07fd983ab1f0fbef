"""Figures of the noise chapter (thesis 4.1.2): before/after views, displacement histograms,
fraction of points touched, and the depth-dependent sensor model."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .common import PALETTE, style_3d, subsample

__all__ = [
    "before_after_figure",
    "plot_displacement_histograms",
    "plot_fraction_touched",
    "plot_sensor_model",
]


def before_after_figure(points: np.ndarray, noisy: np.ndarray, touched: np.ndarray, *,
                        max_points: int = 20000, seed: int = 0, title: str = "", frame: str = "camera"):
    """Plotly 3D view of a cloud (grey) and its noisy version's moved points (red).

    Args:
        points, noisy: (N, 3) row-aligned clouds (m, same frame).
        touched: (N,) bool, the points the noise moved.
        frame: the clouds' frame, "camera" (optical: x right, y down, z forward) or "world";
            sets the axis titles and the camera (:func:`voxslam.viz.common.scene_layout`).
    """
    import plotly.graph_objects as go

    pts, moved, mask = subsample(np.asarray(points), max_points, seed, np.asarray(noisy), np.asarray(touched))
    fig = go.Figure()
    fig.add_trace(go.Scatter3d(x=pts[:, 0], y=pts[:, 1], z=pts[:, 2], mode="markers", name="original",
                               marker=dict(size=1.2, color="lightgrey")))
    m = moved[mask]
    fig.add_trace(go.Scatter3d(x=m[:, 0], y=m[:, 1], z=m[:, 2], mode="markers", name="perturbed (noisy)",
                               marker=dict(size=1.5, color="crimson")))
    return style_3d(fig, frame=frame, title=title or f"{mask.sum()} of {len(mask)} shown points perturbed", height=480)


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
        ax.grid(alpha=0.3)
    top = max(ax.get_ylim()[1] for ax in axes)
    for ax in axes:  # headroom: the legend sits above the peak, not on it
        ax.set_ylim(0, 1.6 * top)
        ax.legend(fontsize=7, loc="upper center")
    axes[0].set_ylabel("density [1/mm]")
    axes[1].set_title(title)
    return axes


def plot_fraction_touched(probabilities: np.ndarray, fractions: np.ndarray, axes=None, *, n_points: int,
                          per_frame: np.ndarray | None = None, per_frame_points: np.ndarray | None = None,
                          p_chosen: float | None = None):
    """How far the fraction of points perturbed lies from the mask probability p, against
    the binomial spread it should have.

    Plotted as fraction = p the check is the line y = x and hides everything; so the left
    panel shows the deviation (measured fraction − p, in percentage points) on one frame of
    ``n_points`` points for each p, inside the band ±2 sqrt(p (1 − p) / n); the right panel
    shows ``per_frame`` fractions at ``p_chosen`` frame by frame (``per_frame_points``:
    points of each frame, for each frame's own ±2σ band). Returns the two axes.
    """
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(11, 3.6), gridspec_kw={"width_ratios": [1, 1.3]})
    p = np.asarray(probabilities, dtype=float)
    dev = 100 * (np.asarray(fractions, dtype=float) - p)
    grid = np.linspace(0, 1, 201)
    band = 100 * 2 * np.sqrt(grid * (1 - grid) / max(int(n_points), 1))
    ax = axes[0]
    ax.fill_between(grid, -band, band, color=PALETTE["reference"], alpha=0.25, lw=0,
                    label=f"binomial ±2σ, n = {int(n_points):,} points")
    ax.axhline(0, color="k", lw=0.8, ls=":")
    ax.plot(p, dev, "o-", ms=4, color=PALETTE["estimate"], label="measured on the frame")
    ax.set_xlabel("mask probability p")
    ax.set_ylabel("fraction − p [percentage points]")
    ax.set_xlim(0, 1)
    lim = max(np.abs(dev).max() if len(dev) else 0.0, band.max()) * 1.4 or 0.1
    ax.set_ylim(-lim, lim)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title("one frame, every p")
    ax = axes[1]
    if per_frame is not None and p_chosen is not None and len(per_frame):
        f = np.asarray(per_frame, dtype=float)
        k = np.arange(len(f))
        if per_frame_points is not None:
            s = 100 * 2 * np.sqrt(p_chosen * (1 - p_chosen) / np.maximum(np.asarray(per_frame_points, float), 1))
            ax.fill_between(k, 100 * p_chosen - s, 100 * p_chosen + s, color=PALETTE["reference"], alpha=0.25, lw=0,
                            step="mid", label="binomial ±2σ of each frame")
        ax.axhline(100 * p_chosen, color="k", lw=0.8, ls=":", label=f"p = {p_chosen:g}")
        ax.plot(k, 100 * f, "o", ms=4, color=PALETTE["odometry"],
                label=f"{len(f)} frames: mean {100 * f.mean():.2f} %, std {100 * f.std():.2f} pp")
        ax.set_xlabel("frame (each drawn with its own seed: [seed, frame index])")
        ax.set_ylabel("points perturbed [%]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
        lo, hi = ax.get_ylim()
        ax.set_ylim(lo, hi + 0.6 * (hi - lo))  # room for the legend above the dots
        ax.set_title(f"every frame, p = {p_chosen:g}")
    else:
        ax.set_visible(False)
    return axes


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
