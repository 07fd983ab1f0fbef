"""Widgets of the localization chapter: preprocessing sliders, an ICP pair, and the
keyframe thresholds over a short run."""

from __future__ import annotations

import dataclasses

import matplotlib.pyplot as plt
import numpy as np

from .. import pipeline
from ..core import se3
from ..core.config import Config, PreprocessConfig
from ..localization.preprocess import preprocess_frame, preprocess_stages
from ..localization.registration import pose_distance, register
from ..localization.thesis import frame_preprocessing
from ..viz.localization import (
    plot_branches,
    plot_pair_top,
    plot_preprocess_counts,
    plot_run_top,
    preprocess_figure,
)
from .output import render_into

__all__ = ["preprocess_explorer", "icp_pair_explorer", "keyframe_explorer"]

_STYLE = {"description_width": "150px"}


def _slider(kind, value, lo, hi, step, label, fmt=None):
    import ipywidgets as widgets

    cls = widgets.IntSlider if kind is int else widgets.FloatSlider
    kw = {"readout_format": fmt} if fmt else {}
    return cls(value=value, min=lo, max=hi, step=step, description=label, style=_STYLE,
               continuous_update=False, layout=widgets.Layout(width="48%"), **kw)


def preprocess_explorer(points: np.ndarray, cfg: PreprocessConfig | None = None, *, max_points: int = 20000,
                        show_3d: bool = True):
    """Sliders for the preprocessing of one sensor-frame cloud: voxel size, outlier filter
    (neighbours, std ratio) and normals (radius factor, max neighbours). Shows the point
    count after every step and a 3D view with the removed outliers and sampled normals."""
    import ipywidgets as widgets
    from IPython.display import display

    cfg = cfg or PreprocessConfig()
    voxel = _slider(float, cfg.voxel_size * 100, 1.0, 20.0, 0.5, "voxel size [cm]")
    use_outliers = widgets.Checkbox(value=cfg.outlier_removal, description="outlier removal")
    nb = _slider(int, cfg.outlier_nb_neighbors, 2, 60, 1, "outlier neighbours")
    ratio = _slider(float, cfg.outlier_std_ratio, 0.2, 5.0, 0.1, "outlier std ratio")
    factor = _slider(float, cfg.normal_radius_factor, 1.0, 30.0, 0.5, "normal radius factor")
    max_nn = _slider(int, cfg.normal_max_nn, 3, 100, 1, "normal max neighbours")
    out = widgets.Output()
    pts = np.asarray(points, dtype=np.float64)

    def redraw(*_):
        current = dataclasses.replace(cfg, voxel_size=voxel.value / 100, outlier_removal=use_outliers.value,
                                      outlier_nb_neighbors=nb.value, outlier_std_ratio=ratio.value,
                                      normal_radius_factor=factor.value, normal_max_nn=max_nn.value)
        st = preprocess_stages(pts, current)

        def show():  # rendered into ``out`` by the kernel (see voxslam.widgets.output)
            radius = current.voxel_size * current.normal_radius_factor
            print(f"normal radius = {current.voxel_size:.3f} m x {current.normal_radius_factor:g} = {radius:.3f} m "
                  f"(at most {current.normal_max_nn} neighbours); outliers removed: {len(st.removed)}")
            ax = plot_preprocess_counts(st.counts)
            plt.show(ax.figure)
            if show_3d:
                display(preprocess_figure(st.valid, st.inliers, st.removed, st.normals,
                                          normal_length=max(2 * current.voxel_size, 0.05), max_points=max_points))

        render_into(out, show)

    for w in (voxel, use_outliers, nb, ratio, factor, max_nn):
        w.observe(redraw, names="value")
    redraw()
    return widgets.VBox([widgets.HBox([voxel, use_outliers]), widgets.HBox([nb, ratio]),
                         widgets.HBox([factor, max_nn]), out])


