"""The built-in simulated sequence: noise model, scene, path, rendering, bag output."""

from __future__ import annotations

import numpy as np
import pytest

from voxslam.core import se3
from voxslam.core.errors import InputError
from voxslam.core import sensor
from voxslam.data.simulator import generate
from voxslam.data.simulator.path import (
    DEFAULT_WAYPOINTS,
    HandheldJitter,
    camera_rotation,
    hand_held_path,
    motion_statistics,
)
from voxslam.data.simulator.render import Renderer
from voxslam.data.simulator.scene import build_default_scene, sample_surface
from voxslam.core.sensor import DepthNoiseModel, apply_depth_noise, axial_sigma

TINY = {"resolution": (80, 60), "surface_spacing": 0.05}


# ----------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def scene():
    return build_default_scene()


@pytest.fixture(scope="module")
def renderer(scene):
    return Renderer(scene)


@pytest.fixture(scope="module")
def default_path():
    """The default route sampled at the default 15 Hz over 60 s, seed 0."""
    stamps = np.arange(int(generate.DEFAULT_DURATION * generate.DEFAULT_RATE) + 1) / generate.DEFAULT_RATE
    return hand_held_path(stamps, np.random.default_rng(np.random.SeedSequence(0).spawn(3)[0]))


@pytest.fixture(scope="module")
def tiny_bags(tmp_path_factory):
    """Tiny sequences: seed 0 twice (4 frames, and a 2-frame prefix), seed 1, noise-free."""
    root, other = tmp_path_factory.mktemp("sim"), tmp_path_factory.mktemp("sim_again")
    return {
        "a": generate.simulate(root / "a", seed=0, n_frames=4, **TINY),
        "a_again": generate.simulate(other / "a", seed=0, n_frames=4, **TINY),
        "prefix": generate.simulate(root / "prefix", seed=0, n_frames=2, **TINY),
        "b": generate.simulate(root / "b", seed=1, n_frames=4, **TINY),
        "clean": generate.simulate(root / "clean", seed=0, n_frames=3, noise=DepthNoiseModel.noise_free(),
                                   resolution=(160, 120), surface_spacing=0.05),
    }


def _frames(bag):
    from voxslam.data.simulator import open_simulated

    with open_simulated(bag) as data:
        return list(data)


# --------------------------------------------------------------- noise model
def test_axial_sigma_is_the_kinect_formula():
    assert axial_sigma(0.4) == pytest.approx(0.0012)
    assert axial_sigma(2.4) == pytest.approx(0.0012 + 0.0019 * 4.0)
    z = np.array([0.5, 1.0, 3.0, 5.0])
    np.testing.assert_allclose(axial_sigma(z), 0.0012 + 0.0019 * (z - 0.4) ** 2)


@pytest.mark.parametrize("z", [0.8, 1.5, 2.5, 4.0])
def test_gaussian_noise_std_matches_sigma(z):
    rng = np.random.default_rng(1)
    depth = np.full((200, 200), z)
    model = DepthNoiseModel(quantize=False)
    noisy = apply_depth_noise(depth, np.ones_like(depth), rng, model)
    err = (noisy - depth)[np.isfinite(noisy)]
    n = err.size
    assert n > 0.99 * depth.size
    # standard error of a std estimate is sigma / sqrt(2n); allow 4 of them
    assert np.std(err) == pytest.approx(axial_sigma(z), rel=4 / np.sqrt(2 * n))
    assert abs(np.mean(err)) < 4 * axial_sigma(z) / np.sqrt(n)


@pytest.mark.parametrize("z", [1.0, 2.0, 3.5])
def test_quantized_noise_keeps_total_sigma_and_lies_on_disparity_grid(z):
    rng = np.random.default_rng(2)
    step = sensor.disparity_step(z)
    # true depths spread over many quantization steps so the grid phase averages out
    depth = z + rng.uniform(-5 * step, 5 * step, (200, 200))
    noisy = apply_depth_noise(depth, None, rng, DepthNoiseModel(edge_rel_jump=0.0))
    ok = np.isfinite(noisy)
    err = (noisy - depth)[ok]
    assert np.std(err) == pytest.approx(axial_sigma(z), rel=0.05)
    disparity = sensor.KINECT_SUBPIXEL * sensor.KINECT_FOCAL_BASELINE / noisy[ok]
    np.testing.assert_allclose(disparity, np.round(disparity), atol=1e-6)


