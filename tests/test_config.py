import pytest

from voxslam.core.config import CONFIG_DIR, Config, config_from_dict, load_config
from voxslam.core.errors import ConfigError


def test_thesis_values_exactly():
    cfg = load_config("thesis")
    assert cfg.preprocess.voxel_size == 0.05
    assert cfg.preprocess.normal_radius_factor == 15 and cfg.preprocess.normal_max_nn == 30
    assert cfg.preprocess.map_normal_radius_factor == 15
    assert (cfg.noise.mean, cfg.noise.std, cfg.noise.probability) == (0.0, 0.01, 0.3)
    f2f = cfg.frame_to_frame
    assert (f2f.check_every, f2f.min_fitness, f2f.max_rmse) == (3, 0.98, 0.02)
    assert (f2f.max_step_distance, f2f.max_step_angle_deg, f2f.correspondence_distance) == (0.06, 1.0, 0.2)
    kf = cfg.keyframe
    assert (kf.min_distance, kf.min_angle_deg) == (0.10, 3.0)
    assert (kf.correspondence_distance, kf.map_correspondence_distance, kf.map_crop_half_extent) == (0.2, 0.2, 5.0)
    assert (kf.novelty_threshold, kf.novelty_max_samples, kf.novelty_match_distance) == (0.05, 2000, 0.2)
    assert (cfg.icp.max_iterations, cfg.icp.relative_fitness, cfg.icp.relative_rmse) == (50, 1e-3, 1e-3)
    assert (cfg.preprocess.outlier_nb_neighbors, cfg.preprocess.outlier_std_ratio) == (20, 2.0)
    assert cfg.localization.method == "thesis"


def test_every_shipped_config_loads():
    for path in CONFIG_DIR.glob("*.yaml"):
        load_config(path)


def test_unknown_key_names_key_and_file(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("keyframe:\n  min_distnce: 0.2\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert "keyframe.min_distnce" in msg and str(path) in msg and "min_distance" in msg


def test_out_of_range_names_allowed_range(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("map:\n  prob_hit: 1.2\n")
    with pytest.raises(ConfigError, match=r"map.prob_hit.*0.5 < value < 1.0"):
        load_config(path)


@pytest.mark.parametrize(
    "data",
    [
        {"preprocess": {"voxel_size": "big"}},
        {"preprocess": {"outlier_removal": 1}},
        {"frame_to_frame": {"check_every": 2.5}},
        {"icp": {"method": "magic"}},
        {"map": {"clamp_min": 0.6}},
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
