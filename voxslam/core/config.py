"""One typed, validated configuration for the whole method.

Few sections, one per concern: ``seed``; ``localization.method`` (which localizer runs);
``sensor`` (the depth range every stage shares); ``noise`` (synthetic noise); ``map`` (the
voxel map, whose ``voxel_size`` is the one base resolution); ``keyframe`` (the keyframe test
both localizers share); one section per method: ``thesis`` (the thesis's localizer),
``odometry`` (the default local-map localizer) and ``loop_closure``; ``nav_grid`` (the 2D
navigation grid written with the results). Values nobody tunes
(solver convergence, iteration caps, internal factors) are documented constants of the
module that uses them. Every field has a documented unit and an allowed range; YAML files
may set any subset of fields, and anything unknown or out of range is a
:class:`~voxslam.core.errors.ConfigError` naming the key, the file and what is allowed. A
key of an earlier layout (``preprocess.voxel_size``, ``odometry.max_iterations``, ...) is an
error that names its new key or constant (:data:`MOVED_KEYS`).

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

from .errors import ConfigError
from .fileio import atomic_write_text, dump_yaml, read_yaml

__all__ = [
    "Config",
    "MOVED_KEYS",
    "load_config",
    "config_from_dict",
    "unused_settings",
    "doubtful_settings",
    "CONFIG_DIR",
]

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"


def param(default, doc: str, *, lo=None, hi=None, lo_open=False, hi_open=False, choices=None):
    """A config field with its documentation and allowed range (inclusive unless *_open)."""
    meta = {"doc": doc, "lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "choices": choices}
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------- sections
#: Default far limit of the sensor (m): the odometry's crop and the voxel map's ray cut.
SENSOR_MAX_RANGE = 5.0


@dataclass
class SensorConfig:
    """The depth sensor's usable range, shared by every stage that crops by range.

    ``max_range`` cuts the voxel map's rays (every method) and crops the frames of the
    ``local_map`` odometry; ``min_range`` is the odometry's near limit. Two stages keep the
    thesis's behaviour and crop nothing (constants, see their modules): the thesis
    localizer's frames (:data:`voxslam.localization.thesis.FRAME_MIN_RANGE` /
    ``FRAME_MAX_RANGE``) and the loop-closure keyframe clouds
    (:data:`voxslam.loops.verification.NODE_MIN_RANGE` / ``NODE_MAX_RANGE``). Making them
    follow this section would change their results (points beyond 5 m would no longer be
    registered). The depth-noise model of the residual weights (Kinect v1,
    :func:`voxslam.core.sensor.axial_sigma`) is fixed, not configured."""

    min_range: float = param(0.0, "drop points closer than this to the sensor (m) (local_map odometry)",
                             lo=0.0, hi=100.0)
    max_range: float = param(SENSOR_MAX_RANGE, "farthest usable depth (m): odometry crop and map ray cut; "
                             "0 = unlimited", lo=0.0, hi=1000.0)


@dataclass
class NoiseConfig:
    """Synthetic noise (thesis 4.1.2): the per-point mask and a depth sensor model."""

    model: str = param("mask", "'mask' (thesis), 'sensor' (depth-dependent along the ray) or 'both'",
                       choices=("mask", "sensor", "both"))
    mean: float = param(0.0, "mean of the per-axis Gaussian offset (m)", lo=-1.0, hi=1.0)
    std: float = param(0.01, "std-dev of the per-axis Gaussian offset (m)", lo=0.0, hi=1.0)
    probability: float = param(0.3, "probability that a point is perturbed", lo=0.0, hi=1.0)


@dataclass
class MapConfig:
    """The probabilistic voxel map (Bonxai/OctoMap semantics). ``voxel_size`` is the one base
    resolution: the thesis downsamples frames to it, loop-closure keyframe clouds use it and
    the odometry's cells are ``odometry.voxel_factor`` times it. Rays are cut at
    ``sensor.max_range``."""

    voxel_size: float = param(0.05, "map voxel edge length (m); the base size of every cloud", lo=0.001, hi=10.0)
    prob_hit: float = param(0.7, "occupancy probability of a ray endpoint", lo=0.5, lo_open=True, hi=1.0, hi_open=True)
    prob_miss: float = param(0.4, "occupancy probability of a traversed cell", lo=0.0, lo_open=True, hi=0.5, hi_open=True)
    clamp_min: float = param(0.12, "lower probability clamp", lo=0.0, lo_open=True, hi=0.5)
    clamp_max: float = param(0.97, "upper probability clamp", lo=0.5, hi=1.0, hi_open=True)
    occupancy_threshold: float = param(0.5, "a cell is occupied above this probability", lo=0.0, lo_open=True, hi=1.0, hi_open=True)
    ray_casting: bool = param(True, "clear free space along rays (False: endpoints only)")
    max_memory_gb: float = param(0.0, "refuse to grow one voxel map past this many GiB (free space fills "
                                 "1/voxel_size^3 cells); 0: a quarter of this machine's RAM", lo=0.0, hi=1e6)


#: Default obstacle band of the navigation grid (m above the floor), see NavGridConfig.
NAV_GRID_MIN_HEIGHT, NAV_GRID_MAX_HEIGHT = 0.10, 1.5


@dataclass
class NavGridConfig:
    """The 2D occupancy grid for a ground robot projected from the voxel map
    (:mod:`voxslam.mapping.navgrid`; ``grid.pgm`` / ``grid.yaml`` and ``/voxslam/grid`` in a
    results folder): a column is occupied when an occupied voxel lies in the band
    ``[min_height, max_height]`` above the floor. The defaults suit an indoor base up to
    about 1.5 m tall (tables and shelves block it; the ceiling does not); ``min_height`` is
    two default voxels, above the floor's voxel staircase and the depth noise on it."""

    min_height: float = param(NAV_GRID_MIN_HEIGHT, "lowest obstacle height above the floor (m); lower cells "
                              "(the floor, cables, door sills) count as drivable; at least about 2 voxels",
                              lo=0.0, hi=10.0)
    max_height: float = param(NAV_GRID_MAX_HEIGHT, "highest obstacle height above the floor (m), the robot's "
                              "height: cells above it (ceiling, overhangs) do not block", lo=0.0, lo_open=True,
                              hi=100.0)


