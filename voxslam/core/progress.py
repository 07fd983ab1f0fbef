"""Progress bars that read true after the fact, in a terminal and in a saved notebook.

``tqdm.auto`` draws a text bar in a terminal and a widget in a notebook. A saved notebook
shown without the widget's state (a static page, nbviewer, GitHub, the project's book) shows
the plain text the widget was *displayed* with, ``0%``. In a notebook kernel :class:`ProgressBar`
therefore displays the widget itself and, when it closes (the loop ended or failed), replaces
it by the bar's last line as text, with the run's average rate (tqdm's smoothed rate of the
last updates is not what the run took). Elsewhere it is tqdm's bar unchanged.

IPython is looked up among the loaded modules, never imported: a notebook kernel has loaded
it (``tqdm.auto`` imported ``tqdm.notebook``, which imports it), and the layers below
``voxslam.viz`` import no notebook package.
"""

from __future__ import annotations

import sys
from typing import Iterable, Iterator

from tqdm.auto import tqdm

__all__ = ["ProgressBar", "track"]


def _notebook_display():
    """IPython's ``display`` when ``tqdm.auto`` draws widgets (a notebook kernel), else ``None``."""
    notebook = sys.modules.get("tqdm.notebook")
    if notebook is None or not issubclass(tqdm, notebook.tqdm_notebook):
        return None
    module = sys.modules.get("IPython.display")
    return None if module is None else module.display


class ProgressBar:
    """A tqdm bar of ``total`` steps (``None``: unknown) named ``desc``, counted in ``unit``;
    ``leave``: a terminal bar stays on screen when closed (a notebook's always leaves its last
    line). Use :meth:`update`,
    :meth:`set_postfix_str` and :meth:`close` (or ``with``) as tqdm's."""

    def __init__(self, total: int | None, desc: str, unit: str, leave: bool = True) -> None:
        display = _notebook_display()
        self._handle = None
        if display is None:
            self._bar = tqdm(total=total, desc=desc, unit=unit, leave=leave)
        else:
            self._bar = tqdm(total=total, desc=desc, unit=unit, leave=False, display=False)
            self._handle = display(self._bar.container, display_id=True)   # shown here, to be replaced

    def update(self, n: int = 1) -> None:
        self._bar.update(n)

    def set_postfix_str(self, text: str) -> None:
        self._bar.set_postfix_str(text)

    def close(self) -> None:
        """Close the bar (a notebook's widget becomes its last line as text); idempotent."""
        if self._handle is None:
            self._bar.close()
            return
        line = self._bar.format_meter(**{**self._bar.format_dict, "rate": None})   # None: the average rate
        self._bar.close()
        self._handle.update({"text/plain": line}, raw=True)
        self._handle = None

    def __enter__(self) -> "ProgressBar":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def track(iterable: Iterable, total: int | None, desc: str, unit: str = "frame", leave: bool = False) -> Iterator:
    """``iterable``'s items, counted on a :class:`ProgressBar`, closed when the loop ends or
    fails (a loop abandoned half-way closes it when the generator is collected: until then a
    notebook shows the live widget)."""
    with ProgressBar(total, desc, unit, leave=leave) as bar:
        for item in iterable:
            yield item
            bar.update(1)
