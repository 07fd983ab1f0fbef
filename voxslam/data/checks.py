"""Checks shared by the readers: what to do with frames that have no valid points.

The agreed rule (bags, RGB-D folders and the simulator behave the same):

- ``on_empty="keep"`` (default): a frame without valid points (a cloud of NaN/inf only, an
  all-zero depth image, or nothing inside the depth range) is yielded as an empty
  :class:`~voxslam.core.frame.Frame` -- it keeps its place, so ``Frame.index`` stays
  0..len-1 and ``len()`` stays right; the localizers flag it (branch ``"skipped"``) and
  reuse the previous pose. The reader records it in ``dataset.empty_frames`` (frame index
  -> what it was) and, at the end of each pass over the frames, issues one
  :class:`~voxslam.core.errors.EmptyFramesWarning` saying how many frames were empty and
  which (the CLI prints it as one line).
- ``on_empty="error"``: the first such frame raises :class:`~voxslam.core.errors.DatasetError`
  naming it.
"""

from __future__ import annotations

import warnings

from ..core.errors import DatasetError, EmptyFramesWarning

__all__ = ["ON_EMPTY", "check_on_empty", "refuse_empty", "warn_empty"]

#: accepted values of ``on_empty`` (CLI ``--on-empty``); the first is the default
ON_EMPTY = ("keep", "error")

_SHOWN = 8  # frames named in a warning


def check_on_empty(on_empty, source) -> str:
    """``on_empty`` validated (a :class:`DatasetError` naming the choices otherwise)."""
    if on_empty not in ON_EMPTY:
        raise DatasetError(f"{source}: on_empty must be 'keep' or 'error', got {on_empty!r} "
                           "(CLI: --on-empty keep|error)")
    return on_empty


def refuse_empty(source, index: int, label: str, reason: str) -> DatasetError:
    """The error of ``on_empty="error"`` for frame ``index`` (``label`` says what it was)."""
    return DatasetError(
        f"{source}: frame {index} ({label}) has no valid points ({reason}); refused because of "
        "--on-empty error (Python: on_empty='error'). Use --on-empty keep (Python: on_empty='keep', the "
        "default) to keep such frames as empty frames, which the localizer skips"
    )


def warn_empty(source, empties: dict[int, str], total: int, reason: str, stacklevel: int = 3) -> None:
    """One :class:`EmptyFramesWarning` for the empty frames ``{index: label}`` of one pass."""
    if not empties:
        return
    items = sorted(empties.items())
    shown = ", ".join(f"{i} ({label})" for i, label in items[:_SHOWN])
    if len(items) > _SHOWN:
        shown += f", ... and {len(items) - _SHOWN} more"
    warnings.warn(
        f"{source}: {len(items)} of {total} frames had no valid points ({reason}) and were kept as empty "
        f"frames, which the localizer skips: frame {shown}. Use --on-empty error (Python: on_empty='error') "
        "to refuse such input",
        EmptyFramesWarning, stacklevel=stacklevel,
    )
