"""Sweeps: spec validation and expansion, the tidy table, resume, failures, local pool vs Dask.

Most tests use the cheap real cell function :func:`voxslam.sweeps.noise_cell` (the noise
stage on a tiny simulated bag); the end-to-end pipeline check on Dask is marked slow.
"""

from __future__ import annotations

import functools
import math
import os
import warnings

import numpy as np
import pandas as pd
import pytest
import yaml

from voxslam.cli import main as cli_main
from voxslam.core.errors import ConfigError, ConfigWarning, DatasetError, DatasetWarning, VoxslamError
from voxslam.sweeps import (aggregate, cell_id, comparable, flatten_metrics, load_spec, noise_cell, plan,
                            read_table, run_cell, spec_from_dict, sweep)
from voxslam.sweeps.spec import data_digest
from voxslam.sweeps.table import make_row, write_table


# ----------------------------------------------------------------- cell functions
REFUSED_SIGMAS = [0.03]  #: probe_cell fails for these noise.std values (a test empties it in this process)


def probe_cell(cell):
    """noise_cell plus the worker's OpenMP setting; fails for noise.std in REFUSED_SIGMAS."""
    if cell.params.get("noise.std") in REFUSED_SIGMAS:
        raise ValueError(f"refusing sigma 0.03 in cell {cell.cell_id}")
    return {**noise_cell(cell), "omp_threads": os.environ.get("OMP_NUM_THREADS", "unset")}


def open3d_probe_cell(cell):
    """noise_cell plus Open3D's thread limit in the worker."""
    import open3d

    return {**noise_cell(cell), "open3d_threads": open3d.utility.get_max_threads()}


def crash_cell(cell):
    """Kills its worker process for seed 1 and sigma 0.02 (like a segfault would)."""
    if cell.seed == 1 and cell.params["noise.std"] == 0.02:
        os._exit(3)
    return noise_cell(cell)


class _Interrupt:
    """A picklable cell function that raises KeyboardInterrupt at its n-th call (serial runs)."""

    def __init__(self, at: int):
        self.at, self.calls = at, 0

    def __call__(self, cell):
        self.calls += 1
        if self.calls == self.at:
            raise KeyboardInterrupt
        return noise_cell(cell)


# ----------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def tiny_bag(tmp_path_factory):
    from voxslam.data.simulator import simulate

    return simulate(tmp_path_factory.mktemp("sim") / "tiny", n_frames=6, resolution=(80, 60), surface_spacing=0.1)


def _spec(tiny_bag, out, **extra) -> dict:
    spec = {"name": "t", "base": "thesis", "grid": {"noise.std": [0.0, 0.02]}, "datasets": [str(tiny_bag)],
            "seeds": [0, 1], "max_frames": 2, "out": str(out), "run_folders": False}
    spec.update(extra)
    return spec


# ------------------------------------------------------------------ spec and cells
def test_cells_product_order_and_stable_ids(tiny_bag, tmp_path):
    spec = spec_from_dict(_spec(tiny_bag, tmp_path, grid={"noise.std": [0.0, 0.02], "keyframe.min_distance": [0.1, 0.2]}))
    cells = spec.cells()
    assert len(cells) == 2 * 2 * 2
    assert [(c.params["noise.std"], c.params["keyframe.min_distance"], c.seed) for c in cells[:3]] == [
        (0.0, 0.1, 0), (0.0, 0.1, 1), (0.0, 0.2, 0)]
    assert len({c.cell_id for c in cells}) == len(cells)
    assert [c.cell_id for c in spec_from_dict(_spec(tiny_bag, tmp_path / "other", grid=spec.grid)).cells()] == \
        [c.cell_id for c in cells]  # the output folder is not part of the id
    first = cells[0]
    assert first.config["noise"]["std"] == 0.0 and first.config["keyframe"]["min_distance"] == 0.1
    assert first.resolved_config().keyframe.min_distance == 0.1
    data = data_digest(tiny_bag)
    assert first.cell_id == cell_id(first.config, str(tiny_bag), 0, True, 2, data=data)
    assert cell_id(first.config, str(tiny_bag), 0, True, 3, data=data) != first.cell_id
    assert cell_id(first.config, str(tiny_bag), 0, False, 2, data=data) != first.cell_id


