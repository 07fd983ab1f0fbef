"""The full workflow: pipeline.run, metrics.json, results folders and the CLI."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import voxslam
from voxslam import pipeline
from voxslam.cli import main
from voxslam.core.config import load_config
from voxslam.core.errors import TrajectoryError
from voxslam.validation.tables import summary_table

REQUIRED_KEYS = {
    "frames", "fps", "ate_rmse_m", "ate_median_m", "ate_max_m", "rpe_trans_rmse_m", "rpe_rot_rmse_deg",
    "drift_trans_pct", "drift_rot_deg_per_m", "chamfer_ref_to_est_m", "chamfer_est_to_ref_m", "fscore",
    "keyframes", "map_updates",
}


@pytest.fixture(scope="module")
def tiny_bag(tmp_path_factory):
    """A short, small simulated sequence (the built-in scene, 160x120, 45 frames)."""
    from voxslam.data.simulator import simulate

    return simulate(tmp_path_factory.mktemp("sim") / "bag", seed=3, n_frames=45, resolution=(160, 120))


@pytest.fixture(scope="module")
def thesis_result(tiny_bag):
    return pipeline.run(voxslam.open_dataset(tiny_bag), load_config("thesis"), progress=False)


def test_run_tracks_the_tiny_sequence(thesis_result):
    r = thesis_result
    assert r.frames == 45 and len(r.steps) == 45
    assert np.isfinite(r.trajectory.poses).all()
    assert r.ground_truth is not None and r.reference_points is not None
    assert r.keyframes and r.keyframes[0] == 0 and r.map_updates[0] == 0
    m = r.metrics()
    assert REQUIRED_KEYS <= set(m)
    # the thesis method on a clean, short, low-resolution stretch: within a few cm, and the map
    # overlaps the observed true surface
    assert m["ate_rmse_m"] < 0.15
    assert m["fscore"]["0.2"]["fscore"] > 0.5
    assert m["chamfer_est_to_ref_m"] < 0.1


def test_map_errors_are_computed_once_and_again_for_another_reference(thesis_result):
    r = thesis_result
    errors = r.map_errors()
    assert r.map_errors() is errors and r.reference_index() is r.reference_index()
    assert r.metrics()["chamfer_est_to_ref_m"] == errors.accuracy_m
    kept = r.reference_points
    try:
        r.reference_points = kept[::2].copy()  # another reference: new index, new distances
        assert r.map_errors() is not errors and len(r.map_errors().ref_to_est) == len(r.reference_points)
        r.reference_points = None
        assert r.map_errors() is None and r.reference_index() is None
    finally:
        r.reference_points = kept


def test_noise_is_seeded_per_frame(tiny_bag):
    data = voxslam.open_dataset(tiny_bag)
    cfg = load_config("thesis")
    frame = data[4]
    a = pipeline.add_frame_noise(frame, cfg, seed=5)
    b = pipeline.add_frame_noise(frame, cfg, seed=5)
    c = pipeline.add_frame_noise(frame, cfg, seed=6)
    np.testing.assert_array_equal(a.points, b.points)
    assert not np.array_equal(a.points, c.points)
    moved = np.any(a.points != frame.points, axis=1).mean()
    assert 0.25 < moved < 0.35  # the thesis mask touches p = 0.3 of the points
    # whole runs with one seed agree (Open3D's multi-threaded reductions are not bitwise
    # reproducible, so poses agree to far below the noise, not to the last bit)
    r1 = pipeline.run(data, cfg, noise=True, seed=5, max_frames=8, progress=False, with_reference=False)
    r2 = pipeline.run(data, cfg, noise=True, seed=5, max_frames=8, progress=False, with_reference=False)
    np.testing.assert_allclose(r1.trajectory.poses, r2.trajectory.poses, atol=2e-3)
    assert r1.name.endswith("+noise")


def test_reading_inline_gives_the_same_run_on_the_callers_thread(tiny_bag):
    """read_ahead=0 decodes each frame between steps, on the caller's thread (no reader
    thread competing with the method's kernels), and the default method's run is the same,
    bit for bit."""
    import threading

    from voxslam.core.config import Config

    data = voxslam.open_dataset(tiny_bag)
    threads = set()

    class Recorded:
        def __len__(self):
            return len(data)

        def __iter__(self):
            for frame in data:
                threads.add(threading.current_thread().name)
                yield frame

    ahead = pipeline.run(data, Config(), max_frames=12, progress=False, with_reference=False, read_ahead=4)
    inline = pipeline.run(Recorded(), Config(), max_frames=12, progress=False, with_reference=False, read_ahead=0)
    assert threads == {threading.current_thread().name}
    np.testing.assert_array_equal(inline.trajectory.poses, ahead.trajectory.poses)


def test_the_reader_thread_is_the_default_only_with_a_core_to_spare(monkeypatch):
    """With 2 cores the reader (and the reference map's workers) would take time from the
    method's two-thread kernels: reading is inline unless the process may use 3 cores or more."""
    for cores, expected in ((1, 0), (2, 0), (3, pipeline.READ_AHEAD_FRAMES), (16, pipeline.READ_AHEAD_FRAMES)):
        monkeypatch.setattr(pipeline.os, "sched_getaffinity", lambda pid, n=cores: set(range(n)))
        assert pipeline.default_read_ahead() == expected
        assert pipeline._spare_cores() == (expected > 0)


def test_results_folder_is_complete_and_never_overwritten(thesis_result, tmp_path):
    from voxslam.validation.results import write_results
    from voxslam.viz.validation import save_run_plots

    first = write_results(thesis_result, tmp_path, plots=save_run_plots)
    second = write_results(thesis_result, tmp_path, plots=save_run_plots)
    assert first != second and first.exists() and second.exists()
    assert os.readlink(tmp_path / "latest") == second.name
    for name in ("config.yaml", "metrics.json", "summary.txt", "trajectory_tum.txt", "trajectory_kitti.txt",
                 "groundtruth_tum.txt", "groundtruth_kitti.txt", "steps.csv", "map.ply", "map.vxm",
                 "grid.pgm", "grid.yaml", "results_bag/metadata.yaml", "plots/trajectory.png",
                 "plots/map_errors.png"):
        assert (first / name).exists(), name
    metrics = json.loads((first / "metrics.json").read_text())
    assert REQUIRED_KEYS <= set(metrics)
    assert load_config(first / "config.yaml") == thesis_result.config
    est = voxslam.Trajectory.read_tum(first / "trajectory_tum.txt")
    gt = voxslam.Trajectory.read_tum(first / "groundtruth_tum.txt")
    assert len(est) == len(gt) == 45
    # the results bag opens with our own reader: poses and the map cloud
    from voxslam.data.bag import describe_bag

    text = describe_bag(first / "results_bag")
    assert "/voxslam/pose" in text and "/voxslam/map" in text and "/voxslam/grid" in text
    # the navigation grid: the map_server pair, with walls and free floor
    grid_yaml = (first / "grid.yaml").read_text()
    assert "image: grid.pgm" in grid_yaml and "mode: trinary" in grid_yaml
    magic, _comment, size, maxval, pixels = (first / "grid.pgm").read_bytes().split(b"\n", 4)
    width, height = (int(v) for v in size.split())
    assert (magic, maxval, len(pixels)) == (b"P5", b"255", width * height)
    assert {0, 205, 254} == set(np.frombuffer(pixels, dtype=np.uint8).tolist())


def test_a_plots_function_that_ignores_the_work_beside_still_gets_a_complete_folder(thesis_result, tmp_path):
    from voxslam.validation import results

    def plots(result, folder, beside=None):  # draws nothing, never calls beside
        folder.mkdir()

    folder = results.write_results(thesis_result, tmp_path, plots=plots)
    assert (folder / "grid.pgm").is_file() and (folder / "grid.yaml").is_file() and (folder / "results_bag").is_dir()

    calls = []

    def twice(result, folder, beside):
        beside()
        calls.append(sorted(p.name for p in folder.parent.iterdir()))
        beside()

    folder = results.write_results(thesis_result, tmp_path / "again", plots=twice)
    assert "grid.pgm" in calls[0] and (folder / "results_bag").is_dir()


def test_interrupted_write_leaves_nothing(thesis_result, tmp_path, monkeypatch):
    from voxslam.validation import results

    def boom(*_a, **_k):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        results.write_results(thesis_result, tmp_path, plots=boom)
    assert list(tmp_path.iterdir()) == []


def test_summary_table_layout(thesis_result):
    m = thesis_result.metrics()
    text = summary_table({"clean": m, "noisy": m}, thesis=True)
    assert "ATE RMSE [m]" in text and "thesis paper clean" in text and "0.319" in text
    assert f"{m['ate_rmse_m']:.3f}" in text


def test_cli_run_evaluate_report(tiny_bag, tmp_path, capsys):
    out = tmp_path / "res"
    code = main(["run", str(tiny_bag), "--config", "thesis", "--out", str(out), "--max-frames", "15",
                 "--quiet", "--no-plots"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "ATE RMSE" in printed and "results:" in printed
    metrics = json.loads((out / "latest" / "metrics.json").read_text())
    assert metrics["frames"] == 15
    # which frames were read (before: --stride / --first-frame / --max-frames recorded nowhere)
    assert metrics["data_selection"] == {"path": str(tiny_bag), "stride": 1, "first_frame": 0, "max_frames": 15}
    timing = metrics["timing"]  # the whole command by stage, its start-up included
    assert timing["startup_s"] > 0.0 and "time: start-up (imports) [s]" in printed
    assert timing["total_s"] == pytest.approx(sum(v for k, v in timing.items() if k.endswith("_s") and k != "total_s"))
    assert main(["evaluate", str(out / "latest")]) == 0
    assert "ATE [m]" in capsys.readouterr().out
    assert main(["report", str(out)]) == 0
    assert "frames" in capsys.readouterr().out


def test_cli_evaluate_matches_metrics_on_real_tum(trajectories_dir, capsys):
    from voxslam.validation.evaluation import evaluate_files

    est = trajectories_dir / "freiburg1_xyz-rgbdslam.txt"
    ref = trajectories_dir / "freiburg1_xyz-groundtruth.txt"
    m = evaluate_files(est, ref)
    assert m["ate_rmse_m"] == pytest.approx(0.013470089, abs=1e-8)  # evo_ape --align on these files
    assert main(["evaluate", str(est), str(ref)]) == 0
    assert "0.0135" in capsys.readouterr().out
    assert not any("only" in w for w in m["warnings"])


def test_evaluate_says_when_the_reference_covers_little_of_the_estimate(trajectories_dir, tmp_path):
    """Before (probe): a reference covering 48 of the estimate's 788 poses, or every 50th line of
    it, was scored without a word (the 1-frame RPE then over ~1 s steps: 0.0192 against 0.0058 m)."""
    from voxslam.validation.evaluation import evaluate_files

    est = trajectories_dir / "freiburg1_xyz-rgbdslam.txt"
    lines = (trajectories_dir / "freiburg1_xyz-groundtruth.txt").read_text().splitlines()
    sparse = tmp_path / "sparse.txt"
    sparse.write_text("\n".join(line for k, line in enumerate(lines) if k % 50 == 1 or line.startswith("#")) + "\n")
    notes = evaluate_files(est, sparse)["warnings"]
    assert any(n.startswith("only 32 of the estimate's 788 poses have a reference pose within 0.01 s") for n in notes)
    assert any("31 of the RPE's 31 pairs span frames without a scored pose" in n for n in notes)


def test_cli_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    bad.write_text("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n2 0 0 oops 0 0 0 1\n")
    assert main(["evaluate", str(bad), str(bad)]) == 2
    err = capsys.readouterr().err
    assert "line 3" in err and "Traceback" not in err
    assert main(["run", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert "no such file" in capsys.readouterr().err
    with pytest.raises(TrajectoryError):
        voxslam.Trajectory.read_tum(bad)


def test_warm_up_runs_once_per_method_and_changes_no_result(tiny_bag):
    """warm_up runs the method over synthetic frames before a run is timed (the first run on a
    fresh clone compiles its kernels there, reported as timings["compile"]); once per method
    and process, and a run after it gives the same poses, bit for bit."""
    from voxslam.core.config import Config
    from voxslam.data.synthetic import ROOM_SIZE, box_room_frames

    frames = box_room_frames()
    assert len(frames) == 5 and all(f.image_shape == (60, 80) and len(f.pixels) == len(f.points) for f in frames)
    for f in frames:   # every ray ends on a wall of the room, in front of the camera
        world = f.points @ f.gt_pose[:3, :3].T + f.gt_pose[:3, 3]
        assert (f.points[:, 2] > 0).all() and (world > -1e-9).all() and (world < np.array(ROOM_SIZE) + 1e-9).all()
    data = voxslam.open_dataset(tiny_bag)
    real_warm_up = pipeline.warm_up
    pipeline.warm_up = lambda *args, **kwargs: 0.0
    try:   # the same run without any warm-up
        cold = pipeline.run(data, Config(), max_frames=12, progress=False, with_reference=False)
    finally:
        pipeline.warm_up = real_warm_up
    first = pipeline.run(data, Config(), max_frames=12, progress=False, with_reference=False)
    np.testing.assert_array_equal(cold.trajectory.poses, first.trajectory.poses)
    assert "compile" in first.timings and pipeline.warm_up(Config()) == 0.0
    pipeline._WARMED.discard((Config().localization.method, Config().odometry.weak_axes))
    assert pipeline.warm_up(Config()) > 0.0
    again = pipeline.run(data, Config(), max_frames=12, progress=False, with_reference=False)
    assert again.timings["compile"] == 0.0
    np.testing.assert_array_equal(first.trajectory.poses, again.trajectory.poses)


def test_run_warns_of_settings_it_does_not_use(tiny_bag, tmp_path, capsys):
    config = tmp_path / "clean.yaml"
    config.write_text("noise:\n  std: 0.05\n")
    assert main(["run", str(tiny_bag), "--config", str(config), "--max-frames", "3", "--out", str(tmp_path / "r"),
                 "--quiet", "--no-plots"]) == 0
    err = capsys.readouterr().err
    assert f"{config}: noise.std set but unused: the run is clean" in err
    assert main(["run", str(tiny_bag), "--config", str(config), "--noise", "--max-frames", "3", "--out",
                 str(tmp_path / "r"), "--quiet", "--no-plots"]) == 0
    assert "unused" not in capsys.readouterr().err