def test_quantization_step_grows_with_depth_squared():
    assert sensor.disparity_step(1.0) == pytest.approx(1.0 / (8 * 580 * 0.075))
    assert sensor.disparity_step(4.0) / sensor.disparity_step(1.0) == pytest.approx(16.0)
    levels = np.unique(sensor.quantize_depth(np.linspace(2.0, 2.1, 1000)))
    assert len(levels) == pytest.approx(0.1 / sensor.disparity_step(2.05), abs=1.5)


def test_range_limits_drop_returns():
    depth = np.array([[0.2, 0.35, 4.9, 5.5, np.nan, 0.0]])
    out = apply_depth_noise(depth, None, np.random.default_rng(0), DepthNoiseModel.noise_free())
    np.testing.assert_array_equal(np.isfinite(out), [[False, True, True, False, False, False]])


def test_grazing_incidence_drops_returns():
    assert sensor.grazing_dropout_probability(np.cos(np.radians(60.0))) == 0.0
    assert sensor.grazing_dropout_probability(np.cos(np.radians(77.5))) == pytest.approx(0.5)
    assert sensor.grazing_dropout_probability(np.cos(np.radians(86.0))) == 1.0
    model = DepthNoiseModel(axial=False, quantize=False, edge_rel_jump=0.0)
    rng = np.random.default_rng(3)
    depth = np.full((100, 100), 2.0)
    kept = {}
    for angle in (0.0, 60.0, 80.0, 88.0):
        cos = np.full_like(depth, np.cos(np.radians(angle)))
        kept[angle] = np.isfinite(apply_depth_noise(depth, cos, rng, model)).mean()
    assert kept[0.0] == 1.0 and kept[60.0] == 1.0
    assert kept[80.0] == pytest.approx(1.0 / 3.0, abs=0.03)  # p(drop) = 10/15 at 80 deg
    assert kept[88.0] == 0.0


def test_depth_discontinuities_drop_both_sides_only():
    depth = np.full((20, 20), 1.0)
    depth[:, 10:] = 3.0
    model = DepthNoiseModel(axial=False, quantize=False, edge_rel_jump=0.03)
    out = apply_depth_noise(depth, None, np.random.default_rng(0), model)
    lost = ~np.isfinite(out)
    assert lost[:, 9].all() and lost[:, 10].all()
    assert not lost[:, :9].any() and not lost[:, 11:].any()
    # a smooth slope (1 mm per pixel) is not an edge
    ramp = 1.0 + 0.001 * np.arange(20)[None, :] + np.zeros((20, 1))
    assert np.isfinite(apply_depth_noise(ramp, None, np.random.default_rng(0), model)).all()


def test_edge_threshold_scales_with_pixel_size():
    assert sensor.edge_rel_jump_for(585.0) == pytest.approx(0.03)
    assert sensor.edge_rel_jump_for(292.5) == pytest.approx(0.06)
    assert DepthNoiseModel().for_focal_length(292.5).edge_rel_jump == pytest.approx(0.06)


def test_noise_is_reproducible_per_generator():
    depth = np.full((30, 40), 2.0)
    a = apply_depth_noise(depth, None, np.random.default_rng(5))
    b = apply_depth_noise(depth, None, np.random.default_rng(5))
    c = apply_depth_noise(depth, None, np.random.default_rng(6))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c, equal_nan=True)


# --------------------------------------------------------------------- scene
def test_scene_has_two_rooms_with_furniture_and_a_doorway(scene):
    kinds = {s.kind for s in scene.solids}
    assert {"table", "shelf", "box", "column", "wall", "floor", "ceiling"} <= kinds
    assert set(scene.rooms) == {"office", "store"}
    # walking through the doorway is possible, walking through the shared wall is not
    door = np.array([[6.07, 2.5, 1.5]])
    wall = np.array([[6.07, 1.0, 1.5]])
    assert scene.in_free_space(door, margin=0.3).all()
    assert not scene.in_free_space(wall).any()
    # every room has furniture standing in it
    for xmin, ymin, xmax, ymax in scene.rooms.values():
        inside = [s for s in scene.solids if s.kind not in ("wall", "floor", "ceiling", "door")
                  and xmin < np.mean(s.footprint()[::2]) < xmax and ymin < np.mean(s.footprint()[1::2]) < ymax]
        assert len(inside) >= 10


