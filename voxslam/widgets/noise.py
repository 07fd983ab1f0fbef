"""Widgets of the noise chapter: sliders for the mask (mu, sigma, p) and the noise model."""

from __future__ import annotations

import dataclasses

import matplotlib.pyplot as plt
import numpy as np

from ..core.config import NoiseConfig
from ..noise import apply_noise
from ..viz.noise import before_after_figure, plot_displacement_histograms
from .output import render_into

__all__ = ["noise_explorer"]


def noise_explorer(points: np.ndarray, cfg: NoiseConfig | None = None, *, seed: int = 0,
                   max_points: int = 20000, show_3d: bool = True):
    """An ipywidgets box: sliders for ``mean`` (mm), ``std`` (mm), ``probability`` and the
    noise ``model``; each change re-applies :func:`voxslam.noise.apply_noise` (seeded) to
    the sensor-frame ``points`` and redraws the per-axis displacement histograms, the
    fraction touched and (``show_3d``) the before/after 3D view.
    Returns the widget (display it as the cell's last expression).
    """
    import ipywidgets as widgets
    from IPython.display import display

    cfg = cfg or NoiseConfig()
    style = {"description_width": "110px"}
    mean = widgets.FloatSlider(value=cfg.mean * 1000, min=-20, max=20, step=0.5, description="mean μ [mm]",
                               style=style, continuous_update=False)
    std = widgets.FloatSlider(value=cfg.std * 1000, min=0, max=50, step=0.5, description="std σ [mm]",
                              style=style, continuous_update=False)
    prob = widgets.FloatSlider(value=cfg.probability, min=0, max=1, step=0.05, description="probability p",
                               style=style, continuous_update=False)
    model = widgets.Dropdown(options=["mask", "sensor", "both"], value=cfg.model, description="model", style=style)
    out = widgets.Output()
    pts = np.asarray(points, dtype=np.float64)

    def redraw(*_):
        current = dataclasses.replace(cfg, mean=mean.value / 1000, std=std.value / 1000,
                                      probability=prob.value, model=model.value)
        res = apply_noise(pts, current, seed, return_touched=True)
        d = (res.points - pts)[res.touched]

        def show():  # rendered into ``out`` by the kernel (see voxslam.widgets.output)
            print(f"{res.touched.sum()} of {len(pts)} points perturbed "
                  f"(fraction {res.fraction_touched:.3f}; mask p = {current.probability:g})")
            gauss = current.model == "mask"
            axes = plot_displacement_histograms(d, current.mean if gauss else None, current.std if gauss else None,
                                                title=f"displacement of the perturbed points ({current.model})")
            plt.show(axes[0].figure)
            if show_3d:
                display(before_after_figure(pts, res.points, res.touched, max_points=max_points, seed=seed))

        render_into(out, show)

    for w in (mean, std, prob, model):
        w.observe(redraw, names="value")
    redraw()
    return widgets.VBox([widgets.HBox([mean, std]), widgets.HBox([prob, model]), out])