@dataclass
class LocalizationConfig:
    """Which localization method runs."""

    method: str = param("local_map", "'thesis' (frame-to-frame + keyframes, 4.1.3; section thesis) or "
                        "'local_map' (robust ICP against a local voxel map; section odometry)",
                        choices=("thesis", "local_map"))


@dataclass
class KeyframeConfig:
    """The keyframe test both methods share (thesis 4.1.3): a new keyframe when the motion
    from the last one exceeds a distance or an angle; it is inserted into the map when its
    novelty ratio exceeds a threshold."""

    min_distance: float = param(0.10, "new keyframe when motion from the keyframe exceeds this (m)", lo=0.0, hi=100.0)
    min_angle_deg: float = param(3.0, "... or when it rotates more than this (deg)", lo=0.0, hi=180.0)
    novelty_threshold: float = param(0.05, "insert into the map when the novelty ratio exceeds this", lo=0.0, hi=1.0)


@dataclass
class ThesisConfig:
    """The thesis's localizer (method 'thesis', 4.1.3): per-frame preprocessing, frame-to-frame
    ICP and its acceptance test. Frames are downsampled to ``map.voxel_size``; the fixed
    values (no range crop, map crop box, novelty sampling, ICP convergence) are constants of
    :mod:`voxslam.localization.thesis` and :class:`IcpConfig`."""

    icp_method: str = param("point_to_plane", "ICP error metric of every registration",
                            choices=("point_to_plane", "point_to_point"))
    correspondence_distance: float = param(0.2, "max correspondence distance (m) of the frame-to-frame, "
                                           "frame-to-keyframe and frame-to-map ICP and of the novelty match",
                                           lo=0.0, lo_open=True, hi=100.0)
    check_every: int = param(3, "every n-th frame since the last map update forces a keyframe check", lo=1, hi=10000)
    min_fitness: float = param(0.98, "accept frame-to-frame ICP only above this fitness", lo=0.0, hi=1.0)
    max_rmse: float = param(0.02, "accept frame-to-frame ICP only below this inlier RMSE (m)",
                            lo=0.0, lo_open=True, hi=10.0)
    max_step_distance: float = param(0.06, "accept frame-to-frame ICP only if the step is shorter (m)",
                                     lo=0.0, lo_open=True, hi=100.0)
    max_step_angle_deg: float = param(1.0, "accept frame-to-frame ICP only if the step rotates less (deg)",
                                      lo=0.0, lo_open=True, hi=180.0)
    outlier_nb_neighbors: int = param(20, "neighbours considered by the statistical outlier filter", lo=1, hi=200)
    outlier_std_ratio: float = param(2.0, "std-dev multiplier of the outlier filter", lo=0.0, lo_open=True, hi=20.0)
    normal_radius_factor: float = param(15.0, "normal radius = factor x map.voxel_size (frames and map cloud)",
                                        lo=0.5, hi=100.0)