def test_grid_accelerated_inside_test_matches_brute_force(scene):
    pts = np.random.default_rng(0).uniform([-0.5, -0.5, -0.2], [11.0, 6.5, 2.8], (20000, 3))
    brute = np.zeros(len(pts), dtype=bool)
    for solid in scene.solids:
        brute |= solid.contains(pts, 0.05)
    np.testing.assert_array_equal(scene.contains(pts, 0.05), brute)


def test_surface_samples_lie_on_visible_mesh_faces(scene, renderer):
    pts = sample_surface(scene, 0.05, np.random.default_rng(0))
    assert scene.distance_to_surface(pts).max() < 1e-9
    # Open3D's float32 distance query agrees within its precision on slender triangles
    assert renderer.distance_to_surface(pts).max() < 5e-4
    # no sample on a hidden face: the outside of the building or inside another solid
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([10.65, 6.0, 2.6])
    assert np.all((pts >= lo - 1e-9) & (pts <= hi + 1e-9))
    assert not scene.contains(pts, margin=-1e-4).any()
    # uniform density: the floor of room A (30 m^2 minus furniture footprints) gets ~1 pt / 25 cm^2
    floor_a = pts[(np.abs(pts[:, 2]) < 1e-6) & (pts[:, 0] < 6.0)]
    assert 0.8 * 30 / 0.05**2 < len(floor_a) < 1.0 * 30 / 0.05**2
    # seeded
    np.testing.assert_array_equal(pts, sample_surface(scene, 0.05, np.random.default_rng(0)))


# ---------------------------------------------------------------------- path
def test_default_path_is_smooth_and_walkable(default_path):
    stats = motion_statistics(default_path)
    assert 55.0 <= stats["duration_s"] <= 65.0
    assert stats["length_m"] > 12.0
    assert stats["max_speed"] <= 0.5
    assert stats["max_angular_speed"] <= 45.0
    assert stats["max_acceleration"] <= 1.5
    # per-frame steps within the real 7-Scenes maxima scaled to 15 Hz (3.6 cm, 2.2 deg at 30 Hz)
    assert stats["max_step_m"] <= 2 * 0.036 and stats["max_step_deg"] <= 2 * 2.2


def test_default_path_revisits_its_start(default_path):
    stats = motion_statistics(default_path)
    assert stats["start_end_distance_m"] < 0.10
    assert stats["start_end_angle_deg"] < 5.0
    # ... after going far away (into the other room)
    far = np.linalg.norm(default_path.positions - default_path.positions[0], axis=1).max()
    assert far > 6.0


def test_default_path_keeps_clear_of_furniture_and_sees_enough(default_path, scene, renderer):
    assert scene.in_free_space(default_path.positions, margin=0.25).all()
    intr = generate.intrinsics_for((80, 60))
    model = DepthNoiseModel().for_focal_length(intr.fx)
    rng = np.random.default_rng(0)
    fractions = []
    for pose in default_path.poses[::5]:
        view = renderer.render(pose, intr)
        fractions.append(np.isfinite(apply_depth_noise(view.depth, view.cos_incidence, rng, model)).mean())
    assert min(fractions) > 0.3
    assert np.median(fractions) > 0.7


def test_jitter_is_small_and_smooth():
    stamps = np.arange(0, 20, 1 / 30)
    rng_seed = 4
    bare = hand_held_path(stamps, np.random.default_rng(rng_seed), jitter=HandheldJitter.none())
    shaky = hand_held_path(stamps, np.random.default_rng(rng_seed))
    offset = np.linalg.norm(shaky.positions - bare.positions, axis=1)
    assert 0.002 < offset.mean() < 0.03
    assert offset.max() < 0.06
    # the jitter itself is smooth: its second difference is tiny at 30 Hz
    diff2 = np.diff(shaky.positions - bare.positions, n=2, axis=0)
    assert np.abs(diff2).max() < 0.002