def test_cell_ids_include_the_code_version(tiny_bag, tmp_path, monkeypatch):
    """An edited algorithm must not silently reuse the rows of the old code: the code digest
    is part of every cell id, and it is read from the files at each expansion."""
    import voxslam.sweeps.spec as spec_module
    from voxslam.core.fileio import source_digest

    digest = spec_module.code_digest()
    assert len(digest) == 16 and int(digest, 16) >= 0
    spec = _spec(tiny_bag, tmp_path / "sw")
    first = spec_from_dict(spec).cells()[0]
    assert first.cell_id == cell_id(first.config, str(tiny_bag), 0, True, 2, digest, data_digest(tiny_bag))
    assert cell_id(first.config, str(tiny_bag), 0, True, 2, code="edited", data=data_digest(tiny_bag)) != first.cell_id
    done = sweep(spec, cell_fn=noise_cell, workers=0, progress=False)
    assert done.ran == 4 and plan(spec, progress=False, cell_fn=noise_cell)[2] == []
    monkeypatch.setattr(spec_module, "code_digest", lambda: "edited")  # as after an edit of the method
    _, cells, todo = plan(spec, progress=False, cell_fn=noise_cell)
    assert len(todo) == len(cells) == 4 and not {c.cell_id for c in cells} & set(done.cell_ids)
    again = sweep(spec, cell_fn=noise_cell, workers=0, progress=False)
    assert (again.ran, again.skipped, len(again.table)) == (4, 0, 8)  # old rows kept, new ones added

    module = tmp_path / "pkg" / "method.py"
    module.parent.mkdir()
    module.write_text("STEP = 1\n")
    before = source_digest([module], module.parent)
    module.write_text("STEP = 2\n")
    assert source_digest([module], module.parent) != before  # no per-process cache


def test_random_samples_are_seeded_and_in_range(tiny_bag, tmp_path):
    random = {"samples": 6, "seed": 3, "params": {
        "map.voxel_size": {"uniform": [0.03, 0.08]}, "thesis.check_every": {"randint": [10, 12]},
        "keyframe.novelty_threshold": {"loguniform": [0.01, 0.2]},
        "thesis.icp_method": {"choice": ["point_to_plane", "point_to_point"]}}}
    a = spec_from_dict(_spec(tiny_bag, tmp_path, grid={}, random=random, seeds=[0]))
    b = spec_from_dict(_spec(tiny_bag, tmp_path, grid={}, random=random, seeds=[0]))
    c = spec_from_dict(_spec(tiny_bag, tmp_path, grid={}, random={**random, "seed": 4}, seeds=[0]))
    assert a.overrides() == b.overrides() != c.overrides()
    draws = a.overrides()
    assert [d["sample"] for d in draws] == list(range(6))
    assert all(0.03 <= d["map.voxel_size"] < 0.08 for d in draws)
    assert all(0.01 <= d["keyframe.novelty_threshold"] <= 0.2 for d in draws)
    assert {d["thesis.check_every"] for d in draws} <= {10, 11, 12}
    assert {d["thesis.icp_method"] for d in draws} <= {"point_to_plane", "point_to_point"}
    cells = a.cells()
    assert len(cells) == 6 and cells[2].config["map"]["voxel_size"] == draws[2]["map.voxel_size"]
    assert a.swept_keys == ["sample", *random["params"]]


def test_identical_base_configs_run_once(tiny_bag, tmp_path):
    same = tmp_path / "same.yaml"
    from voxslam.core.config import CONFIG_DIR

    same.write_text((CONFIG_DIR / "thesis.yaml").read_text())  # a copy of thesis.yaml: same resolved config
    spec = spec_from_dict(_spec(tiny_bag, tmp_path, base=["thesis", str(same)]))
    with pytest.warns(UserWarning, match="same resolved config"):
        cells = spec.cells()
    assert len(cells) == 4 and {c.base for c in cells} == {"thesis"}
    # before (probe): one value written twice in the grid was blamed on 'base', not on the grid
    from voxslam.core.errors import ConfigWarning
    twice = spec_from_dict(_spec(tiny_bag, tmp_path, grid={"noise.std": [0.01, 0.010, 0.02]}))
    with pytest.warns(ConfigWarning, match=r"grid values noise.std=0.01 give the same config as noise.std=0.01 "
                                           r"\(the same value written twice\?\)") as caught:
        cells = twice.cells()
    assert len(cells) == 4 and not any("base" in str(w.message) for w in caught)


