"""Foundations every stage uses: rigid transforms (:mod:`.se3`), the :class:`Frame` and
:class:`Trajectory` contracts, the pinhole camera, the depth-noise sensor model
(:mod:`.sensor`), the typed configuration (:mod:`.config`), the error types (:mod:`.errors`)
and atomic file writing (:mod:`.fileio`). Imports nothing else from voxslam.
"""
