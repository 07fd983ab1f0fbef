"""The sweep specification (YAML) and its expansion into cells.

A spec names what varies and what stays fixed::

    name: sigma                      # label; the default output folder is results/sweeps/<name>
    base: [thesis, default]          # config name(s) or YAML path(s): one axis
    grid:                            # dotted config keys -> lists of values (cartesian product)
      noise.std: [0.0, 0.01, 0.02]
    random:                          # optional: seeded random samples of other keys
      samples: 4
      seed: 0
      params:
        map.voxel_size: {uniform: [0.03, 0.08]}
        thesis.check_every: {randint: [1, 6]}            # inclusive
        keyframe.novelty_threshold: {loguniform: [0.01, 0.2]}
        thesis.icp_method: {choice: [point_to_plane, point_to_point]}
    datasets: [default]              # "default" (the built-in sequence) or paths; or {label: path}
                                     # or {label: {path: P, cloud_topic: /a, intrinsics: kinect}}:
                                     # reader options as the CLI flags (voxslam.data.READER_OPTIONS)
    seeds: [0, 1, 2]                 # noise seeds (pipeline.run(seed=...))
    noise: true                      # or false, or [false, true] (an axis)
    max_frames: 150                  # null = every frame
    out: results/sweeps/sigma        # the table, the spec copy and runs/<cell id>/ live here
    table: sweep.parquet             # file name in `out`; *.csv writes CSV instead
    run_folders: true                # write each run's results folder (false: table only)
    plots: false                     # PNG plots inside each run folder
    workers: 2                       # local processes (default: the number of cores)

Cells are the product ``base x datasets x noise x grid x random samples x seeds`` in that
order. Relative paths (``base`` YAML files, datasets, ``out``) are resolved against the
current working directory (run sweeps from the project root). Every cell's config is
validated before anything runs; a bad key or value raises :class:`ConfigError` naming the
key and the spec file.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import itertools
import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.config import CONFIG_DIR, Config, config_from_dict, load_config
from ..core.errors import ConfigError, ConfigWarning, DatasetError
from ..core.fileio import file_listing, read_yaml, source_digest
from ..data import READER_OPTIONS
from ..data.bag import PAIRING_MODES
from ..data.checks import ON_EMPTY
from ..data.rgbd import INTRINSICS_NAMES, parse_intrinsics_text
from ..data.simulator import default_sequence_path, simulate_default
from ..data.simulator.generate import is_current

__all__ = ["SweepSpec", "RandomSpec", "Cell", "load_spec", "spec_from_dict", "cell_id", "code_digest", "data_digest",
           "DISTRIBUTIONS", "DEFAULT_DATASET", "RESERVED_COLUMNS", "PRESENTATION_CODE"]

#: The dataset entry that means the built-in simulated sequence.
DEFAULT_DATASET = "default"
#: Columns every table row has besides the swept keys and metrics.
RESERVED_COLUMNS = ("cell_id", "status", "base", "dataset", "noise", "seed", "max_frames", "sample",
                    "error", "duration_s", "run_dir", "code_version", "cell_fn", "config")
#: Random-sample distributions: name -> what its two-element (or list) argument means.
DISTRIBUTIONS = {
    "uniform": "[low, high]: uniform real in [low, high)",
    "loguniform": "[low, high]: log-uniform real, 0 < low < high",
    "randint": "[low, high]: uniform integer, both ends included",
    "choice": "[a, b, ...]: one of the listed values, equally likely",
}


@dataclass
class RandomSpec:
    """Seeded random samples over config keys: ``samples`` points drawn with ``seed``."""

    samples: int
    seed: int = 0
    params: dict[str, dict] = field(default_factory=dict)

    def draw(self) -> list[dict[str, Any]]:
        """The ``samples`` override dicts; same seed, same values (params in spec order)."""
        rng = np.random.default_rng(self.seed)
        draws: list[dict[str, Any]] = [{} for _ in range(self.samples)]
        for key, dist in self.params.items():
            (kind, arg), = dist.items()
            for sample in draws:
                sample[key] = _draw_one(kind, arg, rng)
        return draws


def _draw_one(kind: str, arg, rng: np.random.Generator):
    if kind == "uniform":
        return float(rng.uniform(arg[0], arg[1]))
    if kind == "loguniform":
        return float(math.exp(rng.uniform(math.log(arg[0]), math.log(arg[1]))))
    if kind == "randint":
        return int(rng.integers(arg[0], arg[1], endpoint=True))
    value = arg[int(rng.integers(len(arg)))]
    return value.item() if isinstance(value, np.generic) else value


@dataclass
class Cell:
    """One run of a sweep: a resolved config on one dataset with one noise seed.

    Attributes:
        cell_id: stable hash of (resolved config, dataset, seed, noise, max_frames, code version).
        base: the base config entry it came from (name or path, as written in the spec).
        dataset: the dataset label (as written in the spec; ``"default"`` = built-in).
        dataset_path: the absolute path the worker opens.
        dataset_name: name given to the opened dataset (``None``: the reader's own).
        dataset_options: reader options of the dataset (``open_dataset(path, **options)``).
        seed: noise seed passed to ``pipeline.run``.
        noise: whether synthetic noise is applied.
        max_frames: frames processed (``None`` = all).
        params: swept key -> value (the table's parameter columns); ``sample`` holds the
            random-sample index when the spec has random samples.
        config: the resolved configuration as a nested dict (``Config.to_dict()``).
        run_root: parent folder of this cell's results folder (``None``: no folder).
        plots: write PNG plots in the results folder.
    """

    cell_id: str
    base: str
    dataset: str
    dataset_path: str
    dataset_name: str | None
    seed: int
    noise: bool
    max_frames: int | None
    params: dict[str, Any]
    config: dict
    run_root: str | None = None
    plots: bool = False
    dataset_options: dict[str, Any] = field(default_factory=dict)

    def resolved_config(self) -> Config:
        """The cell's :class:`~voxslam.core.config.Config` (validated again from the dict)."""
        return config_from_dict(self.config, source=f"sweep cell {self.cell_id}")

    def columns(self) -> dict[str, Any]:
        """The identifying columns of this cell's table row."""
        return {"cell_id": self.cell_id, "base": self.base, "dataset": self.dataset, "noise": self.noise,
                "seed": self.seed, "max_frames": self.max_frames, **self.params}


#: Parts of the package that do not change a run's numbers (plots, sliders, the command
#: line): left out of :func:`code_digest`, so editing a plot does not re-run a sweep.
PRESENTATION_CODE = ("viz", "widgets", "cli.py")


def code_digest() -> str:
    """16 hex digits of the SHA-256 of voxslam's source files that compute a run (every module
    but :data:`PRESENTATION_CODE`), read now: an edited algorithm gives new cell ids."""
    root = Path(__file__).resolve().parent.parent
    paths = sorted(p for p in root.rglob("*.py") if p.relative_to(root).parts[0] not in PRESENTATION_CODE)
    return source_digest(paths, root)[:16]


def cell_id(config: dict, dataset: str, seed: int, noise: bool, max_frames: int | None,
            code: str | None = None, data: str = "") -> str:
    """A stable 16-hex-digit id of a run: SHA-256 of its canonical JSON description.

    ``dataset`` is the dataset entry as written in the spec (not the absolute path it
    resolves to), so the id does not depend on the working directory. ``code``
    is the code version (default :func:`code_digest`): after an edit of the method the
    cells get new ids and run again instead of reusing results of the old code. ``data``
    identifies the dataset's files (:func:`data_digest`): an edited recording (a pose file
    rewritten, a bag re-recorded under the same name) runs again too, and so does a copy that
    did not keep the files' modification times (``cp -p`` / ``rsync -t`` keep them) or a
    regenerated built-in sequence.
    """
    text = json.dumps({"config": config, "dataset": dataset, "seed": int(seed), "noise": bool(noise),
                       "max_frames": None if max_frames is None else int(max_frames),
                       "code": code_digest() if code is None else str(code), "data": str(data)},
                      sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def data_digest(path: str | Path) -> str:
    """16 hex digits identifying a dataset's files: the SHA-256 of the name, size and
    modification time of the file, or of every non-hidden file under the folder (read from
    the file system, not the bytes; as the reference-map cache keys them). ``""`` when the
    path cannot be listed."""
    files = file_listing(path)
    if files is None:
        return ""
    return hashlib.sha256(json.dumps(files, separators=(",", ":")).encode("utf-8")).hexdigest()[:16]


@dataclass
class SweepSpec:
    """A validated sweep specification (see the module docstring for the YAML form)."""

    name: str = "sweep"
    base: list[str] = field(default_factory=lambda: ["default"])
    grid: dict[str, list] = field(default_factory=dict)
    random: RandomSpec | None = None
    datasets: dict[str, str] = field(default_factory=lambda: {DEFAULT_DATASET: DEFAULT_DATASET})
    #: label -> reader options of that dataset (labels without options are absent)
    dataset_options: dict[str, dict] = field(default_factory=dict)
    seeds: list[int] = field(default_factory=lambda: [0])
    noise: list[bool] = field(default_factory=lambda: [True])
    max_frames: int | None = None
    out: str | None = None
    table: str = "sweep.parquet"
    run_folders: bool = True
    plots: bool = False
    workers: int | None = None
    source: str = "<spec>"

    # ------------------------------------------------------------------ paths
    @property
    def out_dir(self) -> Path:
        """The output folder (absolute): ``out`` or ``results/sweeps/<name>``."""
        return Path(self.out if self.out is not None else Path("results") / "sweeps" / self.name).absolute()

    @property
    def table_path(self) -> Path:
        return self.out_dir / self.table

    @property
    def swept_keys(self) -> list[str]:
        """The parameter columns: grid keys, then random keys (plus ``sample``)."""
        keys = list(self.grid)
        if self.random is not None:
            keys += ["sample", *self.random.params]
        return keys

    def to_dict(self) -> dict:
        """The spec as plain data (what :func:`spec_from_dict` reads back)."""
        out = {k: v for k, v in dataclasses.asdict(self).items() if k != "source"}
        if self.random is None:
            out.pop("random")
        options = out.pop("dataset_options")
        if options:   # the entries with reader options as mappings, as a spec file writes them
            out["datasets"] = {label: {"path": path, **_jsonable(options[label])} if label in options else path
                               for label, path in self.datasets.items()}
        return out

    # ------------------------------------------------------------------ cells
    def base_configs(self) -> dict[str, Config]:
        """Each ``base`` entry loaded (``"default"`` is ``Config()`` unless a default.yaml ships)."""
        configs = {}
        for i, entry in enumerate(self.base):
            if entry == "default" and not (CONFIG_DIR / "default.yaml").is_file():
                configs[entry] = Config()
                continue
            try:
                configs[entry] = load_config(entry)
            except ConfigError as exc:
                raise ConfigError(f"{self.source}: base[{i}] = {entry!r}: {exc}") from None
        return configs

    def overrides(self) -> list[dict[str, Any]]:
        """Every parameter combination (grid product x random samples), in order."""
        keys = list(self.grid)
        combos = [dict(zip(keys, values)) for values in itertools.product(*(self.grid[k] for k in keys))]
        if self.random is None:
            return combos
        samples = self.random.draw()
        return [{**combo, "sample": i, **sample} for combo in combos for i, sample in enumerate(samples)]

    def _check_size(self) -> None:
        """Refuse a spec of more than :data:`MAX_CELLS` cells before expanding it (a typo in
        ``random.samples`` would otherwise plan for minutes and fill the memory)."""
        factors = {"base": len(self.base), "datasets": len(self.datasets), "noise": len(self.noise),
                   "seeds": len(self.seeds), **{f"grid.{k}": len(v) for k, v in self.grid.items()}}
        if self.random is not None:
            factors["random.samples"] = self.random.samples
        total = math.prod(factors.values())
        if total > MAX_CELLS:
            product = " x ".join(f"{v:,} {k}" for k, v in factors.items())
            raise ConfigError(f"{self.source}: the spec has {total:,} cells ({product}), more than {MAX_CELLS:,}: a "
                              "sweep of that size is a typo or a job for several specs")

    def cells(self, *, progress: bool = True, resolve_datasets: bool = True, simulate: bool = True) -> list[Cell]:
        """All cells, validated, in spec order.

        With ``resolve_datasets`` the ``"default"`` dataset is simulated now if it is not
        cached yet (once, here, rather than in every worker; with ``simulate=False`` it is
        not, and its cells, which no table can hold yet, get the ids of its missing files)
        and paths must exist.
        """
        self._check_size()
        resolved = []  # validate every config before touching any dataset
        for base, config in self.base_configs().items():
            for combo in self.overrides():
                keys = {k: v for k, v in combo.items() if k != "sample"}
                source = f"{self.source} (grid/random values, base {base!r})"
                resolved.append((base, combo, config.with_overrides(keys, source=source).to_dict()))
        datasets = self._resolved_datasets(progress, simulate) if resolve_datasets else {
            label: (path, None) for label, path in self.datasets.items()}
        run_root = self.out_dir / "runs" if self.run_folders else None
        cells: list[Cell] = []
        code = code_digest()  # once per expansion: every cell of a sweep has the same code version
        data = {label: data_digest(path) if resolve_datasets else "" for label, (path, _) in datasets.items()}
        seen: dict[str, int] = {}
        same: set[str] = set()   # one line per kind of duplicate
        for base, combo, config_dict in resolved:
            for label, (path, name) in datasets.items():
                for noise in self.noise:
                    for seed in self.seeds:
                        options = self.dataset_options.get(label, {})
                        entry = self.datasets[label] if not options else {"path": self.datasets[label],
                                                                          **_jsonable(options)}
                        cid = cell_id(config_dict, entry, seed, noise, self.max_frames, code, data[label])
                        if cid in seen:  # two base entries, or two grid values, resolving to one config
                            first = cells[seen[cid]]
                            if first.base != base:
                                same.add(f"base {base!r} gives the same resolved config as {first.base!r} for some "
                                         f"cells; those run once and their rows say base {first.base!r}")
                            else:
                                same.add(f"grid values {_params_text(combo)} give the same config as "
                                         f"{_params_text(first.params)} (the same value written twice?); those "
                                         "cells run once, under the first")
                            continue
                        seen[cid] = len(cells)
                        cells.append(Cell(
                            cell_id=cid, base=base, dataset=label, dataset_path=path, dataset_name=name,
                            seed=int(seed), noise=bool(noise), max_frames=self.max_frames,
                            params=dict(combo), config=config_dict,
                            run_root=None if run_root is None else str(run_root / cid), plots=self.plots,
                            dataset_options=dict(options)))
        for text in sorted(same):
            warnings.warn(f"{self.source}: {text}", ConfigWarning, stacklevel=2)
        return cells

    def _resolved_datasets(self, progress: bool, simulate: bool = True) -> dict[str, tuple[str, str | None]]:
        out = {}
        for i, (label, entry) in enumerate(self.datasets.items()):
            if entry == DEFAULT_DATASET:
                bag = (simulate_default(progress=progress) if simulate or is_current(default_sequence_path(), 0)
                       else default_sequence_path())   # a dry run does not generate 320 MB to count cells
                out[label] = (str(Path(bag).absolute()), "sim_default")
                continue
            path = Path(entry).expanduser().absolute()   # ~/recordings/x.bag as a shell would read it
            if not path.exists():
                raise DatasetError(f"{self.source}: {_dataset_key(label, entry, i)} = {entry!r}: no such file or folder "
                                   f"({path}); paths are relative to the working directory")
            out[label] = (str(path), None)
        return out


# ------------------------------------------------------------------ parsing
_KEYS = {f.name for f in dataclasses.fields(SweepSpec)} - {"source", "dataset_options"}


def _fail(source: str, key: str, what: str):
    raise ConfigError(f"{source}: {key}: {what}")


def _as_list(source: str, key: str, value, *, allow_scalar: bool) -> list:
    if isinstance(value, (list, tuple)):
        if not value:
            _fail(source, key, "must not be an empty list")
        return list(value)
    if allow_scalar and value is not None and not isinstance(value, dict):
        return [value]
    _fail(source, key, f"must be a non-empty list, got {value!r}")


def _check_int(source: str, key: str, value, lo: int | None = None, hi: int | None = None) -> int:
    if (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or (lo is not None and value < lo)
            or (hi is not None and value > hi)):
        bounds = "" if lo is None else f" >= {lo}" + ("" if hi is None else f" and <= {hi}")
        _fail(source, key, f"must be an integer{bounds}, got {value!r}")
    return int(value)


MAX_CELLS = 100_000   #: a spec with more cells is refused (planning 1e5 cells takes ~50 s and 0.8 GB)
MAX_SEED = 2**32 - 1   #: the config's seed range (``voxslam run --seed``): numpy's seed sequences take more, runs do not


def _check_key(source: str, where: str, key) -> str:
    if not isinstance(key, str) or not key:
        _fail(source, where, f"keys must be dotted config keys like 'noise.std', got {key!r}")
    if key in RESERVED_COLUMNS:
        _fail(source, f"{where}.{key}", f"{key!r} is a column of every sweep table ({', '.join(RESERVED_COLUMNS)}) "
              "and cannot be swept here (noise seeds go in 'seeds', noise on/off in 'noise')")
    return key


def _parse_distribution(source: str, key: str, value) -> dict:
    where = f"random.params.{key}"
    if not isinstance(value, dict) or len(value) != 1:
        _fail(source, where, "must be a mapping with one distribution, e.g. {uniform: [0.01, 0.05]}; "
              f"known: {', '.join(DISTRIBUTIONS)}")
    (kind, arg), = value.items()
    if kind not in DISTRIBUTIONS:
        hint = difflib.get_close_matches(str(kind), list(DISTRIBUTIONS), n=1)
        _fail(source, where, f"unknown distribution {kind!r}{f' (did you mean {hint[0]!r}?)' if hint else ''}; "
              f"known: {', '.join(f'{k} {v}' for k, v in DISTRIBUTIONS.items())}")
    if kind == "choice":
        return {kind: _as_list(source, f"{where}.choice", arg, allow_scalar=False)}
    ok = (isinstance(arg, (list, tuple)) and len(arg) == 2
          and all(isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in arg)
          and arg[0] < arg[1])
    if kind == "randint":
        ok = ok and all(float(a).is_integer() for a in arg)
    if kind == "loguniform":
        ok = ok and arg[0] > 0
    if not ok:
        _fail(source, f"{where}.{kind}", f"expected {DISTRIBUTIONS[kind]}, got {arg!r}")
    return {kind: [int(a) for a in arg] if kind == "randint" else [float(a) for a in arg]}


def _parse_random(source: str, value) -> RandomSpec | None:
    if value is None:
        return None
    if not isinstance(value, dict):
        _fail(source, "random", f"must be a mapping with samples, seed and params, got {value!r}")
    unknown = set(value) - {"samples", "seed", "params"}
    if unknown:
        _fail(source, f"random.{sorted(unknown)[0]}", "unknown key; known keys: samples, seed, params")
    samples = _check_int(source, "random.samples", value.get("samples"), lo=1)
    seed = _check_int(source, "random.seed", value.get("seed", 0), lo=0)
    params = value.get("params")
    if not isinstance(params, dict) or not params:
        _fail(source, "random.params", "must be a non-empty mapping of dotted config keys to distributions")
    return RandomSpec(samples, seed, {_check_key(source, "random.params", k): _parse_distribution(source, k, v)
                                      for k, v in params.items()})


def _dataset_entry(source: str, key: str, entry) -> tuple[Any, dict]:
    """``(path, reader options)`` of one dataset entry: a path string, or a mapping with
    ``path`` and reader options (:data:`voxslam.data.READER_OPTIONS`)."""
    if not isinstance(entry, dict):
        return entry, {}
    unknown = sorted(set(entry) - {"path", *READER_OPTIONS})
    if unknown:
        _fail(source, key, f"unknown key(s) {', '.join(map(repr, unknown))}: a dataset entry takes 'path' and "
                           f"the reader options {', '.join(READER_OPTIONS)}")
    if "path" not in entry:
        _fail(source, key, f"a dataset given as a mapping needs its 'path' (and reader options such as "
                           f"cloud_topic or intrinsics), got {entry!r}")
    options = {k: v for k, v in entry.items() if k != "path"}
    if entry["path"] == DEFAULT_DATASET and options:
        _fail(source, key, "the built-in sequence ('default') takes no reader options; give its bag folder's path "
                           "to pass some")
    for k, v in options.items():
        options[k] = _reader_option(source, f"{key}.{k}", k, v)
    return entry["path"], options


def _reader_option(source: str, key: str, name: str, value):
    """One reader option of a dataset entry, checked as its CLI flag checks it (a tuple where
    the reader takes one: ``tf_frames``, numeric ``intrinsics``)."""
    text = isinstance(value, str) and value != ""
    if name == "stride":
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            _fail(source, key, f"must be an integer >= 1 (every n-th frame), got {value!r}")
    elif name == "tf_frames":
        if not (isinstance(value, (list, tuple)) and len(value) == 2 and all(isinstance(f, str) and f for f in value)):
            _fail(source, key, f"must be [WORLD, SENSOR] (two frame names), got {value!r}")
        value = tuple(value)
    elif name == "intrinsics":
        if isinstance(value, str):   # a name or "fx,fy,cx,cy", as --intrinsics takes it
            try:
                value = parse_intrinsics_text(value)
            except ValueError:
                _fail(source, key, f"must be a camera name or four numbers fx,fy,cx,cy, got {value!r}")
            text = isinstance(value, str) and value != ""
        if isinstance(value, (list, tuple)):
            if not (len(value) == 4 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
                _fail(source, key, f"must be a camera name ({', '.join(INTRINSICS_NAMES)}) or [fx, fy, cx, cy], "
                      f"got {value!r}")
            value = tuple(float(v) for v in value)
        elif not text or value.lower() not in INTRINSICS_NAMES:   # before: caught only when the cell ran
            _fail(source, key, f"must be a camera name ({', '.join(INTRINSICS_NAMES)}) or [fx, fy, cx, cy], "
                  f"got {value!r}")
    elif name == "pose_topic":
        if not (text or value is False):
            _fail(source, key, f"must be a topic name, or false / 'none' for no ground truth, got {value!r}")
    elif name in ("pairing", "on_empty"):
        choices = PAIRING_MODES if name == "pairing" else ON_EMPTY
        if value not in choices:
            _fail(source, key, f"must be one of {', '.join(choices)}, got {value!r}")
    elif not text:   # cloud_topic
        _fail(source, key, f"must be a topic name (a string), got {value!r}")
    return value


def _jsonable(options: dict) -> dict:
    """Reader options as plain data (tuples as lists): for YAML, JSON and hashing."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in options.items()}


def _dataset_key(label: str, path, position: int) -> str:
    """How an error names a dataset entry: ``datasets[i]`` in the list form (whose labels are
    the paths, with their reader options), ``datasets.LABEL`` in the mapping form."""
    listed = label == path or (isinstance(path, str) and label.startswith(f"{path} ("))
    return f"datasets[{position}]" if listed else f"datasets.{label}"


def _parse_datasets(source: str, value) -> tuple[dict[str, str], dict[str, dict]]:
    if isinstance(value, dict):
        items = [(label, *_dataset_entry(source, f"datasets.{label}", entry), f"datasets.{label}")
                 for label, entry in value.items()]
        if not items:
            _fail(source, "datasets", "must not be empty")
    else:
        items = []
        for i, entry in enumerate(_as_list(source, "datasets", value, allow_scalar=True)):
            path, options = _dataset_entry(source, f"datasets[{i}]", entry)
            label = path if not options or not isinstance(path, str) else \
                f"{path} ({', '.join(f'{k}={v}' for k, v in sorted(_jsonable(options).items()))})"
            items.append((label, path, options, f"datasets[{i}]"))
    out, where, reader_options = {}, {}, {}
    for label, path, options, key in items:
        if not isinstance(path, str) or not path or not isinstance(label, str):
            _fail(source, key, f"must be a path string or 'default', got {path!r}")
        if label in out:
            _fail(source, key, f"duplicate dataset {label!r}")
        same = (path if path == DEFAULT_DATASET else str(Path(path).absolute().resolve()),   # "s7" and "s7/"
                json.dumps(_jsonable(options), sort_keys=True))   # one bag, two topics: two datasets
        if same in where:
            _fail(source, key, f"{path!r} is the same dataset as {where[same]!r}"
                                            f"{' with the same reader options' if options else ''}: its cells would "
                                            "run twice; list it once")
        out[label], where[same] = path, label
        if options:
            reader_options[label] = options
    return out, reader_options


def spec_from_dict(data: dict, source: str = "<dict>") -> SweepSpec:
    """Validate a spec mapping (e.g. parsed YAML); errors name the key and ``source``."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a sweep spec must be a mapping of keys to values, got {type(data).__name__}")
    for key in data:
        if key not in _KEYS:
            hint = difflib.get_close_matches(str(key), sorted(_KEYS), n=1)
            _fail(source, str(key), f"unknown key{f' (did you mean {hint[0]!r}?)' if hint else ''}; "
                  f"known keys: {', '.join(sorted(_KEYS))}")
    spec = SweepSpec(source=source)
    if "name" in data:
        if not isinstance(data["name"], str) or not data["name"].strip():
            _fail(source, "name", f"must be a non-empty string, got {data['name']!r}")
        if "/" in data["name"] or "\\" in data["name"] or data["name"].strip() in (".", ".."):
            _fail(source, "name", f"is a label and names the folder results/sweeps/<name>: no path separators, "
                                  f"'.' or '..' (got {data['name']!r}); to write elsewhere set 'out'")
        spec.name = data["name"]
    if "base" in data:
        spec.base = [str(b) if isinstance(b, Path) else b for b in _as_list(source, "base", data["base"], allow_scalar=True)]
        for i, b in enumerate(spec.base):
            if not isinstance(b, str) or not b:
                _fail(source, f"base[{i}]", f"must be a config name (thesis, default) or a YAML path, got {b!r}")
        if len(set(spec.base)) != len(spec.base):
            _fail(source, "base", f"lists the same config twice: {spec.base}")
    grid = data.get("grid") or {}
    if not isinstance(grid, dict):
        _fail(source, "grid", f"must be a mapping of dotted config keys to lists of values, got {grid!r}")
    spec.grid = {_check_key(source, "grid", k): _as_list(source, f"grid.{k}", v, allow_scalar=False)
                 for k, v in grid.items()}
    spec.random = _parse_random(source, data.get("random"))
    if spec.random is not None:
        both = set(spec.grid) & set(spec.random.params)
        if both:
            _fail(source, f"random.params.{sorted(both)[0]}", "is also in grid; sweep each key in one place")
    if "datasets" in data:
        spec.datasets, spec.dataset_options = _parse_datasets(source, data["datasets"])
    if "seeds" in data:
        if isinstance(data["seeds"], (int, np.integer)) and not isinstance(data["seeds"], bool):
            n = _check_int(source, "seeds", data["seeds"], lo=0)
            count = (f"[{', '.join(map(str, range(n)))}]" if n <= 5 else f"[0, 1, ..., {n - 1}]") if n else ""
            _fail(source, "seeds", f"is a list of noise seeds, got the number {n}: write [{n}] for the one seed {n}"
                                   + (f", or {count} for {n} seed{'s' if n > 1 else ''}" if n else ""))
        seeds = _as_list(source, "seeds", data["seeds"], allow_scalar=True)
        spec.seeds = [_check_int(source, f"seeds[{i}]", s, lo=0, hi=MAX_SEED) for i, s in enumerate(seeds)]
        if len(set(spec.seeds)) != len(spec.seeds):
            _fail(source, "seeds", f"lists a seed twice: {spec.seeds}")
    if "noise" in data:
        noise = _as_list(source, "noise", data["noise"], allow_scalar=True)
        if not all(isinstance(n, bool) for n in noise) or len(set(noise)) != len(noise):
            _fail(source, "noise", f"must be true, false or [false, true], got {data['noise']!r}")
        spec.noise = noise
    if data.get("max_frames") is not None:
        spec.max_frames = _check_int(source, "max_frames", data["max_frames"], lo=1)
    if data.get("out") is not None:
        if not isinstance(data["out"], (str, Path)) or not str(data["out"]).strip():
            _fail(source, "out", f"must be a folder path (leave it out for results/sweeps/<name>), got {data['out']!r}")
        spec.out = str(data["out"])
    if "table" in data:
        table = data["table"]
        if not isinstance(table, str) or Path(table).name != table or Path(table).suffix not in (".parquet", ".csv"):
            _fail(source, "table", f"must be a file name ending in .parquet or .csv, got {table!r}")
        spec.table = table
    for key in ("run_folders", "plots"):
        if key in data:
            if not isinstance(data[key], bool):
                _fail(source, key, f"must be true or false, got {data[key]!r}")
            setattr(spec, key, data[key])
    if data.get("workers") is not None:
        spec.workers = _check_int(source, "workers", data["workers"], lo=0)
    return spec


def _params_text(params: dict) -> str:
    return ", ".join(f"{k}={v!r}" for k, v in params.items()) or "(none)"


def load_spec(spec: str | Path | dict | SweepSpec) -> SweepSpec:
    """A :class:`SweepSpec` from a YAML file path, a mapping, or a spec (returned as is)."""
    if isinstance(spec, SweepSpec):
        return spec
    if isinstance(spec, dict):
        return spec_from_dict(spec)
    path = Path(spec)
    data = read_yaml(path, "sweep spec file")
    if data is None:  # an empty file is a spec not written yet, not a sweep of the defaults
        raise ConfigError(f"{path}: the sweep spec file is empty: give at least 'datasets' and a 'grid' or "
                          f"'random' block (examples in configs/sweeps/)")
    return spec_from_dict(data, source=str(path))
