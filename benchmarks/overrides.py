"""Config overrides on a benchmark's command line: ``KEY=VALUE`` items (values read as YAML scalars)."""

from __future__ import annotations

import yaml

__all__ = ["parse_assignment"]


def parse_assignment(item: str) -> tuple[str, object]:
    """``"odometry.local_map_keyframes=15"`` -> ``("odometry.local_map_keyframes", 15)``; a
    ValueError naming the item when it has no ``=``."""
    key, sep, value = item.partition("=")
    if not sep:
        raise ValueError(f"expected KEY=VALUE, got {item!r}")
    return key.strip(), yaml.safe_load(value)
