import pytest

from voxslam.core.config import CONFIG_DIR, MOVED_KEYS, Config, config_from_dict, load_config, unused_settings
from voxslam.core.errors import ConfigError


def test_thesis_values_exactly():
    cfg = load_config("thesis")
    t = cfg.thesis
    assert cfg.map.voxel_size == 0.05                       # frames are downsampled to it
    assert t.normal_radius_factor == 15 and (t.outlier_nb_neighbors, t.outlier_std_ratio) == (20, 2.0)
    assert (cfg.noise.mean, cfg.noise.std, cfg.noise.probability) == (0.0, 0.01, 0.3)
    assert (t.check_every, t.min_fitness, t.max_rmse) == (3, 0.98, 0.02)
    assert (t.max_step_distance, t.max_step_angle_deg, t.correspondence_distance) == (0.06, 1.0, 0.2)
    assert t.icp_method == "point_to_plane"
    kf = cfg.keyframe
    assert (kf.min_distance, kf.min_angle_deg, kf.novelty_threshold) == (0.10, 3.0, 0.05)
    assert cfg.localization.method == "thesis" and not cfg.loop_closure.enabled


def test_thesis_constants_are_the_thesis_values():
    from voxslam.core.config import IcpConfig
    from voxslam.localization import thesis as T

    assert (T.FRAME_MIN_RANGE, T.FRAME_MAX_RANGE) == (0.0, 0.0)       # the thesis crops no frame
    assert (T.MAP_CROP_HALF_EXTENT, T.NOVELTY_MAX_SAMPLES, T.NORMAL_MAX_NN) == (5.0, 2000, 30)
    icp = IcpConfig()
    assert (icp.max_iterations, icp.relative_fitness, icp.relative_rmse) == (50, 1e-3, 1e-3)
    prep = T.frame_preprocessing(load_config("thesis"))
    assert (prep.voxel_size, prep.normal_radius_factor, prep.max_range) == (0.05, 15.0, 0.0)


def test_default_yaml_is_config():
    assert load_config("default") == Config()


def test_every_shipped_config_loads():
    for path in CONFIG_DIR.glob("*.yaml"):
        load_config(path)


def test_few_fields():
    rows = Config.describe()
    assert len(rows) <= 56   # 55: odometry.local_map_keyframes (stop 36: 7-Scenes 0.029 -> 0.023 m at 15);
    # 56: map.max_memory_gb (stop 42: a 1 mm map is refused with its settings before it exhausts the RAM)
    assert {r["key"].split(".")[0] for r in rows} == {
        "seed", "localization", "sensor", "noise", "map", "keyframe", "thesis", "odometry", "loop_closure",
        "nav_grid"}


