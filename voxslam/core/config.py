"""One typed, validated configuration for the whole method.

Sections mirror the stages of the flow (``preprocess``, ``noise``, ``icp``,
``frame_to_frame``, ``keyframe``, ``map``, ...). Every field has a documented unit and an
allowed range; YAML files may set any subset of fields, and anything unknown or out of
range is a :class:`~voxslam.core.errors.ConfigError` naming the key, the file and what is
allowed.

Shipped files (in ``configs/``):

- ``thesis.yaml`` — the thesis's values exactly (reproduces its chapter).
- ``default.yaml`` — the improved default method (the values of ``Config()``).

Units: metres, seconds, degrees.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError
from .fileio import atomic_write_text

__all__ = [
    "Config",
    "load_config",
    "config_from_dict",
    "CONFIG_DIR",
]

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"


def param(default, doc: str, *, lo=None, hi=None, lo_open=False, hi_open=False, choices=None):
    """A config field with its documentation and allowed range (inclusive unless *_open)."""
    meta = {"doc": doc, "lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "choices": choices}
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------- sections
@dataclass
class PreprocessConfig:
    """Per-frame preprocessing (thesis 4.1.3): downsample, outliers, normals."""

    downsample: bool = param(True, "voxel-grid downsampling of each frame (thesis: on)")
    voxel_size: float = param(0.05, "voxel-grid downsampling cell (m); centroid per cell", lo=0.001, hi=2.0)
    outlier_removal: bool = param(True, "statistical outlier removal after downsampling")
    outlier_nb_neighbors: int = param(20, "neighbours considered by the outlier filter", lo=1, hi=200)
    outlier_std_ratio: float = param(2.0, "std-dev multiplier of the outlier filter", lo=0.0, lo_open=True, hi=20.0)
    normal_radius_factor: float = param(15.0, "frame normal radius = factor x voxel_size", lo=0.5, hi=100.0)
    normal_max_nn: int = param(30, "at most this many neighbours for a normal", lo=3, hi=500)
    map_normal_radius_factor: float = param(15.0, "map-cloud normal radius = factor x map voxel size", lo=0.5, hi=100.0)
    min_range: float = param(0.0, "drop points closer than this to the sensor (m)", lo=0.0, hi=100.0)
    max_range: float = param(0.0, "drop points farther than this (m); 0 disables", lo=0.0, hi=1000.0)


@dataclass
class NoiseConfig:
    """Synthetic noise (thesis 4.1.2): the per-point mask and a depth sensor model."""

    model: str = param("mask", "'mask' (thesis), 'sensor' (depth-dependent along the ray) or 'both'",
                       choices=("mask", "sensor", "both"))
    mean: float = param(0.0, "mean of the per-axis Gaussian offset (m)", lo=-1.0, hi=1.0)
    std: float = param(0.01, "std-dev of the per-axis Gaussian offset (m)", lo=0.0, hi=1.0)
    probability: float = param(0.3, "probability that a point is perturbed", lo=0.0, hi=1.0)


@dataclass
class IcpConfig:
    """ICP solver settings shared by every registration."""

    method: str = param("point_to_plane", "ICP error metric", choices=("point_to_plane", "point_to_point"))
    max_iterations: int = param(50, "maximum ICP iterations", lo=1, hi=10000)
    relative_fitness: float = param(1e-3, "stop when fitness changes less than this", lo=0.0, hi=1.0)
    relative_rmse: float = param(1e-3, "stop when inlier RMSE changes less than this", lo=0.0, hi=1.0)


@dataclass
class FrameToFrameConfig:
    """Frame-to-frame tracking and its acceptance test."""

    check_every: int = param(3, "every n-th frame since the last map update forces a keyframe check", lo=1, hi=10000)
    min_fitness: float = param(0.98, "accept f2f ICP only above this fitness", lo=0.0, hi=1.0)
    max_rmse: float = param(0.02, "accept f2f ICP only below this inlier RMSE (m)", lo=0.0, lo_open=True, hi=10.0)
    max_step_distance: float = param(0.06, "accept f2f ICP only if the step is shorter (m)", lo=0.0, lo_open=True, hi=100.0)
    max_step_angle_deg: float = param(1.0, "accept f2f ICP only if the step rotates less (deg)", lo=0.0, lo_open=True, hi=180.0)
    correspondence_distance: float = param(0.2, "f2f ICP max correspondence distance (m)", lo=0.0, lo_open=True, hi=100.0)


@dataclass
class KeyframeConfig:
    """Keyframe selection, map refinement and the novelty test."""

    min_distance: float = param(0.10, "new keyframe when motion from the keyframe exceeds this (m)", lo=0.0, hi=100.0)
    min_angle_deg: float = param(3.0, "... or when it rotates more than this (deg)", lo=0.0, hi=180.0)
    correspondence_distance: float = param(0.2, "frame-to-keyframe ICP correspondence distance (m)", lo=0.0, lo_open=True, hi=100.0)
    map_correspondence_distance: float = param(0.2, "frame-to-map ICP correspondence distance (m)", lo=0.0, lo_open=True, hi=100.0)
    map_crop_half_extent: float = param(5.0, "map crop box half side around the keyframe pose (m)", lo=0.0, lo_open=True, hi=1000.0)
    novelty_threshold: float = param(0.05, "insert into the map when novelty ratio exceeds this", lo=0.0, hi=1.0)
    novelty_max_samples: int = param(2000, "at most this many sampled points for the novelty ratio", lo=1, hi=10_000_000)
    novelty_match_distance: float = param(0.2, "a sampled point is 'known' within this distance of the map (m)", lo=0.0, lo_open=True, hi=100.0)


@dataclass
class MapConfig:
    """The probabilistic voxel map (Bonxai/OctoMap semantics)."""

    voxel_size: float = param(0.05, "map voxel edge length (m)", lo=0.001, hi=10.0)
    prob_hit: float = param(0.7, "occupancy probability of a ray endpoint", lo=0.5, lo_open=True, hi=1.0, hi_open=True)
    prob_miss: float = param(0.4, "occupancy probability of a traversed cell", lo=0.0, lo_open=True, hi=0.5, hi_open=True)
    clamp_min: float = param(0.12, "lower probability clamp", lo=0.0, lo_open=True, hi=0.5)
    clamp_max: float = param(0.97, "upper probability clamp", lo=0.5, hi=1.0, hi_open=True)
    occupancy_threshold: float = param(0.5, "a cell is occupied above this probability", lo=0.0, lo_open=True, hi=1.0, hi_open=True)
    max_range: float = param(5.0, "rays are cut at this range (m); 0 = unlimited", lo=0.0, hi=1000.0)
    ray_casting: bool = param(True, "clear free space along rays (False: endpoints only)")


@dataclass
class LocalizationConfig:
    """Which localization method runs."""

    method: str = param("local_map", "'thesis' (frame-to-frame + keyframes, 4.1.3) or 'local_map' (robust ICP "
                        "against a local voxel map, section odometry)", choices=("thesis", "local_map"))


@dataclass
class OdometryConfig:
    """The 'local_map' localizer (voxslam.localization.odometry): robust point-to-plane ICP against a local
    voxel map, constant-velocity prior, coarse-to-fine, failure fallback (beyond the thesis).
    Keyframes and map insertion follow the thesis's test: section keyframe (min_distance,
    min_angle_deg, novelty_threshold)."""

    voxel_size: float = param(0.05, "frame downsampling cell (m): the fine ICP stage uses these centroids",
                              lo=0.005, hi=2.0)
    map_voxel_size: float = param(0.05, "local map cell (m): one averaged point and a normal per cell",
                                  lo=0.005, hi=2.0)
    min_range: float = param(0.0, "drop points closer to the sensor than this (m)", lo=0.0, hi=100.0)
    max_range: float = param(5.0, "drop points farther from the sensor than this (m); 0 = no limit",
                             lo=0.0, hi=1000.0)
    min_points: int = param(50, "a frame with fewer downsampled points is flagged (pose = motion prior)",
                            lo=6, hi=10_000_000)
    motion_prior: bool = param(True, "constant-velocity initial guess (False: the last pose, as the thesis)")
    frame_rate: float = param(30.0, "nominal frame rate (Hz), used when stamps are missing or repeat",
                              lo=0.1, hi=10000.0)
    local_map: bool = param(True, "register against the local map of keyframes (False: the previous frame only)")
    map_radius: float = param(10.0, "drop local-map cells farther than this from the sensor (m)",
                              lo=0.0, lo_open=True, hi=10000.0)
    map_max_averaged: int = param(20, "a map cell's point averages at most this many views (1 = first view)",
                                  lo=1, hi=100000)
    normal_radius_factor: float = param(2.0, "map normals from the map points within factor x map_voxel_size",
                                        lo=1.0, hi=10.0)
    novelty_match_factor: float = param(1.0, "novelty: a frame point is known within factor x map_voxel_size",
                                        lo=0.1, hi=100.0)
    robust_kernel: str = param("tukey", "IRLS kernel of the point-to-plane residuals",
                               choices=("tukey", "huber", "cauchy", "none"))
    kernel_scale_factor: float = param(0.3, "kernel scale = factor x map_voxel_size (fine stage; coarse x "
                                       "coarse_voxel_factor); 0.3 x 5 cm = 4.7 sigma of Kinect depth noise at 1.5 m",
                                       lo=0.01, hi=100.0)
    kernel_sigmas: float = param(0.0, "with depth_weighting: kernel scale = this many standard deviations of "
                                 "each residual (depth-noise model); 0 = use kernel_scale_factor", lo=0.0, hi=100.0)
    correspondence_factor: float = param(1.5, "max correspondence distance = factor x map_voxel_size (fine "
                                         "stage; coarse x coarse_voxel_factor)", lo=0.1, hi=100.0)
    coarse_to_fine: bool = param(True, "first align a coarser copy of the frame (fewer points, wider basin)")
    coarse_voxel_factor: float = param(2.0, "coarse cloud cell = factor x voxel_size", lo=1.0, hi=20.0)
    max_iterations: int = param(30, "Gauss-Newton iterations per stage at most", lo=1, hi=10000)
    convergence_translation: float = param(1e-4, "a stage stops when the update moves less than this (m) ...",
                                           lo=0.0, lo_open=True, hi=1.0)
    convergence_rotation_deg: float = param(0.005, "... and rotates less than this (deg)", lo=0.0, lo_open=True,
                                            hi=10.0)
    depth_weighting: bool = param(True, "weight residuals by the inverse depth-noise variance sigma(z)^-2 "
                                  "(Kinect v1 model, voxslam.core.sensor.axial_sigma)")
    map_variance: bool = param(True, "with depth_weighting, add the map point's variance (running mean of its "
                               "views' depth-noise variances) to each residual's variance")
    failure_checks: bool = param(True, "detect failed/degenerate registrations and keep the motion prior")
    min_fitness: float = param(0.3, "failure: fewer frame points than this fraction matched in the fine stage",
                               lo=0.0, hi=1.0)
    max_rmse_factor: float = param(1.0, "failure: inlier RMSE above factor x map_voxel_size", lo=0.0,
                                   lo_open=True, hi=100.0)
    max_correction: float = param(0.1, "failure: registration moves the prior by more than this (m) (an "
                                  "implausible jump at hand-held speed and frame rate)", lo=0.0, lo_open=True,
                                  hi=100.0)
    max_correction_deg: float = param(5.0, "failure: ... or rotates it by more than this (deg)", lo=0.0,
                                      lo_open=True, hi=180.0)
    min_conditioning: float = param(0.01, "degeneracy: translation axes whose eigenvalue of the mean n n^T of the "
                                    "matched normals is below this keep the motion prior (1/3 = isotropic, "
                                    "0 = unconstrained)", lo=0.0, hi=0.34)
    photometric: bool = param(True, "with failure_checks: along degenerate translation axes, take the shift that "
                              "aligns the frame's colours with the last keyframes' (Park et al. 2017 residual, "
                              "voxslam.localization.odometry.photometric) instead of the motion prior, when the frames have colour and "
                              "it has a clear minimum")
    photometric_keyframes: int = param(3, "photometric target: the last this many keyframes' coloured clouds",
                                       lo=1, hi=1000)
    photometric_voxel_factor: float = param(0.5, "photometric clouds are downsampled to factor x voxel_size "
                                            "(finer than the geometry: colour edges are thin)", lo=0.05, hi=10.0)
    photometric_max_std_factor: float = param(0.1, "photometric: a weak direction takes the colour's shift only "
                                              "if its standard deviation is below factor x voxel_size",
                                              lo=0.0, lo_open=True, hi=10.0)
    reset_after_s: float = param(0.5, "lost: after this long without an accepted registration (s) the local map "
                                 "restarts at the predicted pose; 0 = never", lo=0.0, hi=3600.0)


@dataclass
class LoopClosureConfig:
    """Loop closure over keyframes and robust pose-graph optimisation (beyond the thesis)."""

    enabled: bool = param(True, "detect loops, optimise the keyframe pose graph and rebuild the map (thesis: off)")
    optimize: str = param("online", "'online': optimise at every accepted loop; 'end': once after the last frame",
                          choices=("online", "end"))
    node_distance: float = param(0.2, "a frame becomes a graph keyframe when it moved this far from the last (m)",
                                 lo=0.0, lo_open=True, hi=100.0)
    node_angle_deg: float = param(10.0, "... or rotated more than this (deg)", lo=0.0, lo_open=True, hi=180.0)
    voxel_size: float = param(0.0, "voxel of the keyframe clouds (m); 0 = the map voxel size", lo=0.0, hi=2.0)
    max_points: int = param(4000, "keyframe clouds are thinned (seeded) to at most this many points: bounds the "
                            "cost of every loop registration", lo=100, hi=10_000_000)
    min_node_gap: int = param(10, "a loop candidate is at least this many keyframes back", lo=1, hi=100000)
    search_radius: float = param(0.75, "candidates lie within this distance of the keyframe (m), plus the drift allowance",
                                 lo=0.0, hi=1000.0)
    max_view_angle_deg: float = param(45.0, "candidates face within this angle of the keyframe (deg), plus drift",
                                      lo=0.0, hi=180.0)
    max_candidates: int = param(2, "verify at most this many candidates per keyframe (nearest first)", lo=1, hi=1000)
    drift_per_m: float = param(0.05, "largest odometry drift per metre of path (fraction): grows the search radius "
                               "and bounds a loop's correction", lo=0.0, hi=1.0)
    drift_angle_deg_per_m: float = param(2.0, "largest rotation drift per metre of path (deg/m)", lo=0.0, hi=180.0)
    correction_margin: float = param(0.05, "a loop may correct the guess by this much plus the drift allowance (m)",
                                     lo=0.0, hi=100.0)
    correction_margin_deg: float = param(2.0, "... and rotate it by this much plus the drift allowance (deg)",
                                         lo=0.0, hi=180.0)
    coarse: str = param("auto", "FPFH + RANSAC before ICP: 'auto' (when ICP from the guess fails and the allowance "
                        "exceeds the ICP basin), 'always' or 'never'", choices=("auto", "always", "never"))
    coarse_distance_factor: float = param(4.0, "coarse ICP correspondence distance = factor x keyframe voxel (the basin)",
                                          lo=0.5, hi=100.0)
    fine_distance_factor: float = param(1.5, "fine ICP / fitness / information distance = factor x keyframe voxel",
                                        lo=0.5, hi=100.0)
    icp_basin_angle_deg: float = param(10.0, "ICP from the guess is trusted for rotation errors up to this (deg)",
                                       lo=0.0, hi=180.0)
    fpfh_radius_factor: float = param(5.0, "FPFH feature radius = factor x keyframe voxel", lo=1.0, hi=100.0)
    ransac_max_iterations: int = param(20000, "RANSAC iterations at most (stops at 0.999 confidence)",
                                       lo=1, hi=100_000_000)
    min_fitness: float = param(0.6, "accept a loop when this fraction of the keyframe's points is matched",
                               lo=0.0, lo_open=True, hi=1.0)
    min_overlap: float = param(0.5, "... and this fraction of the candidate's points is matched back",
                               lo=0.0, hi=1.0)
    max_rmse_factor: float = param(0.6, "... and the inlier RMSE is at most this x the fine distance (random pairs: "
                                   "~0.77)", lo=0.0, lo_open=True, hi=1.0)
    min_conditioning: float = param(0.02, "... and the matched normals fix a translation: smallest eigenvalue of "
                                    "mean n n^T at least this (1/3 = isotropic, 0 = one plane)", lo=0.0, hi=0.34)
    edge_prune_threshold: float = param(0.25, "the optimiser drops loop edges whose line-process confidence falls "
                                        "below this", lo=0.0, hi=1.0)
    preference_loop_closure: float = param(1.0, "line-process scale: larger keeps more loop edges", lo=0.0,
                                           lo_open=True, hi=1000.0)
    max_iterations: int = param(100, "Levenberg-Marquardt iterations per optimisation pass", lo=1, hi=100000)


@dataclass
class Config:
    """The whole configuration. ``Config()`` is the default method."""

    seed: int = param(0, "seed of every random step (noise, sampling)", lo=0, hi=2**32 - 1)
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    icp: IcpConfig = field(default_factory=IcpConfig)
    frame_to_frame: FrameToFrameConfig = field(default_factory=FrameToFrameConfig)
    keyframe: KeyframeConfig = field(default_factory=KeyframeConfig)
    map: MapConfig = field(default_factory=MapConfig)
    localization: LocalizationConfig = field(default_factory=LocalizationConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    loop_closure: LoopClosureConfig = field(default_factory=LoopClosureConfig)

    # ---------------------------------------------------------------- helpers
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def save(self, path: str | Path) -> None:
        """Write the fully resolved config as YAML (atomically)."""
        atomic_write_text(path, self.to_yaml())

    def with_overrides(self, overrides: dict[str, Any], source: str = "overrides") -> "Config":
        """A validated copy with dotted-key overrides, e.g. ``{"keyframe.min_distance": 0.2}``."""
        nested: dict = self.to_dict()
        for dotted, value in overrides.items():
            node = nested
            parts = dotted.split(".")
            for part in parts[:-1]:
                if not isinstance(node.get(part), dict):
                    raise ConfigError(f"{source}: unknown config section {part!r} in key {dotted!r}; "
                                      f"known sections: {', '.join(_section_names())}")
                node = node[part]
            node[parts[-1]] = value
        return config_from_dict(nested, source=source)

    @staticmethod
    def describe() -> list[dict]:
        """Every field: key, default, doc and allowed range (for docs and widgets)."""
        rows = []
        for key, f, default in _walk_fields(Config):
            rows.append({"key": key, "default": default, "doc": f.metadata.get("doc", ""),
                         "allowed": _allowed_text(f)})
        return rows


# ------------------------------------------------------------------ validation
def _section_names() -> list[str]:
    return [f.name for f in dataclasses.fields(Config) if dataclasses.is_dataclass(_resolve(f))]


def _resolve(f: dataclasses.Field):
    """The real type of a dataclass field (annotations are strings here)."""
    return _FIELD_TYPES[id(f)]


def _walk_fields(cls, prefix=""):
    inst = cls()
    for f in dataclasses.fields(cls):
        typ = _resolve(f)
        if dataclasses.is_dataclass(typ):
            yield from _walk_fields(typ, prefix + f.name + ".")
        else:
            yield prefix + f.name, f, getattr(inst, f.name)


def _allowed_text(f: dataclasses.Field) -> str:
    meta = f.metadata
    typ = _resolve(f)
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    if typ is bool:
        return "true or false"
    lo, hi = meta.get("lo"), meta.get("hi")
    name = "integer" if typ is int else "number"
    text = "value"
    if lo is not None:
        text = f"{lo} {'<' if meta.get('lo_open') else '<='} {text}"
    if hi is not None:
        text = f"{text} {'<' if meta.get('hi_open') else '<='} {hi}"
    return name if text == "value" else f"{name}, {text}"


def _check_value(key: str, f: dataclasses.Field, value, source: str):
    typ = _resolve(f)
    meta = f.metadata
    allowed = _allowed_text(f)
    where = f"{source}: {key} = {value!r}"
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} has the wrong type; allowed: {allowed}")
        return value
    if typ in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} has the wrong type; allowed: {allowed}")
        if typ is int:
            if isinstance(value, float) and not value.is_integer():
                raise ConfigError(f"{where} is not an integer; allowed: {allowed}")
            value = int(value)
        else:
            value = float(value)
            if not math.isfinite(value):
                raise ConfigError(f"{where} is not finite; allowed: {allowed}")
        lo, hi = meta.get("lo"), meta.get("hi")
        bad_lo = lo is not None and (value <= lo if meta.get("lo_open") else value < lo)
        bad_hi = hi is not None and (value >= hi if meta.get("hi_open") else value > hi)
        if bad_lo or bad_hi:
            raise ConfigError(f"{where} is out of range; allowed: {allowed} ({meta.get('doc', '')})")
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} has the wrong type; allowed: {allowed}")
        if meta.get("choices") and value not in meta["choices"]:
            raise ConfigError(f"{where} is not allowed; allowed: {allowed}")
        return value
    return value


def _build(cls, data: Any, source: str, prefix: str):
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: {prefix.rstrip('.') or 'the top level'} must be a mapping of keys to values, "
                          f"got {type(data).__name__}")
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = [k for k in data if k not in known]
    if unknown:
        key = unknown[0]
        hint = difflib.get_close_matches(str(key), list(known), n=1)
        did_you_mean = f" (did you mean '{prefix}{hint[0]}'?)" if hint else ""
        raise ConfigError(f"{source}: unknown key '{prefix}{key}'{did_you_mean}; "
                          f"known keys here: {', '.join(known)}")
    kwargs = {}
    for name, f in known.items():
        if name not in data:
            continue
        typ = _resolve(f)
        if dataclasses.is_dataclass(typ):
            kwargs[name] = _build(typ, data[name], source, prefix + name + ".")
        else:
            kwargs[name] = _check_value(prefix + name, f, data[name], source)
    obj = cls(**kwargs)
    _check_cross_field(obj, source, prefix)
    return obj


def _check_cross_field(obj, source: str, prefix: str) -> None:
    if isinstance(obj, MapConfig) and not obj.clamp_min < obj.occupancy_threshold < obj.clamp_max:
        raise ConfigError(f"{source}: {prefix}clamp_min < {prefix}occupancy_threshold < {prefix}clamp_max must hold, "
                          f"got {obj.clamp_min} / {obj.occupancy_threshold} / {obj.clamp_max}")


def config_from_dict(data: dict, source: str = "<dict>") -> Config:
    """Validate a (possibly partial) nested dict onto the defaults."""
    return _build(Config, data, source, "")


def load_config(path_or_name: str | Path | None = None) -> Config:
    """Load a config from a YAML path, or a shipped name (``"thesis"``, ``"default"``).

    ``None`` returns the default ``Config()``. Missing keys take their defaults.
    """
    if path_or_name is None:
        return Config()
    path = Path(path_or_name)
    if not path.suffix and not path.exists():
        shipped = CONFIG_DIR / f"{path_or_name}.yaml"
        if not shipped.is_file():
            names = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
            raise ConfigError(f"no config file {path} and no shipped config named {path_or_name!r}; "
                              f"shipped: {', '.join(names)}")
        path = shipped
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    return config_from_dict(data or {}, source=str(path))


def _index_field_types(cls, out: dict) -> dict:
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        out[id(f)] = hints[f.name]
        if dataclasses.is_dataclass(hints[f.name]):
            _index_field_types(hints[f.name], out)
    return out


_FIELD_TYPES: dict[int, type] = _index_field_types(Config, {})