@dataclass
class OdometryConfig:
    """The 'local_map' localizer (voxslam.localization.odometry): robust point-to-plane ICP against a local
    voxel map, constant-velocity prior, coarse-to-fine, failure fallback (beyond the thesis).
    Frames are cropped to the ``sensor`` range; keyframes and map insertion follow section
    ``keyframe``. Solver and internal factors are constants of
    :mod:`voxslam.localization.odometry.localizer`."""

    voxel_factor: float = param(1.0, "frame downsampling cell and local-map cell = factor x map.voxel_size",
                                lo=0.1, hi=40.0)
    motion_prior: bool = param(True, "constant-velocity initial guess (False: the last pose, as the thesis)")
    local_map: bool = param(True, "register against the local map of keyframes (False: the previous frame only)")
    local_map_keyframes: int = param(5, "with local_map, the local map keeps the cells seen by the last N keyframes "
                                     "(a sliding window; 0 = every cell within 10 m of the last keyframe; a camera "
                                     "that stays in one room gains from 15)", lo=0, hi=100000)
    coarse_to_fine: bool = param(True, "first align a coarser copy of the frame (fewer points, wider basin)")
    robust_kernel: str = param("tukey", "IRLS kernel of the point-to-plane residuals",
                               choices=("tukey", "huber", "cauchy", "none"))
    depth_weighting: bool = param(True, "weight residuals by the inverse depth-noise variance sigma(z)^-2 "
                                  "(Kinect v1 model, voxslam.core.sensor.axial_sigma)")
    map_variance: bool = param(True, "with depth_weighting, add the map point's variance (running mean of its "
                               "views' depth-noise variances) to each residual's variance")
    anisotropic_variance: bool = param(True, "with depth_weighting, registration takes each point's depth noise "
                                       "along its viewing ray (its share along the map normal, sigma^2 cos^2) plus "
                                       "the pixel's lateral extent (z / 580 px)^2; the map keeps the axial variance. Needs "
                                       "coarse_to_fine: alone, the fine stage's basin is narrower")
    failure_checks: bool = param(True, "detect failed/degenerate registrations and keep the motion prior")
    min_fitness: float = param(0.3, "failure: fewer frame points than this fraction matched in the fine stage",
                               lo=0.0, hi=1.0)
    max_correction: float = param(0.1, "failure: registration moves the prior by more than this (m) (an "
                                  "implausible jump at hand-held speed and frame rate)", lo=0.0, lo_open=True,
                                  hi=100.0)
    max_correction_deg: float = param(5.0, "failure: ... or rotates it by more than this (deg)", lo=0.0,
                                      lo_open=True, hi=180.0)
    weak_axes: str = param("smooth", "with failure_checks, translation axes the geometry leaves (nearly) free "
                           "(conditioning below MIN_CONDITIONING: a wall, a corridor): 'prior' keeps the motion "
                           "prior's position along them (solution remapping); 'colour' also takes the shift that "
                           "aligns the frame's colours with the last keyframes' (Park et al. 2017 residual, "
                           "voxslam.localization.odometry.photometric) when the frames have colour and it has a "
                           "clear minimum; 'smooth' switches nothing: in a registration whose cost is continuous in "
                           "the input (shifted grid, plane field), a soft motion prior and, with coloured frames, the "
                           "photometric residual against the local map's intensity field hold them; 'smooth_prior': "
                           "the same without the colour (see voxslam.localization.odometry.localizer)",
                           choices=("colour", "prior", "smooth", "smooth_prior"))
    reset_after_s: float = param(0.5, "lost: after this long without an accepted registration (s) the local map "
                                 "restarts at the predicted pose; 0 = never", lo=0.0, hi=3600.0)


@dataclass
class LoopClosureConfig:
    """Loop closure over keyframes and robust pose-graph optimisation (beyond the thesis).
    Keyframe clouds are at ``map.voxel_size``; their preprocessing, ICP, the drift margins, the
    FPFH/RANSAC and optimiser settings are constants of :mod:`voxslam.loops.verification`,
    :mod:`voxslam.loops.detection` and :mod:`voxslam.loops.localizer` (it reads no other
    section's fields)."""

    enabled: bool = param(True, "detect loops, optimise the keyframe pose graph and rebuild the map (thesis: off)")
    optimize: str = param("online", "'online': optimise at every accepted loop; 'end': once after the last frame",
                          choices=("online", "end"))
    node_distance: float = param(0.2, "a frame becomes a graph keyframe when it moved this far from the last (m)",
                                 lo=0.0, lo_open=True, hi=100.0)
    min_node_gap: int = param(10, "a loop candidate is at least this many keyframes back", lo=1, hi=100000)
    search_radius: float = param(0.75, "candidates lie within this distance of the keyframe (m), plus the drift allowance",
                                 lo=0.0, hi=1000.0)
    max_view_angle_deg: float = param(45.0, "candidates face within this angle of the keyframe (deg), plus drift",
                                      lo=0.0, hi=180.0)
    drift_per_m: float = param(0.05, "largest odometry drift per metre of path (fraction): grows the search radius "
                               "and bounds a loop's correction", lo=0.0, hi=1.0)
    coarse: str = param("auto", "FPFH + RANSAC before ICP: 'auto' (when ICP from the guess fails and the allowance "
                        "exceeds the ICP basin), 'always' or 'never'", choices=("auto", "always", "never"))
    min_fitness: float = param(0.6, "accept a loop when this fraction of the keyframe's points is matched",
                               lo=0.0, lo_open=True, hi=1.0)
    min_overlap: float = param(0.5, "... and this fraction of the candidate's points is matched back",
                               lo=0.0, hi=1.0)


