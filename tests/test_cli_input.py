"""The CLI's input options: every reader choice a message mentions has a flag, and input
warnings print as one line (``voxslam CMD: warning: ...``)."""

from __future__ import annotations

import numpy as np
import pytest

from _bag_helpers import BagBuilder, pose_at, tiny_cloud
from test_rgbd import _mini_sevenscenes, _write_png16
from voxslam import cli
from voxslam.cli import build_parser, main
from voxslam.core import se3
from voxslam.core.trajectory import Trajectory


@pytest.fixture()
def mini_with_empty_frame(tmp_path):
    folder = _mini_sevenscenes(tmp_path / "seq", n=5)
    _write_png16(folder / "frame-000002.depth.png", np.zeros((6, 8), np.uint16))
    return folder


def test_run_keeps_an_empty_frame_with_one_warning_line_or_refuses_it(mini_with_empty_frame, tmp_path, capsys):
    # Before: the 7-Scenes reader yielded the all-zero frame silently and --on-empty did not exist.
    out = str(tmp_path / "results")
    assert main(["run", str(mini_with_empty_frame), "--no-plots", "--quiet", "--out", out]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("voxslam run: warning: ")  # once, though the run reads twice
    assert "1 of 5 frames had no valid points" in err[0] and "frame 2 (frame-000002.depth.png)" in err[0]
    assert main(["run", str(mini_with_empty_frame), "--no-plots", "--quiet", "--out", out, "--on-empty", "error"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("voxslam run: error: ") and "frame 2 (frame-000002.depth.png) has no valid points" in err


def test_info_takes_intrinsics_and_says_so_when_they_are_missing(tmp_path, capsys):
    # Before: the message said "pass intrinsics= explicitly" and the CLI had no --intrinsics.
    folder = _mini_sevenscenes(tmp_path / "seq", with_intrinsics=False)
    assert main(["info", str(folder)]) == 2
    assert "--intrinsics kinect" in capsys.readouterr().err
    assert main(["info", str(folder), "--intrinsics", "10,10,4,3"]) == 0
    assert "fx=10 fy=10 cx=4 cy=3" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["info", str(folder), "--intrinsics", "10,10"])
    assert "four numbers fx,fy,cx,cy" in capsys.readouterr().err
    bag = BagBuilder("mcap")
    bag.cloud("/cloud", 1.0, *tiny_cloud(seed=0))
    path = bag.write(tmp_path / "bag")
    assert main(["info", str(path), "--intrinsics", "kinect"]) == 2
    assert "--intrinsics (intrinsics=) does not apply to a ROS2 bag" in capsys.readouterr().err


def test_bag_choices_named_in_messages_have_flags(tmp_path, capsys):
    # Before: --pose-topic none, --tf-frames and --pairing did not exist; the messages said pose_topic=False etc.
    b = BagBuilder("mcap")
    for i in range(2):
        b.cloud("/front", 1.0 + i, *tiny_cloud(seed=i))
        b.cloud("/back", 1.0 + i, *tiny_cloud(seed=i + 5))
        b.pose_stamped("/pose_a", 1.0 + i, pose_at(0.1 * i))
        b.pose_stamped("/pose_b", 1.0 + i, pose_at(0.2 * i))
        b.tf("/tf", 1.0 + i, [("map", "camera", pose_at(0.3 * i))])
    path = str(b.write(tmp_path / "many"))

    def opened(*flags):
        args = build_parser().parse_args(["run", path, *flags])
        return cli._open_data(args.data, args)

    assert opened("--cloud-topic", "/front", "--pose-topic", "none").pose_topic is None
    ds = opened("--cloud-topic", "/back", "--tf-frames", "map", "camera", "--pairing", "interpolate")
    assert ds.tf_frames == ("map", "camera") and ds.pairing == "interpolate" and ds.cloud_topic == "/back"
    np.testing.assert_allclose(ds[1].gt_pose, pose_at(0.3), atol=1e-9)
    assert opened("--cloud-topic", "/front", "--pose-topic", "/pose_b", "--on-empty", "error").on_empty == "error"
    assert main(["run", path, "--no-plots", "--quiet", "--out", str(tmp_path / "r")]) == 2
    assert "choose one with --cloud-topic TOPIC (Python: cloud_topic='/back')" in capsys.readouterr().err


def _write_tum(path, stamps):
    poses = [se3.make_pose(se3.rotvec_to_matrix([0, 0, 0.05 * i]), [0.1 * i, 0.02 * i * i, 0.0])
             for i in range(len(stamps))]
    Trajectory(np.asarray(stamps, float), np.array(poses)).write_tum(path)
    return str(path)


def test_evaluate_t_offset_and_association_flags(tmp_path, capsys):
    # Before: "check that both use the same clock or pass an offset" -- but evaluate had no --t-offset.
    est = _write_tum(tmp_path / "est.txt", np.arange(20) * 0.1)
    ref = _write_tum(tmp_path / "ref.txt", 100.0 + np.arange(20) * 0.1)
    assert main(["evaluate", est, ref]) == 2
    err = capsys.readouterr().err
    assert "--t-offset S (Python: offset=S)" in err and "--association index" in err
    assert main(["evaluate", est, ref, "--t-offset", "100"]) == 0
    assert "20" in capsys.readouterr().out
    assert main(["evaluate", est, ref, "--association", "index"]) == 0
    capsys.readouterr()
    short = _write_tum(tmp_path / "short.txt", np.arange(5) * 0.1)
    assert main(["evaluate", short, ref, "--association", "index"]) == 2
    assert "--association stamps (Python: association='stamps')" in capsys.readouterr().err


@pytest.mark.parametrize("where", ["python", "compiled kernel"])
def test_ctrl_c_is_an_interruption_also_inside_a_compiled_kernel(monkeypatch, tmp_path, capsys, where):
    """Ctrl-C in Python code raises KeyboardInterrupt; inside a numba kernel CPython reports
    it as a SystemError ("returned a result with an exception set") with the interrupt as its
    cause. Both end in one line and exit status 130, not a traceback; another SystemError is
    not swallowed."""
    def interrupted(args):
        if where == "python":
            raise KeyboardInterrupt
        raise SystemError("CPUDispatcher(<function _plane_field_system>) returned a result with an exception set") \
            from KeyboardInterrupt()

    monkeypatch.setattr(cli, "_cmd_info", interrupted)
    assert main(["info", str(tmp_path)]) == 130
    assert capsys.readouterr().err.strip() == "voxslam info: interrupted"

    def broken(args):
        raise SystemError("a real bug")

    monkeypatch.setattr(cli, "_cmd_info", broken)
    with pytest.raises(SystemError, match="a real bug"):
        main(["info", str(tmp_path)])
