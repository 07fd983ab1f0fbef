"""Widgets of the data chapter: a frame slider over any dataset."""

from __future__ import annotations

from ..core.trajectory import Trajectory
from ..data.base import Dataset
from ..viz.data import frame_figure

__all__ = ["frame_browser"]


def frame_browser(dataset: Dataset, *, start: int = 0, stop: int | None = None, world: bool = True,
                  trajectory: Trajectory | None = None, max_points: int = 20000):
    """An ipywidgets box: a frame slider and the selected frame in an interactive 3D view.

    Each slider move reads just that frame (``dataset[i]``, random access) and redraws
    :func:`voxslam.viz.data.frame_figure`. ``stop`` bounds the slider (default: all
    frames); ``world`` shows the points in the world frame when the frame has a pose.
    Returns the widget (display it as the cell's last expression).
    """
    import ipywidgets as widgets

    n = len(dataset) if stop is None else min(int(stop), len(dataset))
    if n == 0:
        return widgets.HTML(f"<b>{dataset.name}</b>: no frames to show")
    slider = widgets.IntSlider(value=min(max(int(start), 0), n - 1), min=0, max=n - 1, step=1,
                               description="frame", continuous_update=False,
                               layout=widgets.Layout(width="60%"))
    in_world = widgets.Checkbox(value=world, description="world frame")
    out = widgets.Output()

    def redraw(*_):
        frame = dataset[slider.value]
        fig = frame_figure(frame, world=in_world.value, trajectory=trajectory, max_points=max_points)
        # Replace the Output's content through its state instead of capturing a display():
        # headless executors (nbclient) echo captured outputs back to the kernel, which
        # stalls the cell until the execution timeout for figures of more than ~10^4 points.
        out.outputs = ({"output_type": "display_data", "data": _figure_bundle(fig), "metadata": {}},)

    slider.observe(redraw, names="value")
    in_world.observe(redraw, names="value")
    redraw()
    return widgets.VBox([widgets.HBox([slider, in_world]), out])


def _figure_bundle(fig) -> dict:
    """The MIME bundle of a plotly figure for the active renderer (plotly JSON as fallback).

    Built explicitly because IPython's formatter lets plotly display the figure itself
    (``_ipython_display_``) and returns an empty bundle.
    """
    bundle = dict(fig._repr_mimebundle_() or {})
    if not bundle:  # a renderer without a bundle (e.g. "browser"): use plotly's JSON MIME type
        import plotly.io as pio

        bundle = dict(pio.renderers["plotly_mimetype"].to_mimebundle(fig.to_dict()))
    bundle.setdefault("text/plain", f"<plotly figure: {fig.layout.title.text or 'frame'}>")
    return bundle