# ------------------------------------------------------- solver parameter bundles
# Not config sections: the parameters of one preprocessing / ICP call. The localizers build
# them from their section and their module's constants; tests and widgets may vary them.
@dataclass
class PreprocessConfig:
    """Parameters of :func:`voxslam.localization.preprocess.preprocess_frame` (thesis 4.1.3):
    range crop, voxel downsampling, statistical outliers, normals. Defaults = the thesis's."""

    voxel_size: float = 0.05            # voxel-grid cell (m); centroid per cell
    downsample: bool = True             # voxel-grid downsampling of each frame
    outlier_removal: bool = True        # statistical outlier removal after downsampling
    outlier_nb_neighbors: int = 20      # neighbours considered by the outlier filter
    outlier_std_ratio: float = 2.0      # std-dev multiplier of the outlier filter
    normal_radius_factor: float = 15.0  # normal radius = factor x voxel_size
    normal_max_nn: int = 30             # at most this many neighbours for a normal
    min_range: float = 0.0              # drop points closer than this (m)
    max_range: float = 0.0              # drop points farther than this (m); 0 disables


@dataclass
class IcpConfig:
    """Settings of one ICP call (:func:`voxslam.localization.registration.register`).
    Defaults = the thesis's: at most 50 iterations, stop when fitness and inlier RMSE change
    by less than 1e-3 (relative)."""

    method: str = "point_to_plane"      # 'point_to_plane' or 'point_to_point'
    max_iterations: int = 50
    relative_fitness: float = 1e-3
    relative_rmse: float = 1e-3


