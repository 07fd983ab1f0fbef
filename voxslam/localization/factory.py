"""The localizer a configuration selects (``localization.method``), without loop closure.

``voxslam.pipeline.make_localizer`` adds loop closure on top when ``loop_closure.enabled``.
"""

from __future__ import annotations

from ..core.config import Config
from ..core.errors import ConfigError
from .base import Localizer
from .odometry.localizer import LocalMapOdometry
from .thesis import ThesisLocalizer

__all__ = ["make_base_localizer"]


def make_base_localizer(config: Config | None = None) -> Localizer:
    """The localizer selected by ``config.localization.method`` (without loop closure)."""
    config = config or Config()
    method = config.localization.method
    if method == "thesis":
        return ThesisLocalizer(config)
    if method == "local_map":
        return LocalMapOdometry(config)
    raise ConfigError(f"localization.method = {method!r} has no localizer; known: 'thesis', 'local_map'")