def test_unknown_key_names_key_and_file(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("keyframe:\n  min_distnce: 0.2\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert "keyframe.min_distnce" in msg and str(path) in msg and "min_distance" in msg


@pytest.mark.parametrize("text, expected", [
    ("preprocess:\n  voxel_size: 0.1\n", "preprocess.voxel_size was merged into map.voxel_size"),
    ("frame_to_frame:\n  check_every: 2\n", "frame_to_frame.check_every was renamed: use thesis.check_every"),
    ("icp:\n  method: point_to_point\n", "icp.method was renamed: use thesis.icp_method"),
    ("map:\n  max_range: 4.0\n", "map.max_range was renamed: use sensor.max_range"),
    ("odometry:\n  max_iterations: 10\n", ("odometry.max_iterations is now the constant MAX_ITERATIONS = 30 in "
                                           "module voxslam.localization.odometry.localizer")),
    ("loop_closure:\n  voxel_size: 0.0\n", "loop_closure.voxel_size was merged into map.voxel_size"),
    ("icp:\n  nonsense: 1\n", "section 'icp' was removed"),
])
def test_old_keys_name_their_new_key(tmp_path, text, expected):
    _assert_refused(tmp_path / "old.yaml", text, expected)


def _assert_refused(path, text: str, expected: str) -> None:
    """Loading a config file holding ``text`` raises a ConfigError naming the file and saying ``expected``."""
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert expected in str(err.value) and str(path) in str(err.value)


def test_old_keys_in_overrides():
    with pytest.raises(ConfigError, match="use thesis.min_fitness"):
        Config().with_overrides({"frame_to_frame.min_fitness": 0.9})
    with pytest.raises(ConfigError, match="no longer configurable"):
        Config().with_overrides({"loop_closure.ransac_max_iterations": 10})


def test_moved_constants_have_the_stated_values():
    """Every 'is now the constant X = v in module M' message is true."""
    import importlib
    import re

    for key, text in MOVED_KEYS.items():
        m = re.match(r"is now the constant (\w+) = (.+) in module ([\w.]+);", text)
        if not m:
            continue
        name, value, module = m.groups()
        if module == "voxslam.core.config.IcpConfig":
            from voxslam.core.config import IcpConfig
            actual = getattr(IcpConfig(), name)
        else:
            actual = getattr(importlib.import_module(module), name)
        assert repr(actual) == value, key


def test_out_of_range_names_allowed_range(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("map:\n  prob_hit: 1.2\n")
    with pytest.raises(ConfigError, match=r"map.prob_hit.*0.5 < value < 1.0"):
        load_config(path)


@pytest.mark.parametrize(
    "data",
    [
        {"map": {"voxel_size": "big"}},
        {"map": {"ray_casting": 1}},
        {"thesis": {"check_every": 2.5}},
        {"thesis": {"icp_method": "magic"}},
        {"map": {"clamp_min": 0.6}},
        {"sensor": {"min_range": 6.0, "max_range": 5.0}},
        {"nav_grid": {"min_height": 1.0, "max_height": 0.5}},
        {"nav_grid": {"max_height": 0.0}},
        {"odometry": {"voxel_factor": 0.0}},
        {"noise": 3},
        {"seed": -1},
    ],
)
def test_bad_values(data):
    with pytest.raises(ConfigError):
        config_from_dict(data, source="test.yaml")


def test_not_yaml(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("a: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(path)


def test_partial_yaml_keeps_defaults_and_roundtrips(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("keyframe:\n  min_distance: 0.25\n")
    cfg = load_config(path)
    assert cfg.keyframe.min_distance == 0.25
    assert cfg.keyframe.min_angle_deg == Config().keyframe.min_angle_deg
    cfg.save(tmp_path / "resolved.yaml")
    assert load_config(tmp_path / "resolved.yaml") == cfg


def test_overrides_and_unknown_name():
    cfg = Config().with_overrides({"keyframe.min_distance": 0.3, "seed": 7})
    assert cfg.keyframe.min_distance == 0.3 and cfg.seed == 7
    with pytest.raises(ConfigError):
        Config().with_overrides({"nosuch.key": 1})
    with pytest.raises(ConfigError, match="shipped"):
        load_config("nosuchname")


def test_describe_lists_every_field_with_doc():
    rows = Config.describe()
    assert all(r["doc"] for r in rows)
    assert any(r["key"] == "map.prob_hit" for r in rows)


def test_exponent_without_a_dot_is_a_number(tmp_path):
    """YAML 1.1 (PyYAML) reads ``5e-2`` as text; a config file means the number."""
    path = tmp_path / "c.yaml"
    path.write_text("map:\n  voxel_size: 5e-2\nsensor:\n  max_range: 4E0\nseed: 1e1\n")
    cfg = load_config(path)
    assert cfg.map.voxel_size == 0.05 and cfg.sensor.max_range == 4.0 and cfg.seed == 10
    assert isinstance(cfg.seed, int)


def test_quoted_number_names_key_and_suggests_the_number(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text('map:\n  voxel_size: "0.05"\n')
    with pytest.raises(ConfigError, match=r"c.yaml: map.voxel_size = '0.05'.*write it as the number 0.05"):
        load_config(path)
    with pytest.raises(ConfigError) as info:
        config_from_dict({"map": {"voxel_size": "big"}}, source="t.yaml")
    assert "write it as the number" not in str(info.value)


@pytest.mark.parametrize("text, key, value", [
    ("noise:\n  mean: -.5\n", "noise.mean", -0.5),
    ("noise:\n  mean: +.5\n", "noise.mean", 0.5),
    ("seed: 010\n", "seed", 10),          # YAML 1.1 would read octal 8
    ("seed: 0o10\n", "seed", 8),
    ("seed: 0x10\n", "seed", 16),
    ("seed: 1_000\n", "seed", 1000),
    ("map:\n  voxel_size: 1.0e-1\n", "map.voxel_size", 0.1),
])
def test_yaml_numbers_are_yaml_1_2s(tmp_path, text, key, value):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    section, _, name = key.rpartition(".")
    cfg = load_config(path)
    got = getattr(getattr(cfg, section), name) if section else getattr(cfg, name)
    assert got == value and type(got) is type(value)


@pytest.mark.parametrize("text, message", [
    ("seed: 1:30\n", "seed = '1:30' has the wrong type"),       # YAML 1.1 would read base 60: 90
    ("sensor:\n  max_range: inf\n", "YAML spells infinity .inf"),
    ("seed: '3'\n", "write it as the number 3, without quotes"),
    ("loop_closure:\n  optimize: off\n", "quote the word"),
    ("seed: 1\nseed: 2\n", "found the key 'seed' twice (line 1 column 1 and line 2 column 1)"),
    ("map: {voxel_size: 0.05, voxel_size: 0.1}\n", "found the key 'voxel_size' twice"),   # on one line
    ("seed: 0o_\n", "seed = '0o_' has the wrong type"),    # no digits: text, not a crash
    ("seed: !!int 0b1\n", "not valid YAML"),
    ("map:\n  voxel_size: 0.1\nmap:\n  prob_hit: 0.8\n", "found the key 'map' twice"),
    ("0\n", "the top level must be a mapping"),
    ("[]\n", "the top level must be a mapping"),
])
def test_yaml_surprises_are_errors_naming_the_key(tmp_path, text, message):
    _assert_refused(tmp_path / "c.yaml", text, message)


def test_an_empty_or_comment_only_config_is_the_default(tmp_path):
    for text in ("", "# nothing set\n", "map:\n"):
        path = tmp_path / "c.yaml"
        path.write_text(text)
        assert load_config(path) == Config()


def test_config_paths_and_keys_that_look_right_but_are_not(tmp_path):
    with pytest.raises(ConfigError, match="is a folder, not a config file"):
        load_config(tmp_path)
    with pytest.raises(ConfigError, match="--config thesis"):
        load_config("thesis.yaml")   # the shipped name with a suffix, from a folder without that file
    with pytest.raises(ConfigError, match="in a file nest it: 'map:' then '  voxel_size: ...'"):
        config_from_dict({"map.voxel_size": 0.1}, source="c.yaml")


def test_what_dump_yaml_writes_reads_back_the_same(tmp_path):
    """Strings that look like YAML 1.2 numbers are quoted when written (PyYAML's dumper follows
    YAML 1.1, which would write 08 or 1e3 bare), so saved specs and configs read back as written."""
    from voxslam.core.fileio import dump_yaml, read_yaml
    data = {"name": "08", "a": "1e3", "b": "+.5", "c": "0o17", "d": 8, "e": 0.05, "f": "online", "g": [1.5e-7, "010"]}
    path = tmp_path / "d.yaml"
    path.write_text(dump_yaml(data))
    assert read_yaml(path) == data
    cfg = Config().with_overrides({"seed": 8})
    path.write_text(cfg.to_yaml())
    assert load_config(path) == cfg


def test_a_section_override_merges_into_the_base_section():
    """Before: ``{"loop_closure": {"optimize": "online"}}`` replaced the whole section, so the
    thesis config's ``loop_closure.enabled: false`` silently became the default ``true`` (in
    sweep grids too)."""
    thesis = load_config("thesis")
    assert thesis.loop_closure.enabled is False
    merged = thesis.with_overrides({"loop_closure": {"optimize": "end"}})
    assert merged.loop_closure.enabled is False and merged.loop_closure.optimize == "end"
    assert thesis.with_overrides({"localization": {}}).localization.method == thesis.localization.method
    for bad, words in (({"loop_closure": None}, "is a config section"), ({1: 5}, "is not a string"),
                       ([("seed", 1)], "must be a dict")):
        with pytest.raises(ConfigError, match=words):
            thesis.with_overrides(bad)


def test_load_config_names_what_it_takes():
    with pytest.raises(ConfigError, match="takes a YAML path or a shipped name.*got int"):
        load_config(5)
    with pytest.raises(ConfigError, match="for a dict use config_from_dict"):
        load_config({"seed": 1})
    assert load_config(Config()) == Config()


def test_unused_settings_name_the_keys_that_do_nothing_in_the_run():
    assert unused_settings(Config(), noise=False) == [] and unused_settings(load_config("thesis"), noise=False) == []
    noisy = Config().with_overrides({"noise.std": 0.05, "noise.probability": 1.0})
    (line,) = unused_settings(noisy, noise=False)
    assert line.startswith("noise.std, noise.probability set but unused") and "--noise" in line
    assert unused_settings(noisy, noise=True) == []
    thesis = load_config("thesis").with_overrides({"odometry.local_map_keyframes": 9, "loop_closure.node_distance": 0.5})
    lines = unused_settings(thesis, noise=True)
    assert len(lines) == 2 and "odometry.local_map_keyframes" in lines[0] and "uses thesis" in lines[0]
    assert "loop_closure.node_distance" in lines[1] and "enabled is false" in lines[1]
    (line,) = unused_settings(Config().with_overrides({"thesis.check_every": 5}), noise=False)
    assert "thesis.check_every" in line and "uses local_map" in line
    (line,) = unused_settings(Config().with_overrides({"loop_closure.node_distance": 0.5}), noise=False, in_map=True)
    assert "loop_closure.node_distance" in line and "saved map" in line
    assert unused_settings(Config().with_overrides({"loop_closure.node_distance": 0.5}), noise=False) == []
    # before: keys under an odometry switch that is off were not said unused (identical runs, no word)
    off = Config().with_overrides({"odometry.depth_weighting": False, "odometry.map_variance": False,
                                   "odometry.anisotropic_variance": False, "odometry.local_map": False,
                                   "odometry.local_map_keyframes": 15, "odometry.failure_checks": False,
                                   "odometry.max_correction": 0.2})
    assert unused_settings(off, noise=False) == [
        "odometry.map_variance, odometry.anisotropic_variance set but unused: they act only with "
        "odometry.depth_weighting: true, and it is false",
        "odometry.local_map_keyframes set but unused: it acts only with odometry.local_map: true, and it is false",
        "odometry.max_correction set but unused: it acts only with odometry.failure_checks: true, and it is false"]
    assert unused_settings(Config().with_overrides({"odometry.local_map_keyframes": 15}), noise=False) == []
    assert unused_settings(Config().with_overrides({"odometry.depth_weighting": False}), noise=False) == []


def test_a_navigation_band_reaching_into_the_floor_is_doubted():
    """Before: nav_grid.min_height 0 (allowed) made the floor an obstacle without a word (occupied
    columns 1152 -> 3770 on the built-in sequence)."""
    from voxslam.core.config import doubtful_settings
    assert doubtful_settings(Config()) == []
    low = Config().with_overrides({"nav_grid.min_height": 0.05})
    assert doubtful_settings(low) == ["nav_grid.min_height 0.05 m is below two voxels (2 x map.voxel_size = 0.1 m): "
                                      "the floor's own voxels will be obstacles in the navigation grid"]
    assert doubtful_settings(low.with_overrides({"map.voxel_size": 0.02})) == []
    # before: every frame a keyframe and a gap of one counted the previous keyframe as a loop without a word
    near = Config().with_overrides({"loop_closure.min_node_gap": 1, "loop_closure.node_distance": 1e-6})
    assert doubtful_settings(near) == ["loop_closure.min_node_gap 1 x node_distance 1e-06 m = 1e-06 m of path, less "
                                       "than search_radius 0.75 m: keyframes just behind the camera will count as "
                                       "loops; use min_node_gap >= 750000 or node_distance >= 0.75 m"]
    assert doubtful_settings(near.with_overrides({"loop_closure.enabled": False})) == []
    assert doubtful_settings(Config().with_overrides({"loop_closure.min_node_gap": 4})) == []   # 0.8 m of path
    assert doubtful_settings(Config().with_overrides({"loop_closure.min_node_gap": 3, "loop_closure.node_distance": 0.3,
                                                      "loop_closure.search_radius": 0.9})) == []   # 0.8999... m
    (line,) = doubtful_settings(Config().with_overrides({"odometry.coarse_to_fine": False}))
    assert line.startswith("odometry.anisotropic_variance is on without odometry.coarse_to_fine")
    assert doubtful_settings(Config().with_overrides({"odometry.coarse_to_fine": False,
                                                      "odometry.anisotropic_variance": False})) == []
    assert doubtful_settings(Config().with_overrides({"odometry.coarse_to_fine": False,
                                                      "localization.method": "thesis"})) == []