@pytest.mark.parametrize("text, key", [
    ("seed: [0, 1]\n", "seed"),                                   # typo of 'seeds'
    ("grid:\n  noise.stdd: [0.01]\n", "noise.stdd"),              # unknown config key
    ("grid:\n  noise.std: [0.01, -0.5]\n", "noise.std"),          # out of range
    ("grid:\n  noise.std: 0.01\n", "grid.noise.std"),             # not a list
    ("grid:\n  seed: [1, 2]\n", "grid.seed"),                     # reserved column
    ("random:\n  samples: 2\n  params:\n    map.voxel_size: {gauss: [0, 1]}\n", "random.params.map.voxel_size"),
    ("random:\n  samples: 2\n  params:\n    map.voxel_size: {uniform: [0.1, 0.01]}\n", "map.voxel_size.uniform"),
    ("random:\n  samples: 0\n  params:\n    map.voxel_size: {uniform: [0.01, 0.1]}\n", "random.samples"),
    ("seeds: [0, -1]\n", "seeds[1]"),
    ("seeds: 3\n", "[0, 1, 2] for 3 seeds"),                   # a count or the seed 3? ran the seed 3
    ("seeds: 1\n", "[0] for 1 seed"),
    ("seeds: -2\n", "integer >= 0"),
    ("seeds: [99999999999]\n", "seeds[0]: must be an integer >= 0 and <= 4294967295"),   # run --seed refuses it
    ("name: ../../..\n", "name: is a label"),                     # out defaulted to results/sweeps/../../..
    ("random:\n  samples: 100000000\n  params:\n    map.voxel_size: {uniform: [0.01, 0.1]}\n",
     "100,000,000 cells"),                                        # planned for minutes, then ran out of memory
    ("noise: maybe\n", "noise"),
    ("table: out.xlsx\n", "table"),
    ("base: nosuchconfig\n", "base[0]"),
    ("out: ''\n", "out"),                                        # was the working directory
    ("datasets: [some/recording, some/recording/]\n", "datasets[1]"),  # one dataset twice: ran twice
    ("datasets: {a: some/recording, b: some/recording/}\n", "datasets.b"),  # the mapping form names its label
    ("datasets: {a: 3}\n", "datasets.a"),
])
def test_spec_errors_name_the_key_and_the_file(tmp_path, text, key):
    path = tmp_path / "bad_spec.yaml"
    path.write_text("datasets: [default]\n" + text if not text.startswith("datasets") else text)
    with pytest.raises(ConfigError) as info:
        load_spec(path).cells(resolve_datasets=False)
    message = str(info.value)
    assert str(path) in message and key in message, message


@pytest.mark.parametrize("text", ["", "# nothing yet\n", "---\n"])
def test_empty_spec_file_is_refused(tmp_path, text):
    path = tmp_path / "spec.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match="empty") as info:   # it ran one cell of the defaults
        load_spec(path)
    assert str(path) in str(info.value)


def test_missing_dataset_names_the_entry_and_the_file(tmp_path):
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump({"datasets": [str(tmp_path / "nope.bag")]}))
    with pytest.raises(DatasetError) as info:
        load_spec(path).cells()
    assert "datasets[0]" in str(info.value) and "nope.bag" in str(info.value) and str(path) in str(info.value)
    path.write_text(yaml.safe_dump({"datasets": {"lab": str(tmp_path / "nope.bag")}}))
    with pytest.raises(DatasetError, match=r"datasets\.lab = "):
        load_spec(path).cells()


# ------------------------------------------------------------------------ table
def test_flatten_metrics_and_row_columns():
    flat = flatten_metrics({"ate_rmse_m": np.float64(0.5), "frames": np.int64(3), "branches": {"f2f": 2},
                            "fscore": {"0.2": {"precision": 1.0, "recall": 0.5, "fscore": 2 / 3}},
                            "warnings": ["a", "b"], "drift_lengths_m": [1.0, 2.0], "dataset": "x+noise"})
    assert flat["fscore@0.2"] == pytest.approx(2 / 3) and flat["recall@0.2"] == 0.5
    assert flat["branches.f2f"] == 2 and flat["warnings"] == "a; b" and flat["drift_lengths_m"] == "[1.0, 2.0]"
    assert type(flat["ate_rmse_m"]) is float and type(flat["frames"]) is int
    row = make_row({"cell_id": "c", "dataset": "d", "seed": 0},
                   {"status": "ok", "metrics": flat, "duration_s": 1.5, "run_dir": None}, config={"a": 1})
    assert row["dataset"] == "d" and row["result.dataset"] == "x+noise" and row["config"] == '{"a": 1}'


def test_aggregate_mean_and_t_interval():
    table = pd.DataFrame({"status": ["ok"] * 4 + ["failed"], "x": [1, 1, 1, 2, 2], "y": [1.0, 2.0, 3.0, 5.0, 99.0],
                          "base": ["a"] * 5})
    stats = aggregate(table, "x", "y", by="base")
    one = stats[stats.x == 1].iloc[0]
    assert one.n == 3 and one["mean"] == 2.0 and one["std"] == 1.0
    assert one.hi - one["mean"] == pytest.approx(4.302653 / math.sqrt(3), rel=1e-5)  # t(0.975, 2)
    two = stats[stats.x == 2].iloc[0]
    assert two.n == 1 and two["mean"] == two.lo == two.hi == 5.0  # the failed row does not count
    with pytest.raises(KeyError, match="nosuch"):
        aggregate(table, "nosuch", "y")


