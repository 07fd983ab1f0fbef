"""Exception types a user can trigger.

Every error caused by input (a bad path, a missing topic, an empty cloud, a bad config
value) is raised as a subclass of :class:`VoxslamError` with a message that says what went
wrong *and* what to do about it. Catch ``VoxslamError`` to handle them all.
"""


class VoxslamError(Exception):
    """Base class of every error voxslam raises on purpose."""


class ConfigError(VoxslamError, ValueError):
    """A configuration file or value is invalid (names key, file and allowed range)."""


class DatasetError(VoxslamError):
    """A dataset (bag, RGB-D folder, simulator output) cannot be opened or read."""


class PointCloud2Error(DatasetError, ValueError):
    """A sensor_msgs/PointCloud2 message is malformed or uses an unsupported layout."""


class TrajectoryError(VoxslamError, ValueError):
    """A trajectory file or array is malformed (names the file and line when known)."""


class InputError(VoxslamError, ValueError):
    """An array argument is unusable (wrong shape, NaN, empty where data is required)."""


class MapError(VoxslamError):
    """A voxel map file cannot be loaded or a map operation is invalid."""


class MapMemoryError(MapError):
    """A voxel map would grow past its memory limit (``map.max_memory_gb``): refused before
    the machine runs out of memory, with the size that was asked for and what to change."""


class MetricsError(VoxslamError, ValueError):
    """Metric inputs are inconsistent (length mismatch, too few poses, empty sets)."""


class ResultsError(VoxslamError):
    """Results cannot be written where asked (a file in the way, no permission, ...)."""


class VoxslamWarning(UserWarning):
    """Base class of every warning voxslam issues on purpose (the CLI prints each as one line)."""


class ConfigWarning(VoxslamWarning):
    """Settings that the run does not use (a section of the other method, noise on a clean run)."""


class DatasetWarning(VoxslamWarning):
    """Input that can be read but will give empty or meaningless results (identical stamps,
    poses on another clock, frames without points)."""


class EmptyFramesWarning(DatasetWarning):
    """Some frames of a dataset had no valid points; they were yielded as empty frames."""
