"""Figures and tables of the data chapter (``notebooks/01_data.ipynb``).

Everything here takes frames, trajectories or the dicts the datasets return and gives
back a pandas table, a matplotlib ``Axes`` or a plotly ``Figure``; nothing here reads files.
Conventions: points are in the camera's optical frame (x right, y down, z forward, so
``z`` is the depth), poses are ``world_T_sensor``, distances in metres, times in seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ..core import se3
from ..core.frame import Frame
from ..core.trajectory import Trajectory
from .common import PALETTE, add_trajectory_3d, plot_trajectories_top, points_figure, style_3d, subsample

__all__ = [
    "FrameStats",
    "frame_statistics",
    "frame_stats_table",
    "pairing_table",
    "pairing_cost_table",
    "topic_table",
    "top_view_plane",
    "plot_points_per_frame",
    "plot_depth_histogram",
    "plot_pairing_offsets",
    "plot_gt_top_view",
    "plot_motion_profile",
    "depth_image",
    "plot_depth_image",
    "trajectory_figure",
    "frame_figure",
    "overlay_figure",
    "frustum_lines",
]

#: Default depth-histogram bins: 0 .. 6 m in 5 cm steps.
DEPTH_BINS = np.arange(0.0, 6.0 + 1e-9, 0.05)


@dataclass
class FrameStats:
    """Per-frame numbers of a stream of frames (one entry per frame, in stream order).

    Attributes:
        index, stamps: frame index and stamp (s).
        counts: number of valid points.
        depth_min, depth_median, depth_max: of the points' z (m); NaN for empty frames.
        offsets: pose pairing offset (s) from ``Frame.meta['offset_s']``; NaN if unknown.
        has_gt: whether the frame has a ground-truth pose.
        image_points: pixels of the organized source (H * W), 0 if unorganized.
        hist_edges, hist_counts: depth histogram over all frames (bin edges in m, point
            counts; points outside the edges are not counted).
    """

    index: np.ndarray
    stamps: np.ndarray
    counts: np.ndarray
    depth_min: np.ndarray
    depth_median: np.ndarray
    depth_max: np.ndarray
    offsets: np.ndarray
    has_gt: np.ndarray
    image_points: np.ndarray
    hist_edges: np.ndarray
    hist_counts: np.ndarray

    def __len__(self) -> int:
        return len(self.index)


def frame_statistics(frames: Iterable[Frame], *, max_frames: int | None = None,
                     bins: np.ndarray = DEPTH_BINS) -> FrameStats:
    """Stream ``frames`` once (at most ``max_frames``) and collect :class:`FrameStats`.

    Only per-frame numbers and a fixed-bin histogram are kept, so memory stays constant.
    """
    bins = np.asarray(bins, dtype=np.float64)
    hist = np.zeros(len(bins) - 1, dtype=np.int64)
    rows: list[tuple] = []
    for k, frame in enumerate(frames):
        if max_frames is not None and k >= max_frames:
            break
        z = frame.points[:, 2]
        if len(z):
            lo, med, hi = float(z.min()), float(np.median(z)), float(z.max())
            hist += np.histogram(z, bins=bins)[0]
        else:
            lo = med = hi = math.nan
        shape = frame.image_shape
        rows.append((frame.index, frame.stamp, len(z), lo, med, hi,
                     float(frame.meta.get("offset_s", math.nan)), frame.gt_pose is not None,
                     shape[0] * shape[1] if shape else 0))
    cols = list(zip(*rows)) if rows else [[]] * 9
    return FrameStats(
        index=np.asarray(cols[0], dtype=np.int64),
        stamps=np.asarray(cols[1], dtype=np.float64),
        counts=np.asarray(cols[2], dtype=np.int64),
        depth_min=np.asarray(cols[3], dtype=np.float64),
        depth_median=np.asarray(cols[4], dtype=np.float64),
        depth_max=np.asarray(cols[5], dtype=np.float64),
        offsets=np.asarray(cols[6], dtype=np.float64),
        has_gt=np.asarray(cols[7], dtype=bool),
        image_points=np.asarray(cols[8], dtype=np.int64),
        hist_edges=bins,
        hist_counts=hist,
    )


def frame_stats_table(stats: FrameStats):
    """One-row-per-quantity summary (pandas) of :class:`FrameStats`."""
    valid = stats.counts > 0
    rate = (len(stats) - 1) / (stats.stamps[-1] - stats.stamps[0]) if len(stats) > 1 and \
        stats.stamps[-1] > stats.stamps[0] else math.nan
    fill = stats.counts[stats.image_points > 0] / stats.image_points[stats.image_points > 0]
    rows = {
        "frames": len(stats),
        "duration [s]": float(stats.stamps[-1] - stats.stamps[0]) if len(stats) else 0.0,
        "frame rate [Hz]": rate,
        "points per frame (median)": float(np.median(stats.counts)) if len(stats) else math.nan,
        "points per frame (min / max)": f"{stats.counts.min()} / {stats.counts.max()}" if len(stats) else "-",
        "valid pixel fraction (median)": float(np.median(fill)) if len(fill) else math.nan,
        "empty frames": int((~valid).sum()),
        "depth min / median / max [m]": (f"{np.nanmin(stats.depth_min):.2f} / {np.nanmedian(stats.depth_median):.2f}"
                                         f" / {np.nanmax(stats.depth_max):.2f}") if valid.any() else "-",
        "frames with ground truth": int(stats.has_gt.sum()),
    }
    return pd.DataFrame({"value": list(rows.values())}, index=list(rows.keys()))


def pairing_table(pairing: dict):
    """The dict of ``dataset.pairing_stats()`` as a readable table (offsets in ms)."""
    rows = {}
    for key, value in pairing.items():
        if key.endswith("_s") and isinstance(value, float):
            rows[key[:-2] + " [ms]"] = value * 1e3
        else:
            rows[key] = value
    return pd.DataFrame({"value": list(rows.values())}, index=list(rows.keys()))


def pairing_cost_table(rows: list[dict]):
    """Rows of :func:`voxslam.data.bag.pairing_cost` as a table: per pose rate and rule, how
    old the paired pose is (ms) and how far it lies from the true one (mm, deg)."""
    return pd.DataFrame([{"pose rate [Hz]": r["pose_rate_hz"], "rule": r["pairing"], "clouds paired": r["paired"],
                          "offset mean [ms]": 1e3 * r["offset_mean_s"], "max [ms]": 1e3 * r["offset_max_s"],
                          "position off mean [mm]": 1e3 * r["position_mean_m"],
                          "max [mm]": 1e3 * r["position_max_m"], "rotation off max [deg]": r["angle_max_deg"]}
                         for r in rows]).round(3)


def topic_table(topics: dict, cloud_topic: str | None = None, pose_topic: str | None = None):
    """A bag's ``{topic: (type, count)}`` as a table, marking the cloud and pose topics."""
    rows = []
    for topic, (msgtype, count) in sorted(topics.items()):
        role = "cloud" if topic == cloud_topic else "pose" if topic == pose_topic else ""
        rows.append({"topic": topic, "type": msgtype, "messages": count, "used as": role})
    return pd.DataFrame(rows, columns=["topic", "type", "messages", "used as"])


