"""Shared figure helpers: interactive 3D point clouds (plotly) and trajectory views."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

__all__ = ["subsample", "points_figure", "add_trajectory_3d", "plot_trajectories_top"]


def subsample(points: np.ndarray, max_points: int, seed: int = 0, *extra: np.ndarray | None):
    """Random subset of at most ``max_points`` rows (same rows of every ``extra`` array)."""
    n = len(points)
    if n <= max_points:
        return (points, *extra) if extra else points
    idx = np.sort(np.random.default_rng(seed).choice(n, size=max_points, replace=False))
    out = [points[idx]] + [None if e is None else e[idx] for e in extra]
    return tuple(out) if extra else out[0]


def points_figure(points: np.ndarray, colors: np.ndarray | None = None, *, max_points: int = 30000,
                  size: float = 1.5, title: str = "", color_by: str = "z", seed: int = 0, fig=None,
                  name: str = "points"):
    """An interactive plotly 3D scatter of (N, 3) points (m), coloured by RGB or a coordinate.

    Large clouds are randomly subsampled to ``max_points`` (seeded) to keep notebooks light.
    """
    import plotly.graph_objects as go

    pts, cols = subsample(np.asarray(points), max_points, seed, colors)
    if cols is not None:
        rgb = (np.clip(cols, 0, 1) * 255).astype(int)
        marker = dict(size=size, color=[f"rgb({r},{g},{b})" for r, g, b in rgb])
    else:
        axis = {"x": 0, "y": 1, "z": 2}[color_by]
        marker = dict(size=size, color=pts[:, axis], colorscale="Viridis", showscale=False)
    fig = fig or go.Figure()
    fig.add_trace(go.Scatter3d(x=pts[:, 0], y=pts[:, 1], z=pts[:, 2], mode="markers", marker=marker, name=name))
    fig.update_layout(title=title, scene=dict(aspectmode="data"), margin=dict(l=0, r=0, t=30 if title else 0, b=0),
                      height=500)
    return fig


def add_trajectory_3d(fig, positions: np.ndarray, name: str = "trajectory", color: str = "red"):
    """Add a 3D polyline of (N, 3) positions (m) to a plotly figure."""
    import plotly.graph_objects as go

    p = np.asarray(positions)
    fig.add_trace(go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="lines", line=dict(color=color, width=4),
                               name=name))
    return fig


def plot_trajectories_top(trajectories: dict[str, np.ndarray], ax=None, *, plane: str = "xy",
                          markers: dict[str, np.ndarray] | None = None, title: str = "top view"):
    """Matplotlib top view of several (N, 3) position arrays (m), keyed by label.

    ``markers`` maps a label to (K, 3) positions drawn as dots (e.g. keyframes).
    """
    axes = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}[plane]
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 6))
    for label, pos in trajectories.items():
        pos = np.asarray(pos)
        ax.plot(pos[:, axes[0]], pos[:, axes[1]], label=label, lw=1.5)
    for label, pos in (markers or {}).items():
        pos = np.asarray(pos)
        ax.scatter(pos[:, axes[0]], pos[:, axes[1]], s=12, label=label, zorder=3)
    return finish_top_view(ax, plane, title)


def finish_top_view(ax, plane: str, title: str):
    """Axis labels (m) of ``plane``, equal aspect, grid, legend and title of a top view."""
    ax.set_xlabel(f"{plane[0]} [m]")
    ax.set_ylabel(f"{plane[1]} [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    return ax