def test_camera_rotation_convention():
    rot = camera_rotation(90.0, 0.0, 0.0)[0]
    np.testing.assert_allclose(rot @ [0, 0, 1], [0, 1, 0], atol=1e-12)  # optical z = viewing direction
    np.testing.assert_allclose(rot @ [0, 1, 0], [0, 0, -1], atol=1e-12)  # optical y = down
    up = camera_rotation(0.0, 30.0, 0.0)[0] @ [0, 0, 1]
    assert up[2] == pytest.approx(np.sin(np.radians(30.0)))
    assert np.linalg.det(rot) == pytest.approx(1.0)
    assert len(DEFAULT_WAYPOINTS) > 10


# -------------------------------------------------------------------- render
def test_noise_free_render_of_floor_backprojects_onto_the_plane(renderer, scene):
    intr = generate.intrinsics_for((160, 120))
    pose = se3.make_pose(camera_rotation(0.0, -90.0, 0.0)[0], [2.5, 1.2, 1.5])  # looking straight down
    view = renderer.render(pose, intr)
    floor = view.solid_index == scene.names().index("floor")
    assert floor.mean() > 0.5
    world = se3.transform_points(pose, intr.backproject(view.depth)[floor])
    np.testing.assert_allclose(world[:, 2], 0.0, atol=1e-5)
    np.testing.assert_allclose(view.depth[floor], 1.5, atol=1e-5)  # floor is 1.5 m below
    np.testing.assert_allclose(view.cos_incidence[floor].max(), 1.0, atol=1e-3)
    assert np.all((view.colors >= 0) & (view.colors <= 1))


def test_every_rendered_pixel_lies_on_the_scene(renderer, scene, default_path):
    intr = generate.intrinsics_for((80, 60))
    for pose in default_path.poses[[0, 300, 600]]:
        view = renderer.render(pose, intr)
        pts = intr.backproject(view.depth).reshape(-1, 3)
        world = se3.transform_points(pose, pts[np.isfinite(pts[:, 0])])
        assert len(world) == pts.shape[0]  # closed rooms: every ray hits something
        assert scene.distance_to_surface(world).max() < 1e-5  # float32 ray casting


# -------------------------------------------------------------------- output
def test_same_seed_gives_identical_frames(tiny_bags):
    a, a2 = _frames(tiny_bags["a"]), _frames(tiny_bags["a_again"])
    assert len(a) == len(a2) == 4
    for fa, fb in zip(a, a2):
        np.testing.assert_array_equal(fa.points, fb.points)
        np.testing.assert_array_equal(fa.colors, fb.colors)
        np.testing.assert_array_equal(fa.gt_pose, fb.gt_pose)
    # the whole bag is byte-identical (no wall-clock time inside)
    for name in ("a.mcap", "metadata.yaml", generate.SURFACE_FILE):
        assert (tiny_bags["a"] / name).read_bytes() == (tiny_bags["a_again"] / name).read_bytes()


def test_shorter_run_is_a_prefix(tiny_bags):
    a, prefix = _frames(tiny_bags["a"]), _frames(tiny_bags["prefix"])
    assert len(prefix) == 2
    for fa, fp in zip(a, prefix):
        np.testing.assert_array_equal(fa.points, fp.points)


def test_different_seed_gives_different_noise(tiny_bags):
    a, b = _frames(tiny_bags["a"]), _frames(tiny_bags["b"])
    for fa, fb in zip(a, b):
        assert fa.points.shape != fb.points.shape or not np.array_equal(fa.points, fb.points)
        # ... but the same scene along (almost) the same route: jitter is centimetres
        assert se3.translation_distance(fa.gt_pose, fb.gt_pose) < 0.05


def test_frames_are_organized_coloured_and_non_empty(tiny_bags):
    from voxslam.data.simulator import open_simulated

    with open_simulated(tiny_bags["a"]) as data:
        assert len(data) == 4
        assert data.topics["/cloud_in"][0] == "sensor_msgs/msg/PointCloud2"
        assert data.topics["/gt_odom"][0] == "geometry_msgs/msg/PoseWithCovarianceStamped"
        for frame in data:
            assert frame.image_shape == (60, 80)
            assert len(frame) > 0.3 * 80 * 60
            assert np.all(np.isfinite(frame.points))
            assert frame.points[:, 2].min() >= 0.3 - 1e-6 and frame.points[:, 2].max() <= 5.0 + 1e-6
            assert frame.colors is not None and frame.colors.min() >= 0 and frame.colors.max() <= 1
            assert frame.colors.std() > 0.02  # not one flat colour
            assert frame.gt_pose is not None
        stamps = [f.stamp for f in data]
        np.testing.assert_allclose(np.diff(stamps), 1 / generate.DEFAULT_RATE, atol=1e-6)
        meta = data.metadata
        assert meta["seed"] == 0 and meta["frames"] == 4 and meta["resolution"] == [80, 60]
        assert meta["generator_version"] == generate.GENERATOR_VERSION