# ------------------------------------------------------------ running and resuming
def test_local_pool_table_resume_and_no_lost_rows(tiny_bag, tmp_path):
    spec = _spec(tiny_bag, tmp_path / "sw")
    res = sweep(spec, cell_fn=probe_cell, workers=2, progress=False)
    table = res.table
    assert (res.cells, res.ran, res.skipped, res.failed) == (4, 4, 0, 0)
    assert list(table.columns[:8]) == ["cell_id", "status", "base", "dataset", "noise", "seed", "max_frames",
                                       "noise.std"]
    assert list(table.columns[-6:]) == ["error", "duration_s", "run_dir", "code_version", "cell_fn", "config"]
    assert table.code_version.str.startswith("0.").all()
    assert (table.status == "ok").all() and (table.omp_threads == "1").all()  # one OpenMP thread per worker
    clean, noisy = table[table["noise.std"] == 0.0], table[table["noise.std"] == 0.02]
    assert (clean.displacement_rms_m == 0).all()
    assert noisy.touched_fraction.between(0.25, 0.35).all()  # thesis probability 0.3
    # mask noise: 3 Gaussian axes of sigma 0.02 -> RMS over touched points = 0.02 * sqrt(3)
    rms_touched = noisy.displacement_rms_m / np.sqrt(noisy.touched_fraction)
    assert rms_touched.to_numpy() == pytest.approx(0.02 * np.sqrt(3), rel=0.1)
    assert len(set(noisy.displacement_rms_m)) == 2  # the seeds differ
    assert (tmp_path / "sw" / "spec_as_run.yaml").is_file()

    again = sweep(spec, cell_fn=probe_cell, workers=2, progress=False)
    assert (again.ran, again.skipped) == (0, 4)
    pd.testing.assert_frame_equal(again.table, table)

    # a grown spec runs only its new cells; a shrunk one keeps the earlier rows
    grown = sweep({**spec, "seeds": [0, 1, 2]}, cell_fn=probe_cell, workers=0, progress=False)
    assert (grown.cells, grown.ran, grown.skipped) == (6, 2, 4)
    shrunk = sweep({**spec, "grid": {"noise.std": [0.02]}}, cell_fn=probe_cell, workers=0, progress=False)
    assert shrunk.ran == 0 and len(shrunk.table) == 6 and len(shrunk.spec_table) == 2
    assert list(shrunk.table.cell_id[:2]) == [c.cell_id for c in plan({**spec, "grid": {"noise.std": [0.02]}}, cell_fn=probe_cell)[1]]
    # the table holds rows of three specs: each one's copy stays (before: the last spec overwrote spec.yaml)
    copies = sorted((tmp_path / "sw").glob("spec_as_run*.yaml"))
    assert len(copies) == 3 and "0.02" in (tmp_path / "sw" / "spec_as_run.yaml").read_text()
    assert sum("- 2" in c.read_text() for c in copies) == 1   # the grown spec's seeds 0, 1, 2
    sweep({**spec, "grid": {"noise.std": [0.02]}}, cell_fn=probe_cell, workers=0, progress=False)
    assert len(list((tmp_path / "sw").glob("spec_as_run*.yaml"))) == 3   # the same spec again: no new copy
    # a user's spec.yaml in its own out folder (out: .) stays as written (before: replaced by the copy)
    own = tmp_path / "own"
    own.mkdir()
    text = "# my comments\n" + yaml.safe_dump({**spec, "out": str(own)})
    (own / "spec.yaml").write_text(text)
    sweep(str(own / "spec.yaml"), cell_fn=probe_cell, workers=0, progress=False)
    assert (own / "spec.yaml").read_text() == text and (own / "spec_as_run.yaml").is_file()

    # the same cells in this process give the same table (ignoring timings)
    serial = sweep({**spec, "out": str(tmp_path / "serial")}, cell_fn=probe_cell, workers=0, progress=False).table
    pd.testing.assert_frame_equal(comparable(serial, drop=["omp_threads"]), comparable(table, drop=["omp_threads"]))


def test_failed_cell_is_recorded_and_retried(tiny_bag, tmp_path, monkeypatch):
    spec = _spec(tiny_bag, tmp_path / "sw", grid={"noise.std": [0.0, 0.03]}, table="sweep.csv")
    res = sweep(spec, cell_fn=probe_cell, workers=1, progress=False)
    assert res.failed == 2 and res.path.suffix == ".csv"
    failed = res.table[res.table.status == "failed"]
    assert set(failed["noise.std"]) == {0.03} and len(failed) == 2
    assert all(e.startswith("ValueError: refusing sigma 0.03") and "probe_cell" in e for e in failed.error)
    assert failed.displacement_rms_m.isna().all()
    ok = res.table[res.table.status == "ok"]
    assert len(ok) == 2 and ok.error.fillna("").eq("").all()
    assert ok.omp_threads.astype(float).eq(1).all()  # one OpenMP thread by default, also for one worker (CSV: 1.0)
    # not retried when asked not to; retried (and fixed: the function no longer refuses) by default
    assert sweep(spec, cell_fn=probe_cell, workers=0, retry_failed=False, progress=False).ran == 0
    monkeypatch.setattr(__import__(__name__), "REFUSED_SIGMAS", [])
    fixed = sweep(spec, cell_fn=probe_cell, workers=0, progress=False)
    assert (fixed.ran, fixed.failed) == (2, 0) and (fixed.table.status == "ok").all()