def top_view_plane(positions: np.ndarray) -> str:
    """The plane (``'xy'``, ``'xz'`` or ``'yz'``) that drops the axis with the least motion.

    A hand-held or robot camera moves least in height, so this is the top view both for
    z-up worlds (the simulator) and for y-down camera-defined worlds (7-Scenes).
    """
    pos = np.asarray(positions, dtype=np.float64)
    if len(pos) < 2:
        return "xy"
    extent = pos.max(axis=0) - pos.min(axis=0)
    return {0: "yz", 1: "xz", 2: "xy"}[int(np.argmin(extent))]


# ----------------------------------------------------------------------------- matplotlib
def _axes(ax, figsize=(7, 3.5)):
    if ax is None:
        _, ax = plt.subplots(figsize=figsize)
    return ax


def plot_points_per_frame(stats: FrameStats, ax=None):
    """Valid points per frame over time (and the image size, for organized sources)."""
    ax = _axes(ax)
    t = stats.stamps - (stats.stamps[0] if len(stats) else 0.0)
    ax.plot(t, stats.counts / 1e3, lw=1.2, label="valid points")
    if (stats.image_points > 0).any():
        ax.plot(t, stats.image_points / 1e3, lw=1, ls="--", color="gray", label="pixels in image")
    ax.set_xlabel("time since first frame [s]")
    ax.set_ylabel("points per frame [thousands]")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("points per frame")
    return ax


