"""core.fileio: YAML reading with errors a user can act on, PLY writing, JSON conversion, the lock."""

import json
import math
import threading

import numpy as np
import pytest

from voxslam.core.errors import ConfigError
from voxslam.core.fileio import exclusive_lock, jsonable, read_yaml, write_ply


def test_read_yaml_names_the_file_for_every_failure(tmp_path):
    with pytest.raises(ConfigError, match="missing.yaml: config file not found"):
        read_yaml(tmp_path / "missing.yaml")
    latin1 = tmp_path / "latin1.yaml"
    latin1.write_bytes("seed: 1 # \xe9t\xe9\n".encode("latin-1"))
    with pytest.raises(ConfigError, match="latin1.yaml: not a UTF-8 text file"):
        read_yaml(latin1)
    broken = tmp_path / "broken.yaml"
    broken.write_text("a: [1, 2\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="broken.yaml: not valid YAML"):
        read_yaml(broken)
    with pytest.raises(ConfigError, match="spec.yaml: sweep spec file not found"):
        read_yaml(tmp_path / "spec.yaml", "sweep spec file")
    good = tmp_path / "good.yaml"
    good.write_text("seed: 3\nmap: {voxel_size: 0.1}\n", encoding="utf-8")
    assert read_yaml(good) == {"seed": 3, "map": {"voxel_size": 0.1}}
    (tmp_path / "empty.yaml").write_text("", encoding="utf-8")
    assert read_yaml(tmp_path / "empty.yaml") is None


def test_config_loader_uses_the_same_errors(tmp_path):
    from voxslam.core.config import load_config

    bad = tmp_path / "cfg.yaml"
    bad.write_bytes(b"seed: 1\n\xff\xfe\n")
    with pytest.raises(ConfigError, match="cfg.yaml: not a UTF-8 text file"):
        load_config(bad)


def test_write_ply_round_trips_doubles(tmp_path):
    pts = np.array([[0.1, -2.5, 3.0], [1e-7, 123.456789012345, -0.0]])
    path = write_ply(tmp_path / "p.ply", pts, "test points (m)")
    data = path.read_bytes()
    header, body = data.split(b"end_header\n", 1)
    assert b"element vertex 2" in header and b"property double x" in header and b"comment voxslam test points" in header
    np.testing.assert_array_equal(np.frombuffer(body, dtype="<f8").reshape(-1, 3), pts)


def test_jsonable_makes_numpy_and_nan_json_safe():
    value = {1: np.float32(0.5), "a": (np.int64(3), np.array([1.0, math.nan])), "b": np.bool_(True),
             "c": float("inf")}
    out = jsonable(value)
    assert out == {"1": 0.5, "a": [3, [1.0, None]], "b": True, "c": None}
    json.dumps(out, allow_nan=False)


def test_atomic_writes_honour_the_umask(tmp_path):
    import os

    from voxslam.core.fileio import atomic_write_text

    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
        os.umask(0o077)
        atomic_write_text(tmp_path / "b.txt", "y")
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "b.txt").stat().st_mode & 0o777 == 0o600


def test_the_lock_says_when_it_waits_and_runs_unlocked_where_it_cannot_create_its_file(tmp_path):
    lock, waited, order = tmp_path / "x.lock", [], []

    def second() -> None:
        with exclusive_lock(lock, on_wait=lambda: waited.append(1)):
            order.append("second")

    with exclusive_lock(lock):
        thread = threading.Thread(target=second, daemon=True)
        thread.start()
        thread.join(timeout=1)
        assert thread.is_alive() and waited == [1] and order == []   # it waits, and said so once
        order.append("first")
    thread.join(timeout=30)
    assert not thread.is_alive() and order == ["first", "second"]
    (tmp_path / "file").write_text("")
    with exclusive_lock(tmp_path / "file" / "x.lock"):     # its folder cannot exist: the block runs unlocked
        order.append("unlocked")
    assert order[-1] == "unlocked"
