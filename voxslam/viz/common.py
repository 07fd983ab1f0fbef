"""Shared figure helpers: interactive 3D point clouds (plotly) and trajectory views."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

__all__ = ["PALETTE", "ESTIMATE_COLORS", "subsample", "scene_layout", "style_3d", "points_figure",
           "add_trajectory_3d", "plot_trajectories_top"]

#: The colours every chapter uses for the same things (matplotlib / plotly colour names).
PALETTE = {
    "ground truth": "black",
    "estimate": "tab:blue",          # the (first) estimated trajectory; also "with loop closure"
    "odometry": "tab:orange",        # a second estimate: the odometry alone, before loop closure
    "keyframes": "tab:red",
    "loop": "tab:green",             # accepted loop edges and when they were found
    "rejected": "0.6",
    "start": "black",
    "threshold": "tab:red",          # a threshold line the text names
    "reference": "grey",             # a target / reference cloud
    "source": "crimson",
}
#: Colours of the estimates after the first, in order (distinct from ground truth and keyframes).
ESTIMATE_COLORS = ("tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:olive", "tab:cyan")

_PLOTLY = {"tab:blue": "#1f77b4", "tab:orange": "#ff7f0e", "tab:green": "#2ca02c", "tab:red": "#d62728",
           "tab:purple": "#9467bd", "tab:brown": "#8c564b", "tab:olive": "#bcbd22", "tab:cyan": "#17becf",
           "0.6": "#999999"}


def plotly_color(name: str) -> str:
    """A :data:`PALETTE` colour as plotly understands it (hex for matplotlib's ``tab:`` names)."""
    return _PLOTLY.get(name, name)


def scene_layout(frame: str = "world") -> dict:
    """Plotly ``scene`` settings of a 3D view: axis titles with units, true aspect and a fixed
    camera that shows the scene the right way up.

    ``frame="world"``: z is up (the simulator's and the map's world frame); the view looks
    from the side and above. ``frame="camera"``: the optical frame (x right, y down, z
    forward), viewed from behind the sensor with -y up, so depth goes *into* the screen
    instead of standing up as the vertical axis.
    """
    if frame == "camera":
        titles = ("x right [m]", "y down [m]", "z forward (depth) [m]")
        camera = dict(up=dict(x=0, y=-1, z=0), eye=dict(x=0.3, y=-0.9, z=-1.6), center=dict(x=0, y=0, z=0))
    elif frame == "world":
        titles = ("x [m]", "y [m]", "z up [m]")
        camera = dict(up=dict(x=0, y=0, z=1), eye=dict(x=-1.2, y=-1.5, z=1.1), center=dict(x=0, y=0, z=0))
    else:
        raise ValueError(f"frame must be 'world' or 'camera', got {frame!r}")
    return dict(aspectmode="data", camera=camera,
                xaxis_title=titles[0], yaxis_title=titles[1], zaxis_title=titles[2])


def style_3d(fig, *, frame: str = "world", title: str | None = None, height: int = 500):
    """Apply :func:`scene_layout`, a title and compact margins to a plotly 3D figure."""
    layout = dict(scene=scene_layout(frame), height=height, legend=dict(itemsizing="constant"))
    if title is not None:
        layout.update(title=title, margin=dict(l=0, r=0, t=30 if title else 0, b=0))
    fig.update_layout(**layout)
    return fig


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
                  name: str = "points", frame: str = "world"):
    """An interactive plotly 3D scatter of (N, 3) points (m), coloured by RGB or a coordinate.

    Large clouds are randomly subsampled to ``max_points`` (seeded) to keep notebooks light.
    ``frame`` ("world" or "camera") sets the axis titles and the camera (:func:`scene_layout`).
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
    return style_3d(fig, frame=frame, title=title)


def add_trajectory_3d(fig, positions: np.ndarray, name: str = "trajectory", color: str = PALETTE["ground truth"]):
    """Add a 3D polyline of (N, 3) positions (m) to a plotly figure."""
    import plotly.graph_objects as go

    p = np.asarray(positions)
    fig.add_trace(go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="lines",
                               line=dict(color=plotly_color(color), width=4), name=name))
    return fig


def plot_trajectories_top(trajectories: dict[str, np.ndarray], ax=None, *, plane: str = "xy",
                          markers: dict[str, np.ndarray] | None = None, title: str = "top view",
                          start: bool = True):
    """Matplotlib top view of several (N, 3) position arrays (m), keyed by label.

    ``markers`` maps a label to (K, 3) positions drawn as dots (e.g. keyframes). Colours
    follow :data:`PALETTE`: "ground truth" black (drawn wide and light, under the
    estimates), the estimates in :data:`ESTIMATE_COLORS` order, keyframes red; a start
    marker (open circle) sits on the first trajectory's first position.
    """
    axes = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}[plane]
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 6))
    k = 0
    for label, pos in trajectories.items():
        pos = np.asarray(pos)
        if label == "ground truth":
            ax.plot(pos[:, axes[0]], pos[:, axes[1]], label=label, lw=2.5, alpha=0.45, color=PALETTE["ground truth"],
                    zorder=1)
        else:
            ax.plot(pos[:, axes[0]], pos[:, axes[1]], label=label, lw=1.4, color=ESTIMATE_COLORS[k % len(ESTIMATE_COLORS)],
                    zorder=2)
            k += 1
    for m, (label, pos) in enumerate((markers or {}).items()):
        pos = np.asarray(pos)
        color = PALETTE["keyframes"] if m == 0 else ESTIMATE_COLORS[(k + m) % len(ESTIMATE_COLORS)]
        ax.scatter(pos[:, axes[0]], pos[:, axes[1]], s=12, label=label, zorder=3, color=color)
    first = next((np.asarray(p) for p in trajectories.values() if len(p)), None)
    if start and first is not None:
        ax.scatter(*first[0, list(axes)], marker="o", s=80, facecolor="none", edgecolor=PALETTE["start"], lw=1.5,
                   zorder=5, label="start")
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