def plot_depth_histogram(stats: FrameStats, ax=None, *, limits: tuple[float | None, float | None] = (None, None)):
    """Histogram of point depth z over all collected frames, as a fraction of points per bin.

    ``limits`` draws the reader's depth range (m) as dashed lines.
    """
    ax = _axes(ax)
    edges, counts = stats.hist_edges, stats.hist_counts
    total = counts.sum()
    frac = counts / total if total else counts.astype(float)
    ax.bar(edges[:-1], frac * 100, width=np.diff(edges), align="edge", alpha=0.8, label="points")
    for value, label in zip(limits, ("min depth", "max depth")):
        if value is not None:
            ax.axvline(value, color="k", ls="--", lw=1)
            ax.text(value, ax.get_ylim()[1] * 0.95, f" {label}", fontsize=8, va="top")
    ax.set_xlabel("depth z [m]")
    ax.set_ylabel("share of points [%]")
    ax.grid(True, alpha=0.3)
    ax.set_title(f"depth histogram ({len(stats)} frames, {total:,} points)")
    return ax


def plot_pairing_offsets(stats: FrameStats, ax=None):
    """Histogram of per-frame pose pairing offsets in milliseconds (NaN = unpaired, skipped)."""
    ax = _axes(ax)
    off = stats.offsets[np.isfinite(stats.offsets)] * 1e3
    if len(off) and np.ptp(off) > 0:
        ax.hist(off, bins=min(50, max(10, len(off) // 5)), alpha=0.8)
    elif len(off):  # one value: a histogram would be a meaningless block
        ax.axvline(off[0], lw=3, alpha=0.8)
        ax.set_xlim(off[0] - 1.0, off[0] + 1.0)
        ax.set_yticks([])
        ax.text(0.5, 0.5, f"all {len(off)} offsets = {off[0]:.3g} ms\n(poses stamped with the clouds)",
                ha="center", va="center", transform=ax.transAxes)
    else:
        ax.text(0.5, 0.5, "no frame is paired with a pose", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("cloud stamp - pose stamp [ms]")
    ax.set_ylabel("frames")
    ax.grid(True, alpha=0.3)
    unpaired = int((~np.isfinite(stats.offsets)).sum())
    ax.set_title(f"pose pairing offsets ({len(off)} paired, {unpaired} unpaired)")
    return ax


def plot_gt_top_view(traj: Trajectory, ax=None, *, plane: str | None = None,
                     highlight: np.ndarray | None = None, title: str = "ground truth, top view"):
    """Top view of a trajectory (plane chosen by :func:`top_view_plane` unless given).

    The path is coloured by time; start (circle) and end (square) are marked, and
    ``highlight`` (K, 3) positions (e.g. the frame shown in 3D) are drawn as stars.
    """
    pos = traj.positions
    plane = plane or top_view_plane(pos)
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 6))
    plot_trajectories_top({"ground truth": pos}, ax=ax, plane=plane, title=title, start=False)
    a, b = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}[plane]
    t = traj.stamps - traj.stamps[0]
    sc = ax.scatter(pos[:, a], pos[:, b], c=t, s=6, cmap="viridis", zorder=3)
    ax.figure.colorbar(sc, ax=ax, shrink=0.7, label="time [s]")
    # the end first and smaller, the start on top and larger: on a closed loop they coincide
    ax.scatter(*pos[-1, [a, b]], marker="s", s=60, facecolor="none", edgecolor="tab:red", lw=1.5, zorder=4,
               label="end")
    ax.scatter(*pos[0, [a, b]], marker="o", s=140, facecolor="none", edgecolor=PALETTE["start"], lw=2, zorder=5,
               label="start")
    if highlight is not None:
        h = np.atleast_2d(highlight)
        ax.scatter(h[:, a], h[:, b], marker="*", s=160, color="red", zorder=5, label="shown frame")
    ax.legend(loc="best", fontsize=8)
    return ax


def plot_motion_profile(traj: Trajectory, axes=None, *, max_step_cm: float | None = 6.0,
                        max_step_deg: float | None = 1.0):
    """Per-step translation (cm) and rotation (deg) of a trajectory against time.

    These are the quantities the thesis's frame-to-frame thresholds act on (step < 6 cm,
    < 1 deg, ``thesis.max_step_distance`` / ``thesis.max_step_angle_deg``): they are drawn as
    dashed lines (``None`` leaves one out) with the share of steps above each.
    """
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True)
    rel = se3.relative(traj.poses[:-1], traj.poses[1:])
    step_cm = np.linalg.norm(rel[:, :3, 3], axis=1) * 100
    step_deg = np.atleast_1d(se3.rotation_angle_deg(rel[:, :3, :3]))
    t = traj.stamps[1:] - traj.stamps[0]
    axes[0].plot(t, step_cm, lw=1, color=PALETTE["estimate"])
    axes[0].set_ylabel("step [cm]")
    axes[1].plot(t, step_deg, lw=1, color=PALETTE["odometry"])
    axes[1].set_ylabel("step [deg]")
    axes[1].set_xlabel("time since first frame [s]")
    for ax, values, limit, unit in ((axes[0], step_cm, max_step_cm, "cm"), (axes[1], step_deg, max_step_deg, "deg")):
        ax.grid(True, alpha=0.3)
        ax.set_ylim(bottom=0)
        if limit is not None and len(values):
            ax.axhline(limit, color=PALETTE["threshold"], ls="--", lw=1,
                       label=f"thesis threshold {limit:g} {unit}: {np.mean(values > limit):.0%} of steps above")
            top = max(float(np.nanmax(values)) if np.isfinite(values).any() else 0.0, limit)
            ax.set_ylim(0, 1.35 * top)   # head room: the legend sits above the curve, not on it
            ax.legend(fontsize=8, loc="upper right")
    axes[0].set_title("motion between consecutive frames")
    return axes


