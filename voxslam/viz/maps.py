"""Figures of the mapping chapter (notebook 04): voxel views, slices, sweeps, comparisons.

Every function takes numpy arrays or voxslam results (``MapSlice``, ``SweepRow``,
``Agreement``) and returns a figure / axes; nothing here changes a map.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.patches import Patch

from .common import add_trajectory_3d, style_3d, subsample

__all__ = ["STATE_COLORS", "voxels_figure", "plot_slice", "plot_slices_side_by_side", "plot_sweep",
           "plot_agreement", "plot_single_ray", "plot_navigation_grid"]

#: colours of unknown / free / occupied cells (index = state + 1)
STATE_COLORS = ("#c8c8c8", "#ffffff", "#1f2a44")
_STATE_NAMES = ("unknown", "free", "occupied")


def voxels_figure(centers: np.ndarray, voxel_size: float, *, trajectory: np.ndarray | None = None,
                  max_points: int = 40000, color_by: str = "z", title: str = "", seed: int = 0):
    """Interactive plotly view of occupied voxel centres (N, 3) (m) as square markers,
    coloured by a coordinate, optionally with the camera path (K, 3)."""
    import plotly.graph_objects as go

    pts = subsample(np.asarray(centers, dtype=np.float64), max_points, seed)
    axis = {"x": 0, "y": 1, "z": 2}[color_by]
    shown = f"{len(pts)} of {len(centers)}" if len(pts) < len(centers) else f"{len(pts)}"
    fig = go.Figure(go.Scatter3d(
        x=pts[:, 0], y=pts[:, 1], z=pts[:, 2], mode="markers", name=f"occupied voxels ({shown})",
        marker=dict(size=2.2, symbol="square", color=pts[:, axis], colorscale="Viridis",
                    colorbar=dict(title=f"{color_by} [m]", thickness=12))))
    if trajectory is not None and len(trajectory):
        add_trajectory_3d(fig, np.asarray(trajectory), name="camera (ground truth)")
    style_3d(fig, frame="world", title=title or f"occupied voxels, {voxel_size * 100:g} cm", height=550)
    fig.update_layout(margin=dict(l=0, r=0, t=40, b=0), legend=dict(x=0, y=1, itemsizing="constant"))
    return fig


def _state_cmap():
    return ListedColormap(STATE_COLORS), BoundaryNorm([-0.5, 0.5, 1.5, 2.5], 3)


def plot_slice(map_slice, ax=None, *, title: str | None = None, path_xy: np.ndarray | None = None,
               legend: bool = True):
    """Draw a :class:`~voxslam.mapping.voxelmap.MapSlice` (unknown grey, free white, occupied dark),
    optionally with a path (K, 2) in the slice plane (m)."""
    if ax is None:
        rows, cols = map_slice.states.shape if map_slice.states.size else (1, 1)
        _, ax = plt.subplots(figsize=(min(11.0, 3.0 + 6.0 * cols / max(rows, 1)), 6.5))
    cmap, norm = _state_cmap()
    if map_slice.states.size:
        ax.imshow(map_slice.states + 1, origin="lower", extent=map_slice.extent, cmap=cmap, norm=norm,
                  interpolation="nearest")
    else:
        ax.text(0.5, 0.5, "no observed cells in this layer", ha="center", va="center", transform=ax.transAxes)
    if path_xy is not None and len(path_xy):
        p = np.asarray(path_xy)
        ax.plot(p[:, 0], p[:, 1], color="tab:red", lw=1.2, label="camera")
    a0, a1 = map_slice.axes
    ax.set_xlabel(f"{a0} [m]")
    ax.set_ylabel(f"{a1} [m]")
    ax.set_aspect("equal")
    normal = ({"x", "y", "z"} - set(map_slice.axes)).pop()
    ax.set_title(title if title is not None else f"slice {normal} = {map_slice.height:.2f} m")
    if legend:
        handles = [Patch(facecolor=c, edgecolor="0.5", label=n) for c, n in zip(STATE_COLORS, _STATE_NAMES)]
        if path_xy is not None and len(path_xy):
            handles.append(plt.Line2D([], [], color="tab:red", label="camera"))
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return ax


def plot_slices_side_by_side(slices: dict, *, difference: bool = True, figsize=None):
    """Slices of several maps (same layer and extent, e.g. via ``slice_from_cells(like=...)``)
    next to each other; with two maps and ``difference`` a third panel marks the cells
    whose state differs (red)."""
    names = list(slices)
    n = len(names) + (1 if difference and len(names) == 2 else 0)
    first = slices[names[0]]
    left, right, bottom, top = first.extent if first.states.size else (0.0, 1.0, 0.0, 1.0)
    aspect = (top - bottom) / max(right - left, 1e-9)        # panel height / width of the slice
    width = 5.0
    # the figure's height follows the slice's aspect, so no empty band is left under wide slices
    fig, axes = plt.subplots(1, n, figsize=figsize or (width * n, width * aspect + 1.3), squeeze=False,
                             layout="constrained")
    for ax, name in zip(axes[0], names):
        plot_slice(slices[name], ax, title=name, legend=False)
    if n > len(names):
        a, b = (slices[k] for k in names)
        if a.states.shape != b.states.shape:
            raise ValueError("slices must have the same shape for a difference image")
        differ = a.states != b.states
        ax = axes[0][-1]
        cmap, norm = _state_cmap()
        ax.imshow(a.states + 1, origin="lower", extent=a.extent, cmap=cmap, norm=norm, interpolation="nearest",
                  alpha=0.3)
        # the differing cells as markers (a single 5 cm cell is invisible as one pixel of an image)
        rows, cols = np.nonzero(differ)
        if len(rows):
            x0, x1, y0, y1 = a.extent
            xs = x0 + (cols + 0.5) * (x1 - x0) / differ.shape[1]
            ys = y0 + (rows + 0.5) * (y1 - y0) / differ.shape[0]
            ax.scatter(xs, ys, s=12, marker="s", color="red", lw=0)
        else:
            ax.text(0.5, 0.5, f"no cell differs:\nall {differ.size:,} cells of the layer agree", ha="center",
                    va="center", transform=ax.transAxes, fontsize=10,
                    bbox=dict(facecolor="white", edgecolor="0.5", alpha=0.9))
        ax.set_xlim(a.extent[0], a.extent[1])
        ax.set_ylim(a.extent[2], a.extent[3])
        ax.set_aspect("equal")
        ax.set_title(f"differences: {int(differ.sum())} of {differ.size:,} cells")
        ax.set_xlabel(f"{a.axes[0]} [m]")

    handles = [Patch(facecolor=c, edgecolor="0.5", label=n) for c, n in zip(STATE_COLORS, _STATE_NAMES)]
    if n > len(names):
        handles.append(Patch(facecolor="red", label="different state"))
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8, frameon=False)
    return fig


def plot_sweep(rows, *, octomap: dict | None = None, figsize=(11, 4)):
    """Cell counts and memory versus voxel size from ``mapping.sweep_voxel_sizes`` rows.

    ``octomap`` optionally maps a voxel size to OctoMap's memory in bytes (drawn dashed).
    """
    v = np.array([r.voxel_size for r in rows]) * 100
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=figsize)
    ax1.loglog(v, [r.occupied for r in rows], "o-", label="occupied")
    ax1.loglog(v, [r.free for r in rows], "s-", label="free")
    ax1.set_xlabel("voxel size [cm]")
    ax1.set_ylabel("cells")
    ax1.set_title("cell counts")
    ax2.loglog(v, [r.memory_bytes / 1e6 for r in rows], "o-", color="tab:purple", label="voxslam, allocated")
    if all(getattr(r, "used_bytes", None) for r in rows):
        ax2.loglog(v, [r.used_bytes / 1e6 for r in rows], "o:", color="tab:purple", alpha=0.6,
                   label="voxslam, blocks in use")
    if octomap:
        ov = sorted(octomap)
        ax2.loglog(np.array(ov) * 100, [octomap[k] / 1e6 for k in ov], "s--", color="tab:gray",
                   label="OctoMap (memoryUsage)")
    ax2.set_xlabel("voxel size [cm]")
    ax2.set_ylabel("memory [MB]")
    ax2.set_title("memory")
    for ax in (ax1, ax2):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_xticks(v)
        ax.set_xticklabels([f"{x:g}" for x in v])
        ax.minorticks_off()
    fig.tight_layout()
    return fig


def plot_agreement(agreement, ax=None, *, names=("voxslam", "OctoMap")):
    """Confusion matrix of a :class:`~voxslam.mapping.voxelmap.compare.Agreement` (cell counts)."""
    if ax is None:
        _, ax = plt.subplots(figsize=(4.2, 3.8))
    order = ("occupied", "free", "unknown")
    m = np.asarray(agreement.confusion, dtype=float)
    ax.imshow(np.log10(m + 1), cmap="Blues")
    for i in range(3):
        for j in range(3):
            ax.text(j, i, f"{int(m[i, j])}", ha="center", va="center", fontsize=9,
                    color="white" if m[i, j] > m.max() / 10 else "black")
    ax.set_xticks(range(3), order)
    ax.set_yticks(range(3), order)
    ax.set_xlabel(names[1])
    ax.set_ylabel(names[0])
    ax.set_title(f"agreement {100 * agreement.agreement:.2f}% of {agreement.cells} cells")
    return ax


def plot_single_ray(map_slice, origin_xy, end_xy, ax=None, *, title: str = "one ray"):
    """A slice of a map holding one ray, with the ray drawn on top and the cell grid."""
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 5))
    plot_slice(map_slice, ax, title=title)
    left, right, bottom, top = map_slice.extent
    v = map_slice.voxel_size
    for x in np.arange(left, right + v / 2, v):
        ax.axvline(x, color="0.75", lw=0.5)
    for y in np.arange(bottom, top + v / 2, v):
        ax.axhline(y, color="0.75", lw=0.5)
    ax.plot([origin_xy[0], end_xy[0]], [origin_xy[1], end_xy[1]], color="tab:red", lw=1.5)
    ax.plot(*origin_xy, "o", color="tab:red", ms=5)
    ax.plot(*end_xy, "x", color="tab:red", ms=8, mew=2)
    return ax


def plot_navigation_grid(grid, ax=None, *, paths: dict[str, np.ndarray] | None = None,
                         title: str = "navigation grid"):
    """Draw an :class:`~voxslam.mapping.navgrid.OccupancyGrid2D` in its grid frame (x, y in m;
    unknown grey, free white, occupied dark), with camera paths given as (K, 3) positions in
    the frame the grid is placed in (``grid.map_T_grid``'s frame), projected on the floor."""
    if ax is None:
        _, ax = plt.subplots(figsize=(8, 6.5))
    cmap, norm = _state_cmap()
    states = np.where(grid.data < 0, 0, np.where(grid.data >= 50, 2, 1))
    x0, y0 = grid.origin_xy
    extent = (x0, x0 + grid.width * grid.resolution, y0, y0 + grid.height * grid.resolution)
    ax.imshow(states, origin="lower", extent=extent, cmap=cmap, norm=norm, interpolation="nearest")
    handles = [Patch(facecolor=c, edgecolor="0.5", label=n) for c, n in zip(STATE_COLORS, _STATE_NAMES)]
    grid_T_frame = np.linalg.inv(grid.map_T_grid)
    for k, (label, positions) in enumerate((paths or {}).items()):
        local = np.asarray(positions) @ grid_T_frame[:3, :3].T + grid_T_frame[:3, 3]
        (line,) = ax.plot(local[:, 0], local[:, 1], lw=1.2, color=("tab:red", "tab:blue", "tab:green")[k % 3],
                          label=label)
        handles.append(line)
    ax.set_xlabel("grid x [m]")
    ax.set_ylabel("grid y [m]")
    ax.set_aspect("equal")
    ax.set_title(f"{title} ({grid.resolution:.2f} m cells, obstacles {grid.min_height:.2f}-{grid.max_height:.2f} m "
                 "above the floor)")
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return ax
