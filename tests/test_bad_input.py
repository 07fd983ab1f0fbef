"""Bad input and concurrency: a clear error before any work, and no run ever lost.

Each test reproduces one defect found by trying unusual input (issue "Nothing lost,
nothing silently wrong"); the comment says what happened before.
"""

from __future__ import annotations

import json
import os
import threading
import warnings

import numpy as np
import pytest

import voxslam
from voxslam import pipeline
from voxslam.cli import main
from voxslam.core.config import load_config
from voxslam.core.errors import ConfigError, DatasetError, DatasetWarning, InputError, ResultsError, TrajectoryError
from voxslam.core.frame import Frame
from voxslam.core.trajectory import Trajectory
from voxslam.validation import results


@pytest.fixture(scope="module")
def small_result(tmp_path_factory):
    from voxslam.data.simulator import simulate

    bag = simulate(tmp_path_factory.mktemp("sim") / "bag", seed=5, n_frames=12, resolution=(80, 60))
    config = load_config("thesis")
    return pipeline.run(voxslam.open_dataset(bag), config, progress=False)


def test_two_runs_finishing_in_the_same_instant_both_survive(small_result, tmp_path, monkeypatch):
    """Before: run folders were named to the second; the second rename failed with
    'Directory not empty' and deleted that run's results."""
    monkeypatch.setattr(results, "run_folder_name", lambda name, now=None: "20260101-000000.000_same")
    folders, errors = [], []

    def write():
        try:
            folders.append(results.write_results(small_result, tmp_path))
        except Exception as exc:  # pragma: no cover - the failure this test guards against
            errors.append(exc)

    threads = [threading.Thread(target=write) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert len(set(folders)) == 3
    for folder in folders:
        assert json.loads((folder / "metrics.json").read_text())["frames"] == small_result.frames
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no partial folder or stray link left


def test_run_folder_names_are_unique_within_a_second_and_sort_by_time():
    a = results.run_folder_name("x", now=1_700_000_000.001)
    b = results.run_folder_name("x", now=1_700_000_000.002)
    c = results.run_folder_name("x", now=1_700_000_001.0)
    assert a != b and sorted([c, b, a]) == [a, b, c]
    # a window of frames reads as one (before: sim_seed1_10_901_ for --first-frame 10)
    assert results.run_folder_name("sim_seed1[10:901]", 0).endswith("_sim_seed1_10-901")
    assert results.run_folder_name("s[0:120][without 50:80]+noise", 0).endswith("_s_0-120_without_50-80_noise")


def test_names_longer_than_the_file_system_takes(tmp_path):
    """Before: a dataset named by 250 characters ran every frame, then the results folder's
    temporary name was too long (a traceback, the results lost); an --out component of 300
    characters was a raw OSError."""
    long = "b" * 250
    name = results.run_folder_name(long, 0)
    assert len(name) < 160 and name.endswith(name[-8:]) and name != results.run_folder_name("b" * 249, 0)
    assert results.run_folder_name("short", 0).endswith("_short")
    wide = results.run_folder_name("é" * 200, 0)   # two bytes a character: the limit is in bytes
    assert len(wide.encode()) < 160 and wide.split("_", 1)[1].startswith("é" * 55)
    folder = tmp_path / name
    folder.mkdir()   # the temporary '.partial-<name>-XXXXXXXX' fits too
    (tmp_path / f".partial-{name}-abcdefgh").mkdir()
    with pytest.raises(ResultsError, match="cannot write results there: File name too long; set --out"):
        results.check_output_root(tmp_path / ("a" * 300))


def test_out_that_is_a_file_fails_before_any_work(tmp_path, capsys, monkeypatch):
    """Before: the run computed everything, then a traceback (NotADirectoryError); an empty
    --out ran the whole sequence (64 s) before its error (Path("") is the current folder)."""

    def no_work(*args, **kwargs):
        raise AssertionError("the run started before --out was checked")

    monkeypatch.setattr(pipeline, "run", no_work)
    target = tmp_path / "notafolder"
    target.write_text("keep me")
    assert main(["run", "--out", str(target), "--quiet"]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert target.read_text() == "keep me"
    assert main(["run", "--out", str(target / "sub"), "--quiet"]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert main(["run", "--out", "", "--quiet"]) == 2   # not the current folder by accident
    assert "--out is empty" in capsys.readouterr().err
    run = tmp_path / "results" / "20261224-000000.000_sim"   # a run folder is not where run folders go
    run.mkdir(parents=True)
    (run / "metrics.json").write_text("{}")
    (run / "config.yaml").write_text("seed: 0\n")
    assert main(["run", "--out", str(run), "--quiet"]) == 2
    assert "is the run folder of an earlier run" in capsys.readouterr().err
    assert sorted(p.name for p in run.iterdir()) == ["config.yaml", "metrics.json"]
    dangling = tmp_path / "to_a_disk_not_mounted"
    dangling.symlink_to(tmp_path / "mnt" / "results")   # was "cannot create the results folder: File exists"
    assert main(["run", "--out", str(dangling), "--quiet"]) == 2
    assert "is a symbolic link to" in capsys.readouterr().err and not (tmp_path / "mnt").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_out_fails_before_any_work(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert main(["run", "--out", str(ro), "--quiet"]) == 2
        assert "not writable" in capsys.readouterr().err
    finally:
        ro.chmod(0o755)


@pytest.mark.parametrize("kind", ["folder", "file", "link"])
def test_latest_that_is_not_our_symlink_is_never_replaced(tmp_path, kind, capsys, small_result):
    """Before: OUT/latest as a folder gave a traceback after the run (and a stray
    .latest.<pid> link); as a regular file it was silently replaced, and so was a link of the
    user's to a file elsewhere (voxslam's own links name a run folder beside them)."""
    latest = tmp_path / "latest"
    if kind == "folder":
        latest.mkdir()
        (latest / "mine.txt").write_text("mine")
    elif kind == "file":
        latest.write_text("mine")
    else:
        elsewhere = tmp_path.parent / f"{tmp_path.name}-notes.txt"
        elsewhere.write_text("mine")
        latest.symlink_to(elsewhere)
    assert main(["run", "--out", str(tmp_path), "--quiet"]) == 2
    assert "is not the symlink voxslam keeps there" in capsys.readouterr().err
    with pytest.raises(ResultsError):
        results.write_results(small_result, tmp_path)
    assert (latest / "mine.txt" if kind == "folder" else latest).read_text() == "mine"
    assert kind != "link" or latest.readlink() == elsewhere
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest"]  # nothing half-written left


@pytest.mark.parametrize("argv, flag", [
    (["run", "--stride", "0"], "--stride"),
    (["run", "--max-frames", "0"], "--max-frames"),
    (["sweep", "spec.yaml", "--workers", "-2"], "--workers"),
    (["sweep", "spec.yaml", "--threads", "-1"], "--threads"),
])
def test_loose_numbers_are_refused_naming_the_flag(argv, flag, capsys):
    """Before: --stride 0 meant 1, --max-frames 0 said 'the dataset yielded no frames',
    --workers -2 was accepted."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert flag in capsys.readouterr().err


def test_report_of_a_metrics_file_that_is_not_an_object(tmp_path, capsys):
    """Before: a traceback (AttributeError: 'list' object has no attribute 'get')."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.json").write_text("[1, 2, 3]\n")
    assert main(["report", str(run)]) == 2
    assert "expected a JSON object of metrics" in capsys.readouterr().err


def test_report_of_many_runs_skips_a_damaged_one_and_names_a_missing_folder(tmp_path, capsys):
    """Before: one bad metrics.json failed the report of every run; a path that does not exist
    said 'no results folders found'."""
    for name, text in (("a_good", '{"frames": 10, "ate_rmse_m": 0.05}'), ("b_broken", "{not json"),
                       ("c_good", '{"frames": 12, "ate_rmse_m": 0.07}')):
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.json").write_text(text)
    assert main(["report", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert "a_good" in captured.out and "c_good" in captured.out and "b_broken" not in captured.out
    assert "b_broken" in captured.err and "not valid JSON" in captured.err and "left out of the table" in captured.err
    assert main(["report", str(tmp_path / "b_broken")]) == 2   # that run alone: an error, as before
    assert main(["report", str(tmp_path / "nowhere")]) == 2
    assert "no such folder" in capsys.readouterr().err
    # a sweep's out folder: its run folders sit one level deeper (before: only 'no results folders')
    sweep_out = tmp_path / "sweep"
    run = sweep_out / "runs" / "0123abcd" / "20260101-000000.000_x"
    run.mkdir(parents=True)
    (run / "metrics.json").write_text('{"frames": 3}')
    (run.parent / "latest").symlink_to(run.name)
    (sweep_out / "sweep.parquet").write_bytes(b"")
    assert main(["report", str(sweep_out)]) == 2
    err = capsys.readouterr().err
    assert "it is a sweep's folder: its table (sweep.parquet)" in err and "runs/0123abcd" in err


def test_sweep_whose_out_is_a_file(tmp_path, capsys):
    """Before: a traceback (FileExistsError) from mkdir."""
    (tmp_path / "out").write_text("not a folder")
    spec = tmp_path / "spec.yaml"
    spec.write_text(f"name: t\nbase: thesis\ndatasets: [default]\nseeds: [0]\nmax_frames: 1\nout: {tmp_path / 'out'}\n"
                    "run_folders: false\n", encoding="utf-8")
    assert main(["sweep", str(spec), "--cell", "noise", "--workers", "0", "--quiet"]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert (tmp_path / "out").read_text() == "not a folder"


@pytest.fixture(scope="module")
def partly_paired_bag(tmp_path_factory):
    """12 simulated clouds whose ground-truth poses start 1 ms after the first cloud (so,
    with the thesis's 'latest pose at or before' pairing, the first cloud has none)."""
    from _bag_helpers import BagBuilder

    from voxslam.data.simulator import simulate

    sim = simulate(tmp_path_factory.mktemp("sim12") / "bag", seed=7, n_frames=12, resolution=(80, 60))
    builder = BagBuilder("mcap")
    for frame in voxslam.open_dataset(sim):
        builder.cloud("/cloud", frame.stamp, frame.points)
        builder.pose_stamped("/pose", frame.stamp + (1e-3 if frame.index == 0 else 0.0), frame.gt_pose)
    return builder.write(tmp_path_factory.mktemp("partial") / "bag")


def test_one_unpaired_frame_keeps_every_metric(partly_paired_bag, tmp_path, capsys):
    """Before: 11 of 12 clouds paired, yet ATE, RPE and the map metrics were all blank, no
    groundtruth files were written, and the only warning was inside metrics.json."""
    data = voxslam.open_dataset(partly_paired_bag)
    result = pipeline.run(data, load_config("thesis"), progress=False)
    assert result.frames == 12 and result.frames_without_ground_truth == 1
    with pytest.warns(DatasetWarning, match="1 of 12 frames have no ground-truth pose"):
        m = result.metrics()
    assert m["frames_without_ground_truth"] == 1
    for key in ("ate_rmse_m", "rpe_trans_rmse_m", "chamfer_est_to_ref_m"):
        assert m[key] == m[key], key  # not NaN
    assert any("1 of 12 frames have no ground-truth pose" in w for w in m["warnings"])

    assert main(["run", str(partly_paired_bag), "--config", "thesis", "--out", str(tmp_path), "--quiet",
                 "--no-plots"]) == 0
    err = capsys.readouterr().err
    assert "1 of 12 frames have no ground-truth pose" in err
    run = tmp_path / "latest"
    gt_lines = (run / "groundtruth_tum.txt").read_text().splitlines()
    assert len(gt_lines) == 11 and len((run / "trajectory_tum.txt").read_text().splitlines()) == 12
    assert not (run / "groundtruth_kitti.txt").exists()  # KITTI pairs by line: not written when frames lack one
    saved = json.loads((run / "metrics.json").read_text())
    assert saved["ate_rmse_m"] is not None and saved["frames_without_ground_truth"] == 1


def test_a_frame_refuses_8_bit_colours_a_nan_stamp_and_a_transposed_pose():
    """Before: uint8 colours (0-255) made the default's trajectory about 29x worse, a NaN stamp
    failed only when the results were written, and a transposed gt_pose gave a wrong ATE."""
    frame = voxslam.default_dataset(progress=False, limit=2)[1]

    def rebuilt(**changes):
        args = dict(index=frame.index, stamp=frame.stamp, points=frame.points, colors=frame.colors,
                    gt_pose=frame.gt_pose)
        args.update(changes)
        return Frame(**args)

    for changes, words in ((dict(colors=(frame.colors * 255).astype(np.uint8)), "divide 8-bit colours by 255"),
                           (dict(colors=frame.colors * 255), "colors must be RGB in"),
                           (dict(stamp=float("nan")), "stamp must be a finite"),
                           (dict(gt_pose=frame.gt_pose.T), "looks transposed")):
        with pytest.raises(InputError, match=words):
            rebuilt(**changes)
    assert rebuilt(colors=np.clip(frame.colors * 1.05, 0, 1.05)).colors is not None   # a slight overshoot is kept


def test_run_arguments_are_checked_by_name():
    """Before: seed=-1 failed deep in numpy, seed=1.7 ran as 1, max_frames=0 blamed the dataset,
    config='thesis' was an AttributeError, a list of arrays an AttributeError, and frames whose
    stamps go backwards ran without a word (a trajectory file evaluated by time mis-associates)."""
    frames = list(voxslam.default_dataset(progress=False, limit=6))
    run = lambda data=frames, **kw: pipeline.run(data, with_reference=False, progress=False, **kw)  # noqa: E731
    for kw, words in ((dict(seed=-1, noise=True), "seed must be a whole number >= 0"),
                      (dict(seed=1.7), "seed must be a whole number"),
                      (dict(max_frames=0), "max_frames must be a whole number >= 1"),
                      (dict(max_frames="5"), "max_frames must be"),
                      (dict(config=5), "config must be a Config, a shipped name"),
                      (dict(noise="off"), "noise must be True or False")):   # "off" was true: the run was noisy
        with pytest.raises(InputError, match=words):
            run(**kw)
    with pytest.raises(InputError, match="item 0 of the dataset is a ndarray, not a voxslam Frame"):
        run([f.points for f in frames])
    backwards = frames[:3] + [frames[1]] + frames[4:]
    with pytest.warns(DatasetWarning, match="the stamps go backwards"):
        assert run(backwards).frames == len(backwards)
    assert run(frames, config="thesis").config.localization.method == "thesis"


def test_default_dataset_names_an_option_it_does_not_take():
    """Before: ``default_dataset(intrinsics=...)`` was a TypeError from BagDataset.__init__."""
    with pytest.raises(voxslam.core.errors.DatasetError, match=r"--intrinsics \(intrinsics=\) does not apply"):
        voxslam.default_dataset(intrinsics="kinect")


def test_python_values_that_lose_their_meaning_silently_are_refused():
    """Found by a bad-input probe (stop 38): each of these ran, read or scored something else."""
    with pytest.raises(ConfigError, match=r"Config\(map=...\) must be a MapConfig"):
        voxslam.Config(map=5)              # ran until asdict() failed mid-run
    with pytest.raises(ConfigError, match="seed = -1 is out of range"):
        voxslam.Config(seed=-1)
    assert voxslam.Config(seed=np.int64(3)).seed == 3
    with pytest.raises(TrajectoryError, match="poses must be numbers, got NoneType None"):
        Trajectory([0.0], np.array([[None] * 4] * 4))   # became all-NaN poses
    with pytest.raises(TrajectoryError, match="stamps must be numbers"):
        Trajectory(["x"], np.eye(4))
    with pytest.raises(TrajectoryError, match="4x4 new_world_T_world"):
        Trajectory([0.0], np.eye(4)).transformed(np.eye(3))
    with pytest.raises(DatasetError, match="takes the path of a bag or RGB-D folder"):
        voxslam.open_dataset(None)
    data = voxslam.default_dataset(progress=False, limit=5)
    with pytest.raises(IndexError, match=r"frame -6 out of range \(dataset has 5 frames"):
        data[-6]                          # said "frame -1"
    assert data[np.array(3)].index == 3 and len(Trajectory(np.array([0.0, 1.0], dtype=object), np.eye(4)[None].repeat(2, 0))) == 2
    with pytest.raises(TypeError, match="integer positions"):
        data[1.5:3]

    class OldStyle(voxslam.data.Dataset):   # random access the way the contract said before frame_at
        name = "old"

        def __len__(self):
            return 5

        def __iter__(self):
            return iter(data)

        def __getitem__(self, i):
            return data[self.position(i)]

    with pytest.raises(TypeError, match="overrides __getitem__, which takes no slices; give its random access as frame_at"):
        OldStyle()[1:3]


@pytest.mark.parametrize("where", [0, 3])
def test_a_coloured_frame_without_a_valid_point_is_skipped_not_a_crash(where):
    """Before: a coloured organized frame with every pixel invalid (a covered sensor in an RGB-D
    bag) crashed the default method in its preprocessing (``cannot reshape array of size 0``);
    a frame without colour was skipped. Now it is skipped either way, first frame or later."""
    from voxslam.data.synthetic import box_room_frames
    frames = box_room_frames(6)
    f = frames[where]
    frames[where] = Frame(points=np.zeros((0, 3)), stamp=f.stamp, index=f.index, gt_pose=f.gt_pose,
                          colors=np.zeros((0, 3)), pixels=np.zeros(0, dtype=np.int64), image_shape=f.image_shape)
    with warnings.catch_warnings():   # the synthetic room's low fitness after it is not the point here
        warnings.simplefilter("ignore", DatasetWarning)
        result = pipeline.run(frames, voxslam.Config(), with_reference=False, progress=False)
    assert result.steps[where].branch == "skipped" and result.steps[where].flagged
    assert sum(s.branch == "skipped" for s in result.steps) == 1 and np.isfinite(result.trajectory.poses).all()


def test_a_run_whose_registrations_were_all_rejected_is_refused_naming_the_test():
    """Before: ``odometry.min_fitness: 1.0`` (allowed) rejected 84 of 90 7-Scenes registrations and the
    run exited 0 with an ATE of the motion prior's poses, without a word. Now a run with every
    registration after the first rejected is refused, naming the test and its key."""
    from voxslam.data.synthetic import box_room_frames
    config = voxslam.Config().with_overrides({"odometry.min_fitness": 1.0, "odometry.max_correction": 1e-6})
    with pytest.raises(DatasetError, match=r"5 of the 5 frames after the first had their registration rejected.*"
                                           r"(odometry.min_fitness|odometry.max_correction)"):
        pipeline.run(box_room_frames(6), config, with_reference=False, progress=False)


def test_mostly_rejected_registrations_warn_with_the_most_frequent_test():
    from voxslam.localization.base import Branch, StepResult
    from voxslam.pipeline import _check_registered

    def step(i, branch, rejection=""):
        return StepResult(index=i, stamp=float(i), pose=np.eye(4), branch=branch, flagged=bool(rejection),
                          rejection=rejection)

    steps = [step(0, Branch.INIT), step(1, Branch.TRACKING)] + [
        step(i, Branch.FALLBACK, "low fitness 0.50 < odometry.min_fitness 0.6") for i in range(2, 6)] + [
        step(6, Branch.RESET, "high RMSE 0.100 m > 0.050 m (1 x map.voxel_size)")]
    with pytest.warns(DatasetWarning, match=r"5 of the 6 frames after the first.*4 by 'low fitness', e\.g\. frame 2"):
        _check_registered("seq", steps)
    _check_registered("seq", steps[:2] + steps[6:] + [step(7, Branch.TRACKING)] * 2)   # a minority: no warning


def test_frames_the_outlier_filter_empties_name_its_settings():
    """Before: thesis.outlier_nb_neighbors 1 (allowed) removed every point and the error blamed the
    sensor range, the depth's units and the intrinsics."""
    from voxslam.data.synthetic import box_room_frames
    config = voxslam.load_config("thesis").with_overrides({"thesis.outlier_nb_neighbors": 1})
    with pytest.raises(DatasetError, match=r"the outlier filter left 0 of \d+ \(thesis.outlier_nb_neighbors 1"):
        pipeline.run(box_room_frames(4), config, with_reference=False, progress=False)