def depth_image(frame: Frame) -> np.ndarray | None:
    """(H, W) depth image (m, NaN = no point) rebuilt from an organized frame, else ``None``.

    Uses ``Frame.pixels`` (flat index of each point) and ``Frame.image_shape``.
    """
    if frame.pixels is None or frame.image_shape is None:
        return None
    h, w = frame.image_shape
    image = np.full(h * w, np.nan)
    image[frame.pixels] = frame.points[:, 2]
    return image.reshape(h, w)


def plot_depth_image(frame: Frame, ax=None, *, vmax: float | None = None):
    """The frame's depth image (organized sources only); missing pixels are white."""
    ax = _axes(ax, figsize=(6, 4.5))
    image = depth_image(frame)
    if image is None:
        ax.text(0.5, 0.5, "unorganized cloud: no image layout", ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        return ax
    if vmax is None:
        vmax = float(np.nanmax(image)) if len(frame) else 1.0
    im = ax.imshow(image, cmap="turbo", vmin=0.0, vmax=vmax, interpolation="nearest")
    ax.figure.colorbar(im, ax=ax, shrink=0.8, label="depth z [m]")
    missing = 1.0 - len(frame) / image.size
    ax.set_title(f"frame {frame.index}: depth image, {missing:.0%} pixels without a point")
    ax.set_xlabel("column u [px]")
    ax.set_ylabel("row v [px]")
    return ax


# -------------------------------------------------------------------------------- plotly
def frustum_lines(pose: np.ndarray, depth: float = 0.25, hfov_deg: float = 58.0,
                  vfov_deg: float = 45.0) -> np.ndarray:
    """World-frame polyline (M, 3, NaN-separated) of a camera frustum of ``depth`` metres.

    The frustum is drawn in the optical frame (z forward, y down) with a Kinect-like field
    of view, then moved by ``pose`` (``world_T_camera``).
    """
    tx, ty = math.tan(math.radians(hfov_deg) / 2) * depth, math.tan(math.radians(vfov_deg) / 2) * depth
    corners = np.array([[-tx, -ty, depth], [tx, -ty, depth], [tx, ty, depth], [-tx, ty, depth]])
    c = se3.transform_points(pose, np.vstack([np.zeros((1, 3)), corners]))
    nan = np.full((1, 3), np.nan)
    o, k = c[:1], c[1:]
    segments = [o, k[[0]], nan, o, k[[1]], nan, o, k[[2]], nan, o, k[[3]], nan, k[[0, 1, 2, 3, 0]], nan]
    return np.vstack(segments)


def _add_lines(fig, xyz: np.ndarray, name: str, color: str, width: float = 2, showlegend: bool = True):
    import plotly.graph_objects as go

    fig.add_trace(go.Scatter3d(x=xyz[:, 0], y=xyz[:, 1], z=xyz[:, 2], mode="lines", name=name,
                               line=dict(color=color, width=width), showlegend=showlegend))
    return fig


def trajectory_figure(traj: Trajectory, *, frusta_every: int | None = None, frustum_depth: float = 0.2,
                      highlight: int | None = None, title: str = "ground-truth trajectory"):
    """Interactive 3D view of a trajectory with camera frusta every ``frusta_every`` poses.

    ``highlight`` marks pose index ``highlight`` with a larger red frustum.
    """
    import plotly.graph_objects as go

    fig = go.Figure()
    add_trajectory_3d(fig, traj.positions, name="ground truth", color=PALETTE["ground truth"])
    n = len(traj)
    every = frusta_every or max(1, n // 30)
    lines = [frustum_lines(p, frustum_depth) for p in traj.poses[::every]]
    if lines:
        _add_lines(fig, np.vstack(lines), "camera", "gray", width=1.5)
    p0 = traj.positions[0]
    fig.add_trace(go.Scatter3d(x=[p0[0]], y=[p0[1]], z=[p0[2]], mode="markers", name="start",
                               marker=dict(size=5, color="black")))
    if highlight is not None and 0 <= highlight < n:
        _add_lines(fig, frustum_lines(traj.poses[highlight], frustum_depth * 2), f"pose {highlight}", "red", 4)
    return style_3d(fig, frame="world", title=title)


def frame_figure(frame: Frame, *, world: bool = True, trajectory: Trajectory | None = None,
                 max_points: int = 30000, frustum_depth: float = 0.3, seed: int = 0):
    """Interactive 3D view of one frame.

    With ``world`` and a ground-truth pose the points are moved into the world frame
    (``gt_pose @ p``) and the camera frustum and optional ``trajectory`` are drawn;
    otherwise the points stay in the camera's optical frame. Colours are the frame's RGB
    when present, else depth along the camera's z. Subsampled to ``max_points`` (seeded).
    """
    in_world = world and frame.gt_pose is not None
    pts, cols = subsample(frame.points, max_points, seed, frame.colors)
    depth = pts[:, 2]
    shown = se3.transform_points(frame.gt_pose, pts) if in_world else pts
    where = "world frame" if in_world else "camera frame (x right, y down, z forward)"
    fig = points_figure(shown, cols, max_points=max_points, title=f"frame {frame.index}, t = {frame.stamp:.2f} s, "
                        f"{len(frame):,} points ({where})", name="points", frame="world" if in_world else "camera")
    if cols is None:  # colour by depth (the camera's z), whichever frame the points are shown in
        fig.data[-1].marker.color = depth
        fig.data[-1].marker.colorscale = "Turbo"
        fig.data[-1].marker.showscale = True
        fig.data[-1].marker.colorbar = dict(title="depth [m]", len=0.6)
    pose = frame.gt_pose if in_world else np.eye(4)
    _add_lines(fig, frustum_lines(pose, frustum_depth), "camera", "red", 4)
    if in_world and trajectory is not None:
        add_trajectory_3d(fig, trajectory.positions, name="ground truth", color=PALETTE["ground truth"])
    return fig


def overlay_figure(frames: list[Frame], *, max_points: int = 15000, seed: int = 0,
                   colors: tuple[str, ...] = ("royalblue", "orangered", "seagreen", "purple")):
    """Several frames moved into the world frame by their ground-truth poses, one colour each.

    If the poses are ``world_T_sensor`` and the points are in the sensor frame, the
    overlapping surfaces coincide; any convention error shows as doubled walls.
    """
    import plotly.graph_objects as go

    fig = go.Figure()
    for k, frame in enumerate(frames):
        if frame.gt_pose is None:
            continue
        pts = se3.transform_points(frame.gt_pose, subsample(frame.points, max_points, seed + k))
        fig.add_trace(go.Scatter3d(x=pts[:, 0], y=pts[:, 1], z=pts[:, 2], mode="markers", name=f"frame {frame.index}",
                                   marker=dict(size=1.2, color=colors[k % len(colors)])))
    return style_3d(fig, frame="world", title="frames in the world frame (ground-truth poses)")
