"""ipywidgets helpers for the notebooks' parameter sliders (kept apart from algorithms)."""