def test_an_edited_dataset_runs_again(tiny_bag, tmp_path):
    """Resume is keyed on the dataset's files too: the same path with other bytes (a pose file
    rewritten, a bag re-recorded) is not the run the table holds."""
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(tiny_bag, copy)
    spec = _spec(copy, tmp_path / "sw")
    assert sweep(spec, cell_fn=noise_cell, workers=0, progress=False).ran == 4
    assert plan(spec, progress=False, cell_fn=noise_cell)[2] == []
    edited = next(p for p in sorted(copy.rglob("*")) if p.is_file())
    stat = edited.stat()
    os.utime(edited, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))
    assert len(plan(spec, progress=False, cell_fn=noise_cell)[2]) == 4


def test_one_table_holds_one_cell_function(tiny_bag, tmp_path):
    """Rows of another cell function are other columns: a sweep with a second function on the
    same table would skip every cell (same ids) and report the first one's columns."""
    spec = _spec(tiny_bag, tmp_path / "sw")
    done = sweep(spec, cell_fn=noise_cell, workers=0, progress=False)
    assert set(done.table["cell_fn"]) == {"voxslam.sweeps.cells:noise_cell"}
    before = (tmp_path / "sw" / "sweep.parquet").read_bytes()
    for attempt in (lambda: plan(spec, progress=False), lambda: sweep(spec, workers=0, progress=False),
                    lambda: sweep(spec, cell_fn=probe_cell, workers=0, progress=False)):
        with pytest.raises(VoxslamError, match="cell function voxslam.sweeps.cells:noise_cell"):
            attempt()
    assert (tmp_path / "sw" / "sweep.parquet").read_bytes() == before
    assert sweep(spec, cell_fn=noise_cell, workers=0, progress=False).skipped == 4
    assert sweep(spec, cell_fn=functools.partial(noise_cell), workers=0, progress=False).skipped == 4   # the same one


@pytest.mark.parametrize("text", ["a,b\n1,2\n", "garbage\n", "cell_id,sta"])
def test_a_table_that_is_not_a_sweep_table_is_refused_not_replaced(tiny_bag, tmp_path, text):
    spec = _spec(tiny_bag, tmp_path / "sw", table="sweep.csv")
    table = tmp_path / "sw" / "sweep.csv"
    table.parent.mkdir(parents=True)
    table.write_text(text)
    with pytest.raises(DatasetError, match="not a voxslam sweep table"):
        sweep(spec, cell_fn=noise_cell, workers=0, progress=False)
    assert table.read_text() == text


def test_cli_sweep_exits_1_while_cells_of_the_spec_have_failed(tiny_bag, tmp_path, capsys):
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(_spec(tiny_bag, tmp_path / "sw", grid={"noise.std": [0.0, 0.03]})))
    assert cli_main(["sweep", str(path), "--cell", "test_sweep:probe_cell", "--workers", "0", "--quiet"]) == 1
    capsys.readouterr()
    assert cli_main(["sweep", str(path), "--cell", "test_sweep:probe_cell", "--workers", "0", "--quiet",
                     "--no-retry"]) == 1
    out = capsys.readouterr().out
    assert "0 ran, 4 skipped, 0 failed" in out and "2 failed before and were not retried" in out
    assert out.count("failed ") >= 2 and "refusing sigma 0.03" in out


@pytest.mark.slow  # restarts worker processes three times (~20 s on a loaded machine)
def test_worker_crash_fails_only_its_cells(tiny_bag, tmp_path):
    res = sweep(_spec(tiny_bag, tmp_path / "sw", seeds=[0, 1, 2]), cell_fn=crash_cell, workers=2, progress=False)
    table = res.table
    crashed = (table.seed == 1) & (table["noise.std"] == 0.02)
    assert table.status[crashed].eq("failed").all() and table.error[crashed].str.startswith("WorkerDied").all()
    assert table.status[~crashed].eq("ok").all() and res.failed == 1 and len(table) == 6


def test_interrupt_keeps_finished_rows(tiny_bag, tmp_path):
    spec = _spec(tiny_bag, tmp_path / "sw")
    with pytest.raises(KeyboardInterrupt):
        sweep(spec, cell_fn=_Interrupt(at=3), workers=0, progress=False)
    table = read_table(tmp_path / "sw" / "sweep.parquet")
    assert len(table) == 2 and (table.status == "ok").all()
    assert sweep(spec, cell_fn=_Interrupt(at=0), workers=0, progress=False).ran == 2   # the same function, resumed


def test_dask_local_cluster_matches_local_pool(tiny_bag, tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = _spec(tiny_bag, tmp_path / "local", base=["thesis"], noise=[False, True])
    local = sweep(spec, cell_fn=probe_cell, workers=2, progress=False).table
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  host="127.0.0.1") as cluster, distributed.Client(cluster) as client:
        res = sweep({**spec, "out": str(tmp_path / "dask")}, client=client, cell_fn=probe_cell, progress=False)
        workers_used = len(client.scheduler_info()["workers"])
    assert res.ran == 8 and workers_used == 2
    pd.testing.assert_frame_equal(comparable(res.table), comparable(local))
    assert (res.table.omp_threads == "1").all()