def test_gt_pose_maps_noise_free_clouds_onto_the_scene(tiny_bags, scene):
    """End to end: bag encoding, pose topic and frame conventions agree with the geometry."""
    from voxslam.data.simulator import open_simulated

    with open_simulated(tiny_bags["clean"]) as data:
        surface = data.reference_surface()
        assert surface.dtype == np.float64 and surface.shape[1] == 3
        for frame in data:
            world = se3.transform_points(frame.gt_pose, frame.points)
            assert scene.distance_to_surface(world).max() < 1e-5  # float32 points in the bag
        assert scene.distance_to_surface(surface).max() < 1e-5  # float32 on disk


def test_bad_arguments_raise_input_errors(tmp_path):
    with pytest.raises(InputError, match="4:3"):
        generate.simulate(tmp_path / "x", resolution=(100, 100))
    with pytest.raises(InputError, match="rate"):
        generate.simulate(tmp_path / "x", rate=0)
    with pytest.raises(InputError, match="n_frames"):
        generate.simulate(tmp_path / "x", n_frames=0)
    with pytest.raises(InputError, match="storage"):
        generate.simulate(tmp_path / "x", storage="ros1")
    assert not (tmp_path / "x").exists()


# --------------------------------------------------------- default sequence
def test_default_sequence_path_honours_data_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("VOXSLAM_DATA_DIR", str(tmp_path))
    assert generate.default_sequence_path() == tmp_path / "sim_default" / "bag"
    monkeypatch.delenv("VOXSLAM_DATA_DIR")
    path = generate.default_sequence_path()
    assert path.parts[-3:] == ("data", "sim_default", "bag")
    assert (path.parent.parent.parent / "voxslam" / "__init__.py").is_file()


def test_default_sequence_is_generated_once_then_cached(monkeypatch, tmp_path, capsys):
    import voxslam
    from voxslam.cli import main

    monkeypatch.setenv("VOXSLAM_DATA_DIR", str(tmp_path))
    monkeypatch.setattr(generate, "DEFAULT_OPTIONS", {**TINY, "n_frames": 3})
    calls = []
    real = generate.simulate
    monkeypatch.setattr(generate, "simulate", lambda *a, **k: calls.append(k) or real(*a, **k))

    data = voxslam.default_dataset(progress=False)
    assert data.name == "sim_default" and len(data) == 3 and len(calls) == 1
    assert data.reference_surface().shape[0] > 10000
    assert generate.is_current(generate.default_sequence_path(), 0)
    voxslam.default_dataset(progress=False)
    assert len(calls) == 1                      # cached
    generate.simulate_default(seed=1, progress=False)
    assert len(calls) == 2                      # another seed regenerates
    assert main(["simulate", "--out", str(tmp_path / "cli_bag"), "--quiet"]) == 0
    assert "wrote simulated sequence to" in capsys.readouterr().out
    assert len(calls) == 3 and generate.is_current(tmp_path / "cli_bag", 0)
    # an interrupted run (no sequence.yaml) counts as missing
    (tmp_path / "cli_bag" / generate.METADATA_FILE).unlink()
    assert not generate.is_current(tmp_path / "cli_bag", 0)


