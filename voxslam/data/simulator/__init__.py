"""The built-in simulated RGB-D sequence: two furnished rooms, a hand-held camera, a
Kinect-like depth-noise model, written as a ROS2 bag with ground truth.

- :mod:`.scene` — the rooms and furniture (Open3D triangle meshes + exact inside tests),
  and the ground-truth surface sampler.
- :mod:`.sensor` — the depth-noise model (pure numpy, no rendering needed).
- :mod:`.render` — noise-free ray-cast depth/colour images (Open3D ``RaycastingScene``).
- :mod:`.path` — the smooth hand-held camera route with a revisit of its start.
- :mod:`.generate` — :func:`simulate` / :func:`simulate_default`: frames -> bag.
- :mod:`.dataset` — :func:`default_sequence_dataset`: the bag as a dataset that knows its
  ground-truth surface.

Quick start::

    from voxslam.data.simulator import default_sequence_dataset
    data = default_sequence_dataset()     # generates data/sim_default/bag on first use
    surface = data.reference_surface()    # (M, 3) world-frame ground-truth points
"""

from ...core.sensor import DepthNoiseModel, apply_depth_noise, axial_sigma
from .dataset import SimulatedDataset, default_sequence_dataset, open_simulated
from .generate import (
    DEFAULT_DURATION,
    DEFAULT_RATE,
    DEFAULT_RESOLUTION,
    GENERATOR_VERSION,
    data_dir,
    default_sequence_path,
    intrinsics_for,
    read_metadata,
    simulate,
    simulate_default,
)

__all__ = [
    "DEFAULT_DURATION",
    "DEFAULT_RATE",
    "DEFAULT_RESOLUTION",
    "GENERATOR_VERSION",
    "DepthNoiseModel",
    "SimulatedDataset",
    "apply_depth_noise",
    "axial_sigma",
    "data_dir",
    "default_sequence_dataset",
    "default_sequence_path",
    "intrinsics_for",
    "open_simulated",
    "read_metadata",
    "simulate",
    "simulate_default",
]
