"""The CLI's input options: every reader choice a message mentions has a flag, and input
warnings print as one line (``voxslam CMD: warning: ...``)."""

from __future__ import annotations

import errno as errno_codes
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from _bag_helpers import BagBuilder, pose_at, tiny_cloud
from test_rgbd import _mini_sevenscenes, _write_png16
from voxslam import cli
from voxslam.cli import build_parser, main
from voxslam.core.config import load_config
from voxslam.core import se3
from voxslam.core.trajectory import Trajectory


@pytest.fixture()
def mini_with_empty_frame(tmp_path):
    folder = _mini_sevenscenes(tmp_path / "seq", n=5, shape=(48, 64))   # enough points to localize
    _write_png16(folder / "frame-000002.depth.png", np.zeros((48, 64), np.uint16))
    return folder


def test_run_keeps_an_empty_frame_with_one_warning_line_or_refuses_it(mini_with_empty_frame, tmp_path, capsys):
    # Before: the 7-Scenes reader yielded the all-zero frame silently and --on-empty did not exist.
    out = str(tmp_path / "results")
    assert main(["run", str(mini_with_empty_frame), "--no-plots", "--quiet", "--out", out]) == 0
    lines = capsys.readouterr().err.strip().splitlines()
    assert all(line.startswith("voxslam run: warning: ") for line in lines)
    # (its flat wall does not move while its poses do: the ground truth's scale warning is the other line)
    err = [line for line in lines if "no valid points" in line]
    assert len(err) == 1  # once, though the run reads twice
    assert "1 of 5 frames had no valid points" in err[0] and "frame 2 (frame-000002.depth.png)" in err[0]
    assert main(["run", str(mini_with_empty_frame), "--no-plots", "--quiet", "--out", out, "--max-frames", "3"]) == 0
    err = capsys.readouterr().err
    assert "1 of 3 frames had no valid points" in err   # of the frames read, not of the folder's 5
    assert main(["run", str(mini_with_empty_frame), "--no-plots", "--quiet", "--out", out, "--on-empty", "error"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("voxslam run: error: ") and "frame 2 (frame-000002.depth.png) has no valid points" in err


def test_run_refuses_a_sequence_of_which_no_frame_was_localized(tmp_path, capsys):
    """Before: a range crop (or intrinsics) that left every frame too few points ran to the end
    and printed an ATE of a trajectory that never moved, exit 0. Now: an error naming the crop,
    exit 2, and no results folder; with most frames skipped, one warning line."""
    folder = _mini_sevenscenes(tmp_path / "seq", n=4, shape=(48, 64))
    config = tmp_path / "near.yaml"
    config.write_text("sensor:\n  min_range: 0.0\n  max_range: 0.5\n")
    out = tmp_path / "results"
    assert main(["run", str(folder), "--no-plots", "--quiet", "--out", str(out), "--config", str(config)]) == 2
    err = capsys.readouterr().err
    assert "none of its 4 frames was localized" in err and "0 .. 0.5 m" in err and not out.exists()
    for name in ("frame-000001.depth.png", "frame-000002.depth.png", "frame-000003.depth.png"):
        _write_png16(folder / name, np.zeros((48, 64), np.uint16))
    assert main(["run", str(folder), "--no-plots", "--quiet", "--out", str(out)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert any("3 of 4 frames were skipped" in line for line in err), err


def test_a_voxel_map_too_fine_for_memory_is_refused_in_one_line_without_a_results_folder(tmp_path, capsys):
    """Before: a voxel size the config allows (down to 1 mm) ran until numpy failed to allocate
    (a traceback) or the machine swapped; now one error line naming map.voxel_size, exit 2."""
    folder = _mini_sevenscenes(tmp_path / "seq", n=3, shape=(48, 64))
    config = tmp_path / "fine.yaml"
    config.write_text("map:\n  voxel_size: 0.002\n  max_memory_gb: 0.01\n")
    out = tmp_path / "results"
    assert main(["run", str(folder), "--no-plots", "--quiet", "--out", str(out), "--config", str(config)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("voxslam run: error: VoxelMap: "), err
    assert "voxel size 0.002 m" in err[0] and "map.voxel_size" in err[0] and not out.exists()


def test_impossible_intrinsics_are_refused_naming_their_source(tmp_path, capsys):
    """Before: --intrinsics 0,0,0,0 (or a principal point off the image, a negative focal length)
    ran with every frame skipped or mirrored, and a transposed camera-intrinsics.txt was read as
    cx = cy = 0."""
    folder = _mini_sevenscenes(tmp_path / "seq", n=2)
    for values, words in (("0,0,0,0", "fx=0 fy=0"), ("10,10,500,-300", "outside the edge of the 8 x 6 depth image"),
                          ("-10,10,4,3", "fx=-10"), ("1e-9,1e-9,4,3", "field of view of 180")):
        assert main(["info", str(folder), f"--intrinsics={values}"]) == 2
        err = capsys.readouterr().err
        assert "--intrinsics" in err and words in err, err
    (folder / "camera-intrinsics.txt").write_text("10 0 0\n0 10 0\n4 3 1\n")
    assert main(["info", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "camera-intrinsics.txt is not a camera matrix" in err and "looks transposed" in err
    (folder / "camera-intrinsics.txt").write_text("10 2 4\n0 10 3\n0 0 1\n")
    assert main(["info", str(folder)]) == 2
    assert "skew" in capsys.readouterr().err


def test_a_pose_without_its_depth_image_is_reported(tmp_path, capsys):
    folder = _mini_sevenscenes(tmp_path / "seq", n=4)
    (folder / "frame-000002.depth.png").unlink()
    assert main(["info", str(folder)]) == 0
    captured = capsys.readouterr()
    assert "1 pose file(s) without a depth image (frame-000002.pose.txt)" in captured.err
    assert "3 (of 3 depth images" in captured.out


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
    for bad in ("nan", "inf"):   # before: accepted; inf leaked a numpy RuntimeWarning and paired nothing
        assert main(["evaluate", est, ref, "--t-offset", bad]) == 2
        assert "the time offset must be a finite number of seconds" in capsys.readouterr().err
    # Before: a missing file alone said "evaluate needs a reference trajectory file"
    assert main(["evaluate", str(tmp_path / "missing.txt")]) == 2
    assert "missing.txt: no such trajectory file or results folder" in capsys.readouterr().err
    assert main(["evaluate", est]) == 2
    assert "voxslam evaluate EST REF" in capsys.readouterr().err
    capsys.readouterr()
    short = _write_tum(tmp_path / "short.txt", np.arange(5) * 0.1)
    assert main(["evaluate", short, ref, "--association", "index"]) == 2
    assert "--association stamps (Python: association='stamps')" in capsys.readouterr().err
    # Before (stop 38's probe): a KITTI estimate against a TUM reference was told to pair by stamp, which
    # compared line numbers with times; --t-offset on line-paired files changed nothing without a word;
    # 11 numbers a line were "expected 8 numbers for TUM"
    kitti = tmp_path / "est_kitti.txt"
    Trajectory.read_tum(est).write_kitti(kitti)
    assert main(["evaluate", str(kitti), short]) == 2   # 20 and 5 poses: not by line either
    err = capsys.readouterr().err
    assert "is KITTI and the reference" in err and "(20 and 5 poses)" in err
    assert main(["evaluate", str(kitti), ref, "--association", "stamps"]) == 2
    assert "a KITTI file has no timestamps" in capsys.readouterr().err
    assert main(["evaluate", str(kitti), est, "--association", "index"]) == 0   # the same frames in order
    capsys.readouterr()
    short_kitti = tmp_path / "short_kitti.txt"   # before: told to pair by stamp, which KITTI refuses
    Trajectory.read_tum(short).write_kitti(short_kitti)
    assert main(["evaluate", str(kitti), str(short_kitti)]) == 2
    err = capsys.readouterr().err
    assert "has 20 poses and the reference" in err and "pairs only by line" in err and "--association" not in err
    assert main(["evaluate", str(kitti), str(kitti), "--t-offset", "2"]) == 2
    assert "it would change nothing" in capsys.readouterr().err
    commas = tmp_path / "est_kitti_commas.txt"   # read as KITTI (commas are separators) and now labelled so
    commas.write_text(kitti.read_text().replace(" ", ","))
    assert main(["evaluate", str(commas), short]) == 2
    assert "is KITTI and the reference" in capsys.readouterr().err
    eleven = tmp_path / "eleven.txt"
    eleven.write_text("\n".join(" ".join(["0"] * 11) for _ in range(5)) + "\n")
    assert main(["evaluate", str(eleven), ref]) == 2
    err = capsys.readouterr().err
    assert "first pose line has 11 numbers" in err and "KITTI (12 a line" in err


@pytest.mark.parametrize("where", ["python", "compiled kernel", "kernel loading from the cache"])
def test_ctrl_c_is_an_interruption_also_inside_a_compiled_kernel(monkeypatch, tmp_path, capsys, where):
    """Ctrl-C in Python code raises KeyboardInterrupt; inside a numba kernel CPython reports
    it as a SystemError ("returned a result with an exception set") with the interrupt as its
    cause, and while numba unpickles a cached kernel two such errors deep (seen in the first
    seconds of a run). Each ends in one line and exit status 130, not a traceback; another
    SystemError is not swallowed."""
    def interrupted(args):
        if where == "python":
            raise KeyboardInterrupt
        kernel = "CPUDispatcher(<function _plane_field_system>) returned a result with an exception set"
        if where == "compiled kernel":
            raise SystemError(kernel) from KeyboardInterrupt()
        try:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt:
                raise SystemError("<function _numba_unpickle> returned a result with an exception set")
        except SystemError as unpickle:
            raise SystemError(kernel) from unpickle

    monkeypatch.setattr(cli, "_cmd_info", interrupted)
    assert main(["info", str(tmp_path)]) == 130
    assert capsys.readouterr().err.strip() == "voxslam info: interrupted"

    def broken(args):
        raise SystemError("a real bug")

    monkeypatch.setattr(cli, "_cmd_info", broken)
    with pytest.raises(SystemError, match="a real bug"):
        main(["info", str(tmp_path)])


def test_seed_is_kept_in_the_runs_config(tmp_path, capsys):
    """Before: ``run --seed 7 --noise`` seeded the noise with 7 but wrote ``seed: 0`` in the run's
    config.yaml, so a run from that file was another run; and ``--seed -1`` was a traceback."""
    folder = _mini_sevenscenes(tmp_path / "seq", n=3, shape=(48, 64))
    out = tmp_path / "results"
    assert main(["run", str(folder), "--no-plots", "--quiet", "--out", str(out), "--seed", "7", "--noise"]) == 0
    run_dir = (out / "latest").resolve()
    assert load_config(run_dir / "config.yaml").seed == 7
    assert json.loads((run_dir / "metrics.json").read_text())["seed"] == 7
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["run", str(folder), "--seed", "-1", "--noise"])
    assert "argument --seed: must be at least 0, got -1" in capsys.readouterr().err


def test_ctrl_c_while_the_command_line_imports_is_one_line_and_status_130():
    """Before: Ctrl-C in the first seconds of a command (the imports of numpy, Open3D, numba)
    printed a traceback from inside an import. The command line's import of the package now
    holds a handler that prints one line and exits 130, until console_main puts Python's
    back; a program that imports voxslam keeps its own (KeyboardInterrupt)."""
    interrupt = "import os, signal; os.kill(os.getpid(), signal.SIGINT); import time; time.sleep(5)"
    as_cli = subprocess.run([sys.executable, "-c", f"import sys; sys.argv[0] = 'voxslam'; import voxslam; {interrupt}"],
                            capture_output=True, text=True, timeout=120)
    assert as_cli.returncode == 130 and as_cli.stderr == "voxslam: interrupted\n", as_cli.stderr
    as_library = subprocess.run([sys.executable, "-c", f"import voxslam; {interrupt}"], capture_output=True, text=True,
                                timeout=120)
    assert "KeyboardInterrupt" in as_library.stderr and as_library.returncode != 0
    restored = subprocess.run([sys.executable, "-c", (
        "import signal, sys; sys.argv = ['voxslam']; from voxslam import cli; "
        "cli.main = lambda: 0 if signal.getsignal(signal.SIGINT) is signal.default_int_handler else 5; "
        "raise SystemExit(cli.console_main())")], capture_output=True, text=True, timeout=120)
    assert restored.returncode == 0, restored.stderr


def test_sigterm_removes_the_half_written_sequence(tmp_path):
    """Before: SIGTERM during ``voxslam simulate`` ended the process at once, leaving its hidden
    temporary bag (about 100 MB) beside the output. Now the command stops with status 143 and
    its clean-up runs."""
    out = tmp_path / "sim"
    proc = subprocess.Popen([sys.executable, "-m", "voxslam.cli", "simulate", "--out", str(out), "--quiet"],
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not any(tmp_path.glob(".sim.writing-*")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.1)
    assert any(tmp_path.glob(".sim.writing-*")), "the simulation never started writing"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143 and err.strip().endswith("voxslam simulate: terminated"), err
    assert list(tmp_path.iterdir()) == []


def test_python_dash_m_voxslam_is_the_command_line_with_its_exit_status(tmp_path):
    ok = subprocess.run([sys.executable, "-m", "voxslam", "--help"], capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0 and "localization + mapping + metrics" in ok.stdout
    bad = subprocess.run([sys.executable, "-m", "voxslam", "run", str(tmp_path / "missing")], capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 2 and "no such file or folder" in bad.stderr


def test_a_full_disk_is_one_line_and_status_1_not_a_traceback(tmp_path, monkeypatch, capsys):
    def full(*_, **__):
        raise OSError(errno_codes.ENOSPC, "No space left on device", str(tmp_path / "res" / "map.vxm"))

    monkeypatch.setattr(cli, "describe", full)
    assert main(["info", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("voxslam info: error: No space left on device") and "map.vxm" in err
    assert "free some space" in err and "--out" not in err   # info writes nothing: it has no --out
    monkeypatch.setattr(cli, "_cmd_run", full)
    assert main(["run", str(tmp_path), "--quiet"]) == 1
    assert "free some space or write elsewhere (--out)" in capsys.readouterr().err

    def denied(*_, **__):
        raise PermissionError(errno_codes.EACCES, "Permission denied", str(tmp_path / "bag.db3"))

    monkeypatch.setattr(cli, "describe", denied)
    assert main(["info", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "Permission denied" in err and "bag.db3" in err and "check the permissions" in err

    def bug(*_, **__):
        raise FileNotFoundError(errno_codes.ENOENT, "No such file or directory", "internal")

    monkeypatch.setattr(cli, "describe", bug)   # not a write error of the user's: a traceback for the report
    with pytest.raises(FileNotFoundError):
        main(["info", str(tmp_path)])


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")
def test_a_named_pipe_is_named_as_one_and_never_waited_on(tmp_path, capsys):
    """Before: a FIFO given as data read 'folder is neither a ROS2 bag ...', as a config 'config
    file not found', as a trajectory 'no such trajectory file', and as ``--map`` it blocked
    forever waiting for a writer."""
    pipe = tmp_path / "pipe"
    os.mkfifo(pipe)
    mini = _mini_sevenscenes(tmp_path / "mini", n=3)
    for argv, what in ((["run", str(pipe)], "not a recording"),
                       (["run", str(mini), "--config", str(pipe)], "not a config file"),
                       (["run", str(mini), "--map", str(pipe)], "not a map package"),
                       (["evaluate", str(pipe), str(pipe)], "not a trajectory file"),
                       (["info", str(pipe)], "not a recording")):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert f"{pipe}: is a named pipe (FIFO), {what}" in err, (argv, err)


def test_a_path_too_long_for_the_file_system_is_one_line(tmp_path, capsys):
    """Before: a data, trajectory or config path with a 300-character name ended in a traceback
    (or the advice for a full disk and --out, exit 1)."""
    long = str(tmp_path / ("a" * 300))
    for argv in (["run", long], ["evaluate", long, long], ["run", str(tmp_path), "--config", long + ".yaml"],
                 ["run", str(tmp_path), "--map", long]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert "Traceback" not in err and "too long" in err and "--out" not in err, (argv, err)