@dataclass
class Config:
    """The whole configuration. ``Config()`` is the default method."""

    seed: int = param(0, "seed of every random step (noise, sampling)", lo=0, hi=2**32 - 1)
    localization: LocalizationConfig = field(default_factory=LocalizationConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    map: MapConfig = field(default_factory=MapConfig)
    keyframe: KeyframeConfig = field(default_factory=KeyframeConfig)
    thesis: ThesisConfig = field(default_factory=ThesisConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    loop_closure: LoopClosureConfig = field(default_factory=LoopClosureConfig)
    nav_grid: NavGridConfig = field(default_factory=NavGridConfig)

    def __post_init__(self) -> None:
        # Config(map=5) or Config(seed=-1) typed in Python: refused here, not deep in a run
        for f in dataclasses.fields(self):
            typ = _resolve(f)
            value = getattr(self, f.name)
            if dataclasses.is_dataclass(typ):
                if not isinstance(value, typ):
                    raise ConfigError(f"Config({f.name}=...) must be a {typ.__name__}, got {type(value).__name__} "
                                      f"{value!r}; change single values with Config().with_overrides("
                                      f"{{'{f.name}.KEY': VALUE}})")
            else:   # a numpy scalar (np.int64 from an array) as the Python number it holds
                value = value.item() if hasattr(value, "item") and hasattr(value, "dtype") else value
                setattr(self, f.name, _check_value(f.name, f, value, "Config()"))

    # ---------------------------------------------------------------- helpers
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_yaml(self) -> str:
        return dump_yaml(self.to_dict())

    def save(self, path: str | Path) -> None:
        """Write the fully resolved config as YAML (atomically)."""
        atomic_write_text(path, self.to_yaml())

    def with_overrides(self, overrides: dict[str, Any], source: str = "overrides") -> "Config":
        """A validated copy with dotted-key overrides, e.g. ``{"keyframe.min_distance": 0.2}``.
        A section given as a dict (``{"loop_closure": {"optimize": "end"}}``) changes the keys
        it names and keeps the rest of this config's section."""
        if not isinstance(overrides, dict):
            raise ConfigError(f"{source}: overrides must be a dict of dotted keys to values, e.g. "
                              f"{{'keyframe.min_distance': 0.2}}, got {type(overrides).__name__}")
        nested: dict = self.to_dict()
        for dotted, value in overrides.items():
            if not isinstance(dotted, str):
                raise ConfigError(f"{source}: override key {dotted!r} is not a string; keys are dotted names "
                                  "such as 'keyframe.min_distance'")
            if dotted in MOVED_KEYS:
                raise _moved_error(source, dotted)
            node = nested
            parts = dotted.split(".")
            for part in parts[:-1]:
                if not isinstance(node.get(part), dict):
                    raise ConfigError(f"{source}: unknown config section {part!r} in key {dotted!r}; "
                                      f"known sections: {', '.join(_section_names())}")
                node = node[part]
            if isinstance(node.get(parts[-1]), dict):   # a whole section: merge, do not reset its other keys
                if not isinstance(value, dict):
                    raise ConfigError(f"{source}: {dotted!r} is a config section; give its keys as a dict "
                                      f"({{'{dotted}': {{'key': value}}}}) or as dotted keys ('{dotted}.key'), "
                                      f"got {value!r}")
                _merge_section(node[parts[-1]], value)
            else:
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


def unused_settings(config: Config, noise: bool, in_map: bool = False) -> list[str]:
    """One line per section whose settings differ from ``Config()``'s yet do nothing in a run
    of ``config`` (``noise``: whether the run applies the synthetic noise; ``in_map``: a run
    in a saved map, which closes no loops): ``noise`` on a clean run, the section of the method
    not selected (``odometry`` under ``thesis``, ``thesis`` under ``local_map``),
    ``loop_closure`` with ``enabled: false`` or in a saved map. Each names the keys and what
    would use them; the run's config.yaml records them all the same."""
    default, given = Config().to_dict(), config.to_dict()

    def changed(section: str, skip: tuple[str, ...] = ()) -> list[str]:
        return [f"{section}.{k}" for k, v in given[section].items() if k not in skip and v != default[section][k]]

    method = config.localization.method
    other = "odometry" if method == "thesis" else "thesis"
    checks = [(not noise, changed("noise"), "the run is clean: --noise applies them (--noise both: a clean and a "
                                            "noisy run; Python: pipeline.run(..., noise=True))"),
              (True, changed(other), f"they belong to localization.method: {'local_map' if method == 'thesis' else 'thesis'}, "
                                     f"and this run uses {method}"),
              (in_map or not config.loop_closure.enabled, changed("loop_closure", ("enabled",)),
               "a run in a saved map (--map) closes no loops" if in_map else
               "loop_closure.enabled is false (or --no-loops)")]
    if method == "local_map":   # keys of the odometry that only act under one of its switches
        odometry = given["odometry"]
        for switch, keys in _SWITCHED_KEYS:
            set_keys = [f"odometry.{k}" for k in keys if odometry[k] != default["odometry"][k]]
            checks.append((not odometry[switch], set_keys, f"{'they act' if len(set_keys) > 1 else 'it acts'} only "
                                                           f"with odometry.{switch}: true, and it is false"))
    return [f"{', '.join(keys)} set but unused: {why}" for active, keys, why in checks if active and keys]


#: odometry switches and the keys that do nothing while the switch is off
_SWITCHED_KEYS = (("depth_weighting", ("map_variance", "anisotropic_variance")),
                  ("local_map", ("local_map_keyframes",)),
                  ("failure_checks", ("min_fitness", "max_correction", "max_correction_deg")))


def doubtful_settings(config: Config) -> list[str]:
    """One line per value that is allowed but defeats its purpose in a run of ``config``:
    ``nav_grid.min_height`` below two map voxels makes the floor's own voxels (its staircase and
    the depth noise on it) obstacles in the navigation grid; loop closure whose nearest candidate
    (``min_node_gap`` keyframes of at least ``node_distance`` back) may lie less path behind than
    ``search_radius`` counts the keyframes just behind the camera, which odometry already ties,
    as loops; ``odometry.anisotropic_variance`` without ``coarse_to_fine`` (its weights narrow the
    fine stage's basin, which the coarse stage would have widened)."""
    lines = []
    floor = 2.0 * config.map.voxel_size
    if config.nav_grid.min_height < floor:
        lines.append(f"nav_grid.min_height {config.nav_grid.min_height:g} m is below two voxels (2 x map.voxel_size "
                     f"= {floor:g} m): the floor's own voxels will be obstacles in the navigation grid")
    odometry = config.odometry
    if (config.localization.method == "local_map" and odometry.depth_weighting and odometry.anisotropic_variance
            and not odometry.coarse_to_fine):
        lines.append("odometry.anisotropic_variance is on without odometry.coarse_to_fine: the fine stage alone has a "
                     "narrower basin with these weights; turn coarse_to_fine on, or anisotropic_variance off as well")
    loops = config.loop_closure
    behind = loops.min_node_gap * loops.node_distance
    if loops.enabled and behind < loops.search_radius * (1 - 1e-9):   # 3 x 0.3 m is 0.8999... m, not less than 0.9
        lines.append(f"loop_closure.min_node_gap {loops.min_node_gap} x node_distance {loops.node_distance:g} m = "
                     f"{behind:g} m of path, less than search_radius {loops.search_radius:g} m: keyframes just behind "
                     f"the camera will count as loops; use min_node_gap >= "
                     f"{math.ceil(loops.search_radius / loops.node_distance - 1e-9)} or node_distance >= "
                     f"{loops.search_radius / loops.min_node_gap:g} m")
    return lines


def _merge_section(section: dict, values: dict) -> None:
    """Update ``section`` (nested dicts) with ``values`` in place, recursing into sub-dicts."""
    for key, value in values.items():
        if isinstance(section.get(key), dict) and isinstance(value, dict):
            _merge_section(section[key], value)
        else:
            section[key] = value


# ------------------------------------------------------------------ moved keys
_TH = "voxslam.localization.thesis"
_OD = "voxslam.localization.odometry.localizer"
_LV = "voxslam.loops.verification"
_LD = "voxslam.loops.detection"
_LL = "voxslam.loops.localizer"


def _renamed(new: str) -> str:
    return f"was renamed: use {new}"


def _merged(new: str, why: str) -> str:
    return f"was merged into {new} ({why})"


def _constant(name: str, module: str, value) -> str:
    return f"is now the constant {name} = {value!r} in module {module}; it is no longer configurable"


_ICP = "voxslam.core.config.IcpConfig"

#: Keys of earlier layouts (before the sections sensor / thesis) and where they went.
#: Loading one is a ConfigError with this text, so an old file fails loudly, never silently.
MOVED_KEYS: dict[str, str] = {
    "preprocess.downsample": _constant("FRAME_DOWNSAMPLE", _TH, True),
    "preprocess.voxel_size": _merged("map.voxel_size", "the thesis downsamples frames to the map resolution"),
    "preprocess.outlier_removal": _constant("OUTLIER_REMOVAL", _TH, True),
    "preprocess.outlier_nb_neighbors": _renamed("thesis.outlier_nb_neighbors"),
    "preprocess.outlier_std_ratio": _renamed("thesis.outlier_std_ratio"),
    "preprocess.normal_radius_factor": _renamed("thesis.normal_radius_factor"),
    "preprocess.normal_max_nn": _constant("NORMAL_MAX_NN", _TH, 30),
    "preprocess.map_normal_radius_factor": _merged("thesis.normal_radius_factor",
                                                   "frames and the map cloud use the same factor of map.voxel_size"),
    "preprocess.min_range": _constant("FRAME_MIN_RANGE", _TH, 0.0) + " (the thesis crops no frame; the odometry's "
                            "range is sensor.min_range)",
    "preprocess.max_range": _constant("FRAME_MAX_RANGE", _TH, 0.0) + " (the thesis crops no frame; the odometry's "
                            "and the map's range is sensor.max_range)",
    "icp.method": _renamed("thesis.icp_method"),
    "icp.max_iterations": _constant("max_iterations", _ICP, 50),
    "icp.relative_fitness": _constant("relative_fitness", _ICP, 1e-3),
    "icp.relative_rmse": _constant("relative_rmse", _ICP, 1e-3),
    **{f"frame_to_frame.{k}": _renamed(f"thesis.{k}")
       for k in ("check_every", "min_fitness", "max_rmse", "max_step_distance", "max_step_angle_deg",
                 "correspondence_distance")},
    "keyframe.correspondence_distance": _merged("thesis.correspondence_distance", "one ICP distance of the thesis"),
    "keyframe.map_correspondence_distance": _merged("thesis.correspondence_distance", "one ICP distance of the thesis"),
    "keyframe.novelty_match_distance": _merged("thesis.correspondence_distance", "one ICP distance of the thesis"),
    "keyframe.map_crop_half_extent": _constant("MAP_CROP_HALF_EXTENT", _TH, 5.0),
    "keyframe.novelty_max_samples": _constant("NOVELTY_MAX_SAMPLES", _TH, 2000),
    "map.max_range": _renamed("sensor.max_range"),
    "odometry.voxel_size": _merged("odometry.voxel_factor", "cell = odometry.voxel_factor x map.voxel_size"),
    "odometry.map_voxel_size": _merged("odometry.voxel_factor", "cell = odometry.voxel_factor x map.voxel_size"),
    "odometry.min_range": _renamed("sensor.min_range"),
    "odometry.max_range": _renamed("sensor.max_range"),
    "odometry.min_points": _constant("MIN_POINTS", _OD, 50),
    "odometry.frame_rate": _constant("FRAME_RATE", _OD, 30.0),
    "odometry.map_radius": _constant("MAP_RADIUS", _OD, 10.0),
    "odometry.map_max_averaged": _constant("MAP_MAX_AVERAGED", _OD, 20),
    "odometry.normal_radius_factor": _constant("NORMAL_RADIUS_FACTOR", _OD, 2.0),
    "odometry.novelty_match_factor": _constant("NOVELTY_MATCH_FACTOR", _OD, 1.0),
    "odometry.kernel_scale_factor": _constant("KERNEL_SCALE_FACTOR", _OD, 0.3),
    "odometry.kernel_sigmas": _constant("KERNEL_SIGMAS", _OD, 0.0),
    "odometry.correspondence_factor": _constant("CORRESPONDENCE_FACTOR", _OD, 1.5),
    "odometry.coarse_voxel_factor": _constant("COARSE_VOXEL_FACTOR", _OD, 2.0),
    "odometry.max_iterations": _constant("MAX_ITERATIONS", _OD, 30),
    "odometry.convergence_translation": _constant("CONVERGENCE_TRANSLATION", _OD, 1e-4),
    "odometry.convergence_rotation_deg": _constant("CONVERGENCE_ROTATION_DEG", _OD, 0.005),
    "odometry.max_rmse_factor": _constant("MAX_RMSE_FACTOR", _OD, 1.0),
    "odometry.min_conditioning": _constant("MIN_CONDITIONING", _OD, 0.01),
    "odometry.photometric": _merged("odometry.weak_axes", "true = 'colour', false = 'prior'"),
    "odometry.photometric_keyframes": _constant("PHOTOMETRIC_KEYFRAMES", _OD, 3),
    "odometry.photometric_voxel_factor": _constant("PHOTOMETRIC_VOXEL_FACTOR", _OD, 0.5),
    "odometry.photometric_max_std_factor": _constant("PHOTOMETRIC_MAX_STD_FACTOR", _OD, 0.1),
    "loop_closure.node_angle_deg": _constant("NODE_ANGLE_DEG", _LL, 10.0),
    "loop_closure.voxel_size": _merged("map.voxel_size", "keyframe clouds use the map voxel size, as 0 did"),
    "loop_closure.max_points": _constant("MAX_NODE_POINTS", _LL, 4000),
    "loop_closure.max_candidates": _constant("MAX_CANDIDATES", _LD, 2),
    "loop_closure.drift_angle_deg_per_m": _constant("DRIFT_ANGLE_DEG_PER_M", _LD, 2.0),
    "loop_closure.correction_margin": _constant("CORRECTION_MARGIN", _LD, 0.05),
    "loop_closure.correction_margin_deg": _constant("CORRECTION_MARGIN_DEG", _LD, 2.0),
    "loop_closure.coarse_distance_factor": _constant("COARSE_DISTANCE_FACTOR", _LV, 4.0),
    "loop_closure.fine_distance_factor": _constant("FINE_DISTANCE_FACTOR", _LV, 1.5),
    "loop_closure.icp_basin_angle_deg": _constant("ICP_BASIN_ANGLE_DEG", _LV, 10.0),
    "loop_closure.fpfh_radius_factor": _constant("FPFH_RADIUS_FACTOR", _LV, 5.0),
    "loop_closure.ransac_max_iterations": _constant("RANSAC_MAX_ITERATIONS", _LV, 20000),
    "loop_closure.max_rmse_factor": _constant("MAX_RMSE_FACTOR", _LV, 0.6),
    "loop_closure.min_conditioning": _constant("MIN_CONDITIONING", _LV, 0.02),
    "loop_closure.edge_prune_threshold": _constant("EDGE_PRUNE_THRESHOLD", _LL, 0.25),
    "loop_closure.preference_loop_closure": _constant("PREFERENCE_LOOP_CLOSURE", _LL, 1.0),
    "loop_closure.max_iterations": _constant("OPTIMIZER_MAX_ITERATIONS", _LL, 100),
}

#: Sections of earlier layouts that no longer exist, and where their keys went.
REMOVED_SECTIONS: dict[str, str] = {
    "preprocess": "its keys moved to section thesis, map.voxel_size or constants of " + _TH,
    "icp": "thesis.icp_method; the convergence settings are the defaults of " + _ICP,
    "frame_to_frame": "its keys moved to section thesis (thesis.check_every, thesis.min_fitness, ...)",
}


def _moved_error(source: str, key: str) -> ConfigError:
    return ConfigError(f"{source}: {key} {MOVED_KEYS[key]}")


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
            raise ConfigError(f"{where} has the wrong type; allowed: {allowed}{_number_text_hint(value, typ is int)}")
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
            raise ConfigError(f"{where} has the wrong type; allowed: {allowed}{_boolean_word_hint(value)}")
        if meta.get("choices") and value not in meta["choices"]:
            raise ConfigError(f"{where} is not allowed; allowed: {allowed}")
        return value
    return value


def _number_text_hint(value, integer: bool) -> str:
    """A hint when a number arrived as text: empty otherwise. With YAML 1.2's numbers
    (:func:`~voxslam.core.fileio.read_yaml`) text that Python reads as a number was quoted, or
    is a bare ``inf`` / ``nan``, which YAML spells ``.inf`` / ``.nan``."""
    if not isinstance(value, str):
        return ""
    try:
        number = float(value.replace("_", ""))
    except ValueError:
        return ""
    if not math.isfinite(number):
        return " (YAML spells infinity .inf and not-a-number .nan)"
    shown = int(number) if integer and number.is_integer() else number
    return f" (the value is text: write it as the number {shown!r}, without quotes)"


def _boolean_word_hint(value) -> str:
    """A hint when a word YAML reads as a boolean (yes/no/on/off/true/false) reached a text key."""
    if not isinstance(value, bool):
        return ""
    return " (YAML reads yes / no / on / off / true / false as a boolean: quote the word, e.g. 'off')"


def _build(cls, data: Any, source: str, prefix: str):
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: {prefix.rstrip('.') or 'the top level'} must be a mapping of keys to values, "
                          f"got {type(data).__name__}")
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = [k for k in data if k not in known]
    for key in unknown:
        if f"{prefix}{key}" in MOVED_KEYS:
            raise _moved_error(source, f"{prefix}{key}")
        if not prefix and key in REMOVED_SECTIONS:
            sub = data[key]
            for name in sub if isinstance(sub, dict) else ():
                if f"{key}.{name}" in MOVED_KEYS:
                    raise _moved_error(source, f"{key}.{name}")
            raise ConfigError(f"{source}: section {key!r} was removed: {REMOVED_SECTIONS[key]}")
    if unknown:
        key = unknown[0]
        hint = difflib.get_close_matches(str(key), list(known), n=1)
        did_you_mean = f" (did you mean '{prefix}{hint[0]}'?)" if hint else ""
        section, _, name = str(key).partition(".")
        if name and section in known and dataclasses.is_dataclass(_resolve(known[section])):
            did_you_mean = f" (a dotted key is for overrides; in a file nest it: '{section}:' then '  {name}: ...')"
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
    if isinstance(obj, NavGridConfig) and not obj.min_height < obj.max_height:
        raise ConfigError(f"{source}: {prefix}min_height < {prefix}max_height must hold, "
                          f"got {obj.min_height} / {obj.max_height}")
    if isinstance(obj, SensorConfig) and obj.max_range and not obj.min_range < obj.max_range:
        raise ConfigError(f"{source}: {prefix}min_range < {prefix}max_range must hold (or {prefix}max_range = 0, "
                          f"unlimited), got {obj.min_range} / {obj.max_range}")


def config_from_dict(data: dict, source: str = "<dict>") -> Config:
    """Validate a (possibly partial) nested dict onto the defaults."""
    return _build(Config, data, source, "")


def load_config(path_or_name: str | Path | None = None) -> Config:
    """Load a config from a YAML path, or a shipped name (``"thesis"``, ``"default"``).

    ``None`` returns the default ``Config()``. Missing keys take their defaults.
    """
    if path_or_name is None:
        return Config()
    if isinstance(path_or_name, Config):
        return path_or_name
    if not isinstance(path_or_name, (str, Path)):
        raise ConfigError(f"load_config() takes a YAML path or a shipped name ('default', 'thesis'), got "
                          f"{type(path_or_name).__name__}" + ("; for a dict use config_from_dict() or "
                                                             "Config().with_overrides()" if isinstance(path_or_name, dict) else ""))
    path = Path(path_or_name)
    if path.suffix in (".yaml", ".yml") and not path.exists() and (CONFIG_DIR / path.name).is_file() \
            and path.parent == Path("."):
        raise ConfigError(f"no config file {path} here; the shipped one is named without its suffix: "
                          f"--config {path.stem} (or give its path, {CONFIG_DIR / path.name})")
    if not path.suffix and not path.exists():
        shipped = CONFIG_DIR / f"{path_or_name}.yaml"
        if not shipped.is_file():
            names = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
            raise ConfigError(f"no config file {path} and no shipped config named {path_or_name!r}; "
                              f"shipped: {', '.join(names)}")
        path = shipped
    data = read_yaml(path)
    return config_from_dict({} if data is None else data, source=str(path))


def _index_field_types(cls, out: dict) -> dict:
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        out[id(f)] = hints[f.name]
        if dataclasses.is_dataclass(hints[f.name]):
            _index_field_types(hints[f.name], out)
    return out


_FIELD_TYPES: dict[int, type] = _index_field_types(Config, {})