def icp_pair_explorer(source_points: np.ndarray, target_points: np.ndarray, config: Config | None = None, *,
                      true_motion: np.ndarray | None = None, plane: str = "xz"):
    """Sliders for one registration: an extra misalignment of the source (translation in x
    and yaw about the sensor's vertical axis), the correspondence distance and the ICP
    method. Both clouds are sensor-frame points placed at the identity; ``true_motion``
    (4x4 ``target_T_source``, e.g. from ground truth) lets the widget report the error."""
    import ipywidgets as widgets

    config = config or Config()
    offset = _slider(float, 5.0, -30.0, 30.0, 1.0, "extra offset x [cm]")
    yaw = _slider(float, 3.0, -20.0, 20.0, 0.5, "extra yaw [deg]")
    dist = _slider(float, config.thesis.correspondence_distance, 0.02, 0.5, 0.01, "corr. distance [m]")
    method = widgets.Dropdown(options=["point_to_plane", "point_to_point"], value=config.thesis.icp_method,
                              description="method", style=_STYLE)
    out = widgets.Output()
    prep = frame_preprocessing(config)   # the thesis's per-frame preprocessing
    target = preprocess_frame(target_points, np.eye(4), prep)
    source0 = preprocess_frame(source_points, np.eye(4), prep)
    base = np.eye(4) if true_motion is None else np.asarray(true_motion, dtype=np.float64)

    def redraw(*_):
        extra = se3.make_pose(se3.rotvec_to_matrix([0.0, np.radians(yaw.value), 0.0]), [offset.value / 100, 0, 0])
        start = base @ extra               # where the source starts (target frame)
        source = source0.at_pose(start)
        res = register(source, target, None, dist.value, method=method.value)
        after = source.transformed(res.transformation)

        def show():  # rendered into ``out`` by the kernel (see voxslam.widgets.output)
            err = pose_distance(res.transformation @ start, base) if true_motion is not None else None
            text = (f"fitness {res.fitness:.3f}, inlier RMSE {res.inlier_rmse * 100:.2f} cm, "
                    f"{res.correspondences} correspondences" + ("" if res.valid else f" — INVALID: {res.message}"))
            err_text = "" if err is None else f"error vs truth: {err[0] * 100:.1f} cm, {err[1]:.2f} deg"
            d0 = pose_distance(start, base)
            axes = plot_pair_top(target.points, source.points, after.points, plane=plane,
                                 info=(f"misaligned by {d0[0] * 100:.1f} cm, {d0[1]:.1f} deg", f"{text}\n{err_text}"))
            plt.show(axes[0].figure)

        render_into(out, show)

    for w in (offset, yaw, dist, method):
        w.observe(redraw, names="value")
    redraw()
    return widgets.VBox([widgets.HBox([offset, yaw]), widgets.HBox([dist, method]), out])


#: (config key, kind, low, high, step, label) of the keyframe explorer's sliders.
_KEYFRAME_SLIDERS = [
    ("thesis.check_every", int, 1, 20, 1, "check every n frames"),
    ("thesis.min_fitness", float, 0.5, 1.0, 0.01, "f2f min fitness"),
    ("thesis.max_rmse", float, 0.005, 0.1, 0.005, "f2f max RMSE [m]"),
    ("thesis.max_step_distance", float, 0.01, 0.3, 0.01, "f2f max step [m]"),
    ("thesis.max_step_angle_deg", float, 0.2, 10.0, 0.1, "f2f max step [deg]"),
    ("keyframe.min_distance", float, 0.02, 1.0, 0.01, "keyframe distance [m]"),
    ("keyframe.min_angle_deg", float, 0.5, 30.0, 0.5, "keyframe angle [deg]"),
    ("keyframe.novelty_threshold", float, 0.0, 0.5, 0.01, "novelty threshold"),
]


def keyframe_explorer(frames, config: Config | None = None, *, run=None):
    """Sliders for the localizer's thresholds over a short list of frames; the *run* button
    re-runs the thesis localizer and redraws the branch per frame and the top view against
    ground truth. ``run`` (default :func:`voxslam.pipeline.run`) is called as
    ``run(frames, config, progress=False, with_reference=False)``."""
    import ipywidgets as widgets

    config = config or Config()
    run = run or pipeline.run
    sliders = {}
    for key, kind, lo, hi, step, label in _KEYFRAME_SLIDERS:
        section, name = key.split(".")
        value = getattr(getattr(config, section), name)
        sliders[key] = _slider(kind, value, lo, hi, step, label, None if kind is int else ".3f")
    button = widgets.Button(description="run", button_style="primary")
    out = widgets.Output()

    def rerun(*_):
        current = config.with_overrides({k: w.value for k, w in sliders.items()}, source="keyframe sliders")
        result = run(frames, current, progress=False, with_reference=False)

        def show():  # rendered into ``out`` by the kernel (see voxslam.widgets.output)
            counts = ", ".join(f"{k} {v}" for k, v in sorted(result.branch_counts().items()))
            print(f"{result.frames} frames: {len(result.keyframes)} keyframes, {len(result.map_updates)} map updates; "
                  f"{counts}")
            fig, axes = plt.subplots(1, 2, figsize=(13, 4), gridspec_kw={"width_ratios": [2, 1]})
            plot_branches(result.steps, axes[0], map_updates=result.map_updates)
            if result.ground_truth is not None:
                est = result.anchored_trajectory()[result.gt_positions]
                kf = np.isin([result.steps[i].index for i in result.gt_positions], result.keyframes)
                e = np.linalg.norm(est.positions - result.ground_truth.positions, axis=1)
                plot_run_top(result.ground_truth.positions, {"estimate": est.positions}, axes[1],
                             keyframes={"keyframes": est.positions[kf]},
                             title=f"top view; final error {e[-1]:.3f} m")
            fig.tight_layout()
            plt.show(fig)

        render_into(out, show)

    button.on_click(rerun)
    rows = list(sliders.values())
    boxes = [widgets.HBox(rows[i:i + 2]) for i in range(0, len(rows), 2)]
    rerun()
    return widgets.VBox(boxes + [button, out])
