"""The data chapter's helpers: statistics, depth image rebuild, tables and figures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from voxslam.core import se3
from voxslam.core.camera import PinholeIntrinsics
from voxslam.data.rgbd import depth_image_to_frame
from voxslam.core.frame import Frame
from voxslam.core.trajectory import Trajectory
from voxslam.viz import data as vd

K = PinholeIntrinsics(8, 6, 10.0, 10.0, 3.5, 2.5)


def _frame(index, depth_value, hole=True, pose=None, offset=0.01):
    depth = np.full((6, 8), depth_value)
    if hole:
        depth[0, :] = np.nan
    return depth_image_to_frame(depth, K, index=index, stamp=0.1 * index, gt_pose=pose, min_depth=None,
                                max_depth=None, meta={"offset_s": offset})


def test_frame_statistics_counts_and_histogram():
    frames = [_frame(0, 1.02, pose=np.eye(4)), _frame(1, 2.03, hole=False), _frame(2, 3.0)]
    stats = vd.frame_statistics(iter(frames), max_frames=2, bins=np.arange(0, 4.01, 0.5))
    assert len(stats) == 2
    np.testing.assert_array_equal(stats.counts, [40, 48])
    np.testing.assert_allclose(stats.depth_median, [1.02, 2.03])
    np.testing.assert_array_equal(stats.has_gt, [True, False])
    np.testing.assert_array_equal(stats.image_points, [48, 48])
    expected = np.zeros(8, int)
    expected[2], expected[4] = 40, 48
    np.testing.assert_array_equal(stats.hist_counts, expected)
    table = vd.frame_stats_table(stats)
    assert table.loc["frames", "value"] == 2 and table.loc["frame rate [Hz]", "value"] == pytest.approx(10.0)


def test_frame_statistics_empty_and_unorganized():
    empty = Frame(index=0, stamp=0.0, points=np.zeros((0, 3)))
    stats = vd.frame_statistics([empty])
    assert stats.counts[0] == 0 and math.isnan(stats.depth_min[0]) and math.isnan(stats.offsets[0])
    assert stats.hist_counts.sum() == 0
    assert vd.depth_image(empty) is None


def test_depth_image_rebuilds_the_input():
    depth = np.linspace(0.5, 3.0, 48).reshape(6, 8)
    depth[2, 3] = np.nan
    frame = depth_image_to_frame(depth, K, index=0, stamp=0.0, min_depth=None, max_depth=None)
    np.testing.assert_allclose(vd.depth_image(frame), depth, equal_nan=True)


def test_top_view_plane_drops_least_moving_axis():
    t = np.linspace(0, 1, 20)
    assert vd.top_view_plane(np.c_[t, 2 * t, 0.01 * t]) == "xy"
    assert vd.top_view_plane(np.c_[t, 0.01 * t, -t]) == "xz"
    assert vd.top_view_plane(np.c_[0.0 * t, t, t]) == "yz"


def test_pairing_and_topic_tables():
    table = vd.pairing_table({"frames": 3, "offset_max_s": 0.02, "pairing": "latest"})
    assert table.loc["offset_max [ms]", "value"] == pytest.approx(20.0)
    topics = vd.topic_table({"/gt_odom": ("nav_msgs/msg/Odometry", 5), "/cloud_in": ("sensor_msgs/msg/PointCloud2", 4)},
                            "/cloud_in", "/gt_odom")
    assert list(topics["topic"]) == ["/cloud_in", "/gt_odom"] and list(topics["used as"]) == ["cloud", "pose"]


def test_frustum_lines_follow_the_pose():
    pose = se3.make_pose(se3.rotvec_to_matrix([0, 0, np.pi / 2]), [1.0, 2.0, 3.0])
    lines = vd.frustum_lines(pose, depth=0.5)
    finite = lines[np.isfinite(lines).all(axis=1)]
    np.testing.assert_allclose(finite[0], [1, 2, 3])  # the camera centre
    # all corners lie 0.5 m ahead along the camera's z axis (world z here, rotation is about z)
    assert np.allclose(finite[:, 2][np.abs(finite - [1, 2, 3]).sum(axis=1) > 1e-9], 3.5)


def test_figures_build():
    poses = np.array([se3.make_pose(translation=[0.1 * i, 0, 0]) for i in range(5)])
    traj = Trajectory(np.arange(5) * 0.1, poses)
    frames = [_frame(i, 1.5, pose=poses[i]) for i in range(2)]
    fig = vd.frame_figure(frames[1], trajectory=traj)
    np.testing.assert_allclose(np.asarray(fig.data[0].x).min(), 0.1 + (0 - 3.5) / 10 * 1.5)  # moved by the pose
    assert len(vd.trajectory_figure(traj, highlight=2).data) == 4
    assert len(vd.overlay_figure(frames).data) == 2
    axes = vd.plot_motion_profile(traj)
    np.testing.assert_allclose(axes[0].lines[0].get_ydata(), 10.0)  # 10 cm per step
    import matplotlib.pyplot as plt

    plt.close("all")


def test_frame_browser_redraws_on_slider_move():
    pytest.importorskip("ipywidgets")
    from voxslam.data.base import Dataset
    from voxslam.widgets.data import frame_browser

    class Tiny(Dataset):
        name = "tiny"
        frames = [_frame(i, 1.0 + i, pose=np.eye(4)) for i in range(3)]
        reads: list[int] = []

        def __len__(self):
            return 3

        def __iter__(self):
            return iter(self.frames)

        def frame_at(self, i):
            self.reads.append(i)
            return self.frames[i]

    data = Tiny()
    box = frame_browser(data, start=1)
    slider, out = box.children[0].children[0], box.children[1]
    assert (slider.min, slider.max, slider.value) == (0, 2, 1)

    def shown():
        (output,) = out.outputs
        fig = output["data"]["application/vnd.plotly.v1+json"]
        return fig["layout"]["title"]["text"]

    assert shown().startswith("frame 1,")
    slider.value = 2
    assert shown().startswith("frame 2,") and data.reads == [1, 2]


def test_3d_views_have_axis_titles_units_and_a_fixed_camera():
    from voxslam.viz.common import scene_layout

    frame = _frame(0, 1.5, pose=se3.make_pose(translation=[1.0, 2.0, 0.5]))
    for world, where in ((True, "world"), (False, "camera")):
        fig = vd.frame_figure(frame, world=world)
        scene = fig.layout.scene
        assert all("[m]" in t for t in (scene.xaxis.title.text, scene.yaxis.title.text, scene.zaxis.title.text))
        assert scene.camera.up.to_plotly_json() == scene_layout(where)["camera"]["up"]
    # the camera frame is shown with -y up (y points down), so depth is not the vertical axis
    assert scene_layout("camera")["camera"]["up"] == {"x": 0, "y": -1, "z": 0}
    fig = vd.trajectory_figure(Trajectory(np.arange(3) * 0.1, np.stack([np.eye(4)] * 3)))
    assert fig.layout.scene.zaxis.title.text == "z up [m]"


def test_motion_profile_draws_the_thesis_thresholds():
    poses = np.stack([se3.make_pose(translation=[0.08 * i, 0, 0]) for i in range(5)])
    axes = vd.plot_motion_profile(Trajectory(np.arange(5) * 0.1, poses))
    lines = [ln for ln in axes[0].get_lines() if ln.get_label().startswith("thesis threshold")]
    assert len(lines) == 1 and np.allclose(lines[0].get_ydata(), 6.0)
    assert "100% of steps above" in lines[0].get_label()   # 8 cm steps, all above 6 cm


def test_sweep_bands_stay_in_the_valid_range():
    import matplotlib.pyplot as plt
    import pandas as pd

    from voxslam.viz.sweeps import plot_metric_vs, value_range

    assert value_range("fscore@0.2") == (0.0, 1.0) and value_range("ate_rmse_m") == (0.0, np.inf)
    assert value_range("noise.std") == (-np.inf, np.inf)
    # two seeds far apart: the t-interval of the mean spans far beyond [0, 1] and below 0 m
    table = pd.DataFrame({"status": "ok", "base": "a", "noise.std": [0.0, 0.0, 0.1, 0.1], "seed": [0, 1, 0, 1],
                          "fscore@0.2": [0.99, 0.4, 0.97, 0.3], "ate_rmse_m": [0.01, 0.3, 0.02, 0.5]})
    for y, (lo, hi) in (("fscore@0.2", (0.0, 1.0)), ("ate_rmse_m", (0.0, np.inf))):
        ax = plot_metric_vs(table, "noise.std", y, hue="base", band="ci")
        band = ax.collections[0].get_paths()[0].vertices[:, 1]
        assert band.min() >= lo - 1e-12 and band.max() <= hi + 1e-12, (y, band.min(), band.max())
        plt.close(ax.figure)
