"""Plotting helpers for the notebooks (matplotlib and plotly), one module per chapter.

Algorithm modules never import from here; these functions take numpy arrays and results
and return figures. ``common`` holds the shared 3D point-cloud and trajectory views.
"""