@pytest.mark.slow
def test_pipeline_cells_on_dask_equal_local(tiny_bag, tmp_path):
    """End to end: run_cell (pipeline.run + metrics + results folders) locally and on Dask."""
    distributed = pytest.importorskip("distributed")
    spec = _spec(tiny_bag, tmp_path / "local", base=["thesis"], grid={"noise.std": [0.0, 0.03]}, seeds=[0, 1],
                 max_frames=4, run_folders=True)
    local = sweep(spec, workers=2, progress=False)
    assert local.failed == 0, local.table.error.tolist()
    row = local.table.iloc[0]
    assert (tmp_path / "local" / row.run_dir / "metrics.json").is_file()
    assert row.frames == 4 and np.isfinite(row.ate_rmse_m) and np.isfinite(row["fscore@0.2"])
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  host="127.0.0.1") as cluster, distributed.Client(cluster) as client:
        remote = sweep({**spec, "out": str(tmp_path / "dask")}, client=client, progress=False)
        capped = sweep({**spec, "out": str(tmp_path / "o3d"), "seeds": [0]}, client=client,
                       cell_fn=open3d_probe_cell, progress=False).table
    pd.testing.assert_frame_equal(comparable(remote.table), comparable(local.table))
    assert (capped.open3d_threads == 1).all()  # Open3D's TBB pool capped in Dask workers too
    pool = sweep({**spec, "out": str(tmp_path / "o3d_local"), "seeds": [0]}, cell_fn=open3d_probe_cell,
                 workers=2, progress=False).table
    assert (pool.open3d_threads == 1).all()