def test_two_callers_at_once_simulate_the_default_sequence_once(monkeypatch, tmp_path, capsys):
    """Before: two processes opening the built-in sequence on a fresh clone at once (two
    notebooks, the tests on two workers) both simulated it, and the second's bag replaced the
    folder the first was reading. The lock makes the second wait, then reuse the first's
    (threads lock separately: flock holds per open file). ``voxslam simulate`` (``force``)
    beside a cache fill waits too; a current cache is read without the lock (a read-only data
    folder keeps working)."""
    import threading

    monkeypatch.setenv("VOXSLAM_DATA_DIR", str(tmp_path))
    monkeypatch.setattr(generate, "DEFAULT_OPTIONS", {**TINY, "n_frames": 2})
    calls, inside, overlapped = [], [], []
    real = generate.simulate

    def counting(*args, **kwargs):
        overlapped.append(bool(inside))
        inside.append(1)
        calls.append(kwargs)
        try:
            return real(*args, **kwargs)
        finally:
            inside.pop()

    monkeypatch.setattr(generate, "simulate", counting)

    def at_once(*calls_kwargs):
        bags, errors = [], []

        def one(kwargs):
            try:
                bags.append(generate.simulate_default(**kwargs))
            except Exception as exc:  # noqa: BLE001 (reported below)
                errors.append(exc)

        threads = [threading.Thread(target=one, args=(kwargs,), daemon=True) for kwargs in calls_kwargs]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=120)
        assert not any(thread.is_alive() for thread in threads), "a caller never got the lock"
        assert not errors, errors
        return bags

    bags = at_once({"progress": False}, {"progress": False})
    assert len(bags) == 2 and bags[0] == bags[1] == generate.default_sequence_path()
    assert len(calls) == 1 and overlapped == [False]
    assert generate.is_current(bags[0], 0)
    lock = bags[0].parent / ".bag.lock"
    assert lock.is_file()
    at_once({"progress": False}, {"progress": False, "force": True})   # a cache fill beside `voxslam simulate`
    assert len(calls) == 2 and overlapped == [False, False]
    lock.unlink()
    assert generate.simulate_default(progress=False) == bags[0] and len(calls) == 2 and not lock.exists()
    # a bag of the user's outside the cache gets no lock file beside it
    generate.simulate_default(tmp_path.parent / f"{tmp_path.name}-mine" / "seq", progress=False)
    assert not (tmp_path.parent / f"{tmp_path.name}-mine" / ".seq.lock").exists()
    assert "waiting" not in capsys.readouterr().err


def test_simulate_replaces_only_a_simulated_sequence(tmp_path, monkeypatch):
    """Before: the sequence was written beside ``out`` and moved onto it, so a folder of the
    user's (or a file) given as ``out`` was deleted. Now only an earlier simulated sequence, an
    empty folder or a new path is written; anything else is refused before any rendering."""
    user = tmp_path / "mine"
    user.mkdir()
    (user / "important.txt").write_text("precious")
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    link = tmp_path / "link"
    link.symlink_to(user)
    monkeypatch.setattr(generate, "Renderer", lambda *a, **k: pytest.fail("rendered before refusing"))
    for out, words in ((user, "holds no simulated sequence"), (a_file, "is not a folder"), (link, "is a symbolic link"),
                       ("", "output path is empty"), ("  ", "output path is empty")):
        with pytest.raises(InputError, match=words):
            generate.simulate(out, seed=0, n_frames=2, **TINY)
        with pytest.raises(InputError, match=words):
            generate.simulate_default(out=out, seed=0, force=True, progress=False)
    with pytest.raises(InputError, match="non-negative integer"):
        generate.simulate(tmp_path / "new", seed=-1, n_frames=2, **TINY)
    assert (user / "important.txt").read_text() == "precious" and a_file.read_text() == "x"
    monkeypatch.undo()
    first = generate.simulate(tmp_path / "sim", seed=0, n_frames=2, **TINY)
    again = generate.simulate(first, seed=1, n_frames=2, **TINY)   # an earlier simulated sequence: replaced
    assert generate.read_metadata(again)["seed"] == 1
    empty = tmp_path / "empty"
    empty.mkdir()
    assert generate.read_metadata(generate.simulate(empty, seed=0, n_frames=2, **TINY))["seed"] == 0
    # Before: any folder whose sequence.yaml read as a mapping was replaced, with what else it held
    # (a project folder with its own sequence.yaml; a simulated one the user put notes in)
    project = tmp_path / "project"
    (project / "recordings").mkdir(parents=True)
    (project / "sequence.yaml").write_text("shots:\n  - intro\n")
    (project / "recordings" / "take1.bag").write_text("x")
    (first / "notes.txt").write_text("mine")
    for out, words in ((project, "no sequence.yaml written by the simulator"), (first, "1 other file.*notes.txt")):
        with pytest.raises(InputError, match=words):
            generate.simulate(out, seed=2, n_frames=2, **TINY)
    assert (project / "recordings" / "take1.bag").read_text() == "x" and (first / "notes.txt").read_text() == "mine"
    assert generate.read_metadata(first)["seed"] == 1