# --------------------------------------------------------------------------- CLI
def test_cli_sweep(tiny_bag, tmp_path, capsys):
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(_spec(tiny_bag, tmp_path / "sw")))
    assert cli_main(["sweep", str(path), "--dry-run", "--quiet"]) == 0
    assert "4 cells, 0 done, 4 to run" in capsys.readouterr().out
    assert cli_main(["sweep", str(path), "--cell", "noise", "--workers", "0", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "4 ran, 0 skipped, 0 failed" in out and "sweep.parquet" in out
    assert len(read_table(tmp_path / "sw" / "sweep.parquet")) == 4
    assert cli_main(["sweep", str(path), "--cell", "tests_nosuch:fn", "--quiet"]) == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"datasets: [{tiny_bag}]\ngrid:\n  noise.std: [2.0]\n")
    assert cli_main(["sweep", str(bad), "--dry-run", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "noise.std" in err and "out of range" in err


def test_a_dry_run_does_not_generate_the_built_in_sequence(tmp_path, monkeypatch, capsys):
    """Counting cells generated the 320 MB built-in sequence on a fresh clone (150 s)."""
    import voxslam.sweeps.spec as spec_module

    def no_simulation(**_):
        raise AssertionError("a dry run simulated the built-in sequence")

    monkeypatch.setattr(spec_module, "simulate_default", no_simulation)
    monkeypatch.setattr(spec_module, "default_sequence_path", lambda: tmp_path / "not_generated")
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump({"datasets": ["default"], "seeds": [0, 1], "out": str(tmp_path / "sw")}))
    assert cli_main(["sweep", str(path), "--dry-run", "--quiet"]) == 0
    assert "2 cells, 0 done, 2 to run" in capsys.readouterr().out
    assert not (tmp_path / "not_generated").exists()


@pytest.mark.filterwarnings("ignore:.*same resolved config")  # while default.yaml equals thesis.yaml
@pytest.mark.parametrize("name", ["noise_sigma", "mapping_random", "smoke"])
def test_shipped_example_specs_are_valid(name):
    from voxslam.core.config import CONFIG_DIR

    spec = load_spec(CONFIG_DIR / "sweeps" / f"{name}.yaml")
    cells = spec.cells(resolve_datasets=False)
    assert len(cells) == len({c.cell_id for c in cells}) > 0
    assert spec.out_dir.name == spec.name


def test_one_writer_per_table_and_bad_scheduler(tiny_bag, tmp_path, monkeypatch):
    from voxslam.core.errors import VoxslamError
    from voxslam.sweeps import runner

    monkeypatch.setattr(runner, "CONNECT_TIMEOUT", "1s")

    spec = _spec(tiny_bag, tmp_path / "sw")
    (tmp_path / "sw").mkdir()
    lock = tmp_path / "sw" / ".sweep.lock"
    lock.write_text(str(os.getppid()))  # a live process holds it
    with pytest.raises(VoxslamError, match="another sweep"):
        sweep(spec, cell_fn=noise_cell, workers=0, progress=False)
    lock.write_text("999999999")  # stale: no such process
    assert sweep(spec, cell_fn=noise_cell, workers=0, progress=False).ran == 4 and not lock.exists()
    with pytest.raises(VoxslamError, match="cannot connect to the Dask scheduler"):
        sweep(spec, scheduler="tcp://127.0.0.1:9", cell_fn=noise_cell, progress=False)
    # before: a server that never answers the handshake (the dashboard's HTTP port) hung for ever, and
    # one answering in another protocol crashed on an allocation of 3 EiB
    import socket
    import threading
    monkeypatch.setattr(runner, "GREETING_TIMEOUT_S", 0.5)
    for greeting, said in ((None, "said nothing in 0.5 s"),
                           (b"HTTP/1.1 400 Bad Request\r\n\r\n", "answered in another protocol")):
        server = socket.create_server(("127.0.0.1", 0))
        port = server.getsockname()[1]

        def serve(server=server, greeting=greeting):
            conn, _ = server.accept()
            if greeting:
                conn.sendall(greeting)
            threading.Event().wait(1.5)
            conn.close()

        thread = threading.Thread(target=serve, daemon=True)
        thread.start()
        with pytest.raises(VoxslamError, match=f"is not a Dask scheduler: it {said}.*dashboard"):
            sweep(spec, scheduler=f"tcp://127.0.0.1:{port}", cell_fn=noise_cell, progress=False)
        thread.join(3)
        server.close()


def test_plot_metric_vs_draws_means_and_bands():
    import matplotlib

    matplotlib.use("Agg")
    from voxslam.viz.sweeps import metric_label, numeric_columns, plot_metric_vs, plot_sweep_panels

    table = pd.DataFrame({"status": "ok", "base": ["a", "a", "a", "a", "b", "b"], "seed": [0, 1, 0, 1, 0, 0],
                          "noise.std": [0.0, 0.0, 0.02, 0.02, 0.0, 0.02], "ate_rmse_m": [1.0, 3.0, 4.0, 6.0, 2.0, 7.0],
                          "fscore@0.2": [0.9, 0.8, 0.7, 0.6, 0.5, 0.4]})
    ax = plot_metric_vs(table, "noise.std", "ate_rmse_m", hue="base", band="minmax")
    means = {line.get_label(): list(line.get_ydata()) for line in ax.lines}
    assert means == {"base = a": [2.0, 5.0], "base = b": [2.0, 7.0]}
    band = ax.collections[0].get_paths()[0].vertices[:, 1]
    assert band.min() == 1.0 and band.max() == 6.0  # min-max over seeds of group a
    assert ax.get_xlabel() == "noise σ [m]" and metric_label("fscore@0.2") == "F-score @ τ = 0.2 m"
    assert numeric_columns(table) == ["noise.std", "ate_rmse_m", "fscore@0.2"]
    fig = plot_sweep_panels(table, "noise.std", ["ate_rmse_m", "fscore@0.2"])
    assert len(fig.axes) == 2
    matplotlib.pyplot.close("all")


def test_open3d_thread_limit_applies():
    import subprocess
    import sys

    code = ("from voxslam.sweeps.execute import limit_open3d_threads; limit_open3d_threads(1); "
            "import open3d; print(open3d.utility.get_max_threads())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "1"


def test_a_dataset_entry_takes_reader_options(tiny_bag, tmp_path):
    """A bag with two PointCloud2 topics (or an RGB-D folder without its camera file) needs a
    reader option, as the CLI's --cloud-topic / --intrinsics: a dataset entry given as a
    mapping passes them, and they are part of the cell id."""
    import voxslam
    from _bag_helpers import BagBuilder

    builder = BagBuilder("mcap")
    for frame in voxslam.open_dataset(tiny_bag):
        builder.cloud("/cloud_a", frame.stamp, frame.points)
        builder.cloud("/cloud_b", frame.stamp, frame.points[::2])
        builder.pose_stamped("/pose", frame.stamp, frame.gt_pose)
    two = builder.write(tmp_path / "two")
    base = _spec(tiny_bag, tmp_path / "sw", grid={"noise.std": [0.02]}, seeds=[0])
    with pytest.raises(DatasetError, match="cloud"):   # without the option every cell would fail
        voxslam.open_dataset(two)
    spec = spec_from_dict({**base, "datasets": {t: {"path": str(two), "cloud_topic": f"/cloud_{t}"} for t in "ab"}})
    cells = spec.cells()
    assert [c.dataset_options for c in cells] == [{"cloud_topic": "/cloud_a"}, {"cloud_topic": "/cloud_b"}]
    assert [c.cell_id for c in spec_from_dict(spec.to_dict()).cells()] == [c.cell_id for c in cells]  # reads back
    done = sweep(spec, cell_fn=noise_cell, workers=0, progress=False)
    assert done.ran == 2 and done.failed == 0
    points = dict(zip(done.table["dataset"], done.table["points"]))
    assert points["a"] > 1.9 * points["b"] > 0
    listed = spec_from_dict({**base, "datasets": [{"path": str(two), "cloud_topic": "/cloud_a"}, str(tiny_bag)]})
    assert [c.dataset_options for c in listed.cells()] == [{"cloud_topic": "/cloud_a"}, {}]
    plain = spec_from_dict(base).cells()[0].cell_id
    assert plain == cell_id(spec_from_dict(base).cells()[0].config, str(tiny_bag), 0, True, 2,
                            data=data_digest(tiny_bag))   # entries without options keep their ids
    for entry, message in (({"path": str(two), "topic": "/a"}, "unknown key"), ({"cloud_topic": "/a"}, "needs its 'path'"),
                           ({"path": "default", "stride": 2}, "takes no reader options"),
                           ({"path": str(two), "tf_frames": "map"}, r"\[WORLD, SENSOR\]"),
                           ({"path": str(two), "cloud_topic": 3.5}, "must be a topic name"),
                           ({"path": str(two), "stride": 0}, "integer >= 1"), ({"path": str(two), "stride": "2"}, "integer"),
                           ({"path": str(two), "pairing": "nearest"}, "latest, interpolate"),
                           ({"path": str(two), "intrinsics": [525, 525, 320]}, r"\[fx, fy, cx, cy\]"),
                           ({"path": str(two), "intrinsics": "525,x,1,2"}, "four numbers"),
                           ({"path": str(two), "intrinsics": "bogus"}, "camera name .fr1, fr2, fr3, kinect, ros.")):
        with pytest.raises(ConfigError, match=message):
            spec_from_dict({**base, "datasets": {"x": entry}})
    for written in ("525,525,319.5,239.5", [525, 525, 319.5, 239.5]):   # as --intrinsics takes it, or a list
        entry = spec_from_dict({**base, "datasets": {"x": {"path": str(two), "intrinsics": written}}})
        assert entry.dataset_options == {"x": {"intrinsics": (525.0, 525.0, 319.5, 239.5)}}
    assert spec_from_dict({**base, "datasets": {"x": {"path": str(two), "pose_topic": False}}}).dataset_options
    assert spec_from_dict({**base, "datasets": {"x": {"path": str(two), "intrinsics": "Kinect"}}}).dataset_options
    with pytest.raises(ConfigError, match="same reader options"):
        spec_from_dict({**base, "datasets": {k: {"path": str(two), "cloud_topic": "/cloud_a"} for k in "xy"}})


def test_a_cell_on_two_rows_keeps_its_ok_row_and_two_ok_rows_that_differ_are_refused(tiny_bag, tmp_path):
    """Before: resuming kept the last row of each cell id, so a table merged by hand with a
    'failed' copy of an 'ok' row lost the result (and a bogus duplicate won over the real one)."""
    spec = _spec(tiny_bag, tmp_path / "sw", seeds=[0])
    done = sweep(spec, cell_fn=noise_cell, workers=0, progress=False)
    path = spec_from_dict(spec).table_path
    table = read_table(path)
    failed = table.iloc[[0]].assign(status="failed")
    table_with_failed = pd.concat([table, failed], ignore_index=True)
    write_table(table_with_failed, path)
    with pytest.warns(DatasetWarning, match="1 cell id.*more than one row"):
        again = sweep(spec, cell_fn=noise_cell, workers=0, progress=False, retry_failed=False)
    assert again.ran == 0 and (read_table(path)["status"] == "ok").all() and len(read_table(path)) == len(table)
    metric = next(c for c in table.columns if c.startswith("noise."))
    write_table(pd.concat([table, table.iloc[[0]].assign(**{metric: 999.0})], ignore_index=True), path)
    with pytest.raises(DatasetError, match=f"cell {table['cell_id'][0]} has 2 'ok' rows that differ"):
        sweep(spec, cell_fn=noise_cell, workers=0, progress=False)
    assert done.ran == 2


def test_a_sweep_over_settings_its_method_ignores_says_so(tiny_bag, tmp_path):
    """Before: a grid over thesis.* keys under the default method ran and gave identical rows
    without a word (voxslam run warns about the same settings)."""
    spec = _spec(tiny_bag, tmp_path / "sw", base="default", grid={"thesis.min_fitness": [0.5, 0.9]}, noise=False)
    with pytest.warns(ConfigWarning, match="thesis.min_fitness set but unused: they belong to localization.method: "
                                           "thesis"):
        plan(spec, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConfigWarning)
        plan(_spec(tiny_bag, tmp_path / "sw2", base="thesis", grid={"thesis.min_fitness": [0.5, 0.9]}, noise=False),
             progress=False)


def test_a_dataset_path_with_a_tilde_is_the_home_folder(tiny_bag, tmp_path, monkeypatch):
    """Before: '~/recordings/x' was looked up as a folder named '~' in the working directory."""
    monkeypatch.setenv("HOME", str(tiny_bag.parent))
    cells = spec_from_dict(_spec(tiny_bag, tmp_path / "sw", datasets=[f"~/{tiny_bag.name}"])).cells()
    assert cells and cells[0].dataset_path == str(tiny_bag.absolute())
