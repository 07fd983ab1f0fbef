"""Fill an ``ipywidgets.Output`` from the kernel side, and ``interact`` built on it.

The widgets never use ``with out:`` (nor ``ipywidgets.interact``, which does the same
internally). That context manager sets ``Output.msg_id`` and leaves the capturing to the
*frontend*. Headless, nbclient (``jupyter nbconvert --execute``, papermill) plays the
frontend: for every output it captures it sends the widget's whole accumulated outputs
back to the kernel as a ``comm_msg`` on the shell channel, while it is awaiting that
cell's ``execute_reply`` on the same socket. jupyter_client's ``Session.send`` writes on a
raw (non-asyncio) shadow of that socket, and a raw send can swallow the wake-up of a
reply that has just arrived: the client then sees the reply only when its poll times out
(the cell "stalls" for the whole execution timeout, forever without one; jupyter/nbclient#312,
jupyter/jupyter_client#1059). The bigger the outputs (3-D figures), the wider the window.

Here the kernel collects what a callback prints and displays (inline matplotlib figures
included) and assigns ``Output.outputs``, a synced trait: JupyterLab renders it exactly as
before, and all the traffic is kernel -> frontend on IOPub, with nothing sent back.
"""

from __future__ import annotations

import sys
import traceback
from collections.abc import Callable
from typing import Any

import ipywidgets as widgets
from ipywidgets.widgets.interaction import show_inline_matplotlib_plots

__all__ = ["interact", "interact_manual", "interactive", "render_into"]


class _Collected:
    """Outputs in nbformat form, in the order they were produced (streams merged)."""

    def __init__(self):
        self.outputs: list[dict] = []
        self._clear_before_next = False

    def add(self, output: dict) -> None:
        if self._clear_before_next:
            self.outputs.clear()
            self._clear_before_next = False
        last = self.outputs[-1] if self.outputs else None
        if (output["output_type"] == "stream" and last is not None and last["output_type"] == "stream"
                and last["name"] == output["name"]):
            last["text"] += output["text"]
        else:
            self.outputs.append(output)

    def clear(self, wait: bool = False) -> None:
        if wait:
            self._clear_before_next = True
        else:
            self.outputs.clear()
            self._clear_before_next = False


class _Stream:
    """``sys.stdout``/``sys.stderr`` stand-in that records stream outputs."""

    encoding = "utf-8"
    errors = "strict"

    def __init__(self, collected: _Collected, name: str):
        self._collected = collected
        self.name = name

    def write(self, text: str) -> int:
        if text:
            self._collected.add({"output_type": "stream", "name": self.name, "text": str(text)})
        return len(text)

    def writelines(self, lines) -> None:
        for line in lines:
            self.write(line)

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return False

    def writable(self) -> bool:
        return True


class _Publisher:
    """Stand-in for the shell's display publisher (``display()``, ``clear_output()``,
    ``plt.show()`` under the inline backend); anything else goes to the real one."""

    def __init__(self, collected: _Collected, real):
        self._collected = collected
        self._real = real

    def publish(self, data, metadata=None, source=None, *, transient=None, update=False, **kwargs) -> None:
        if update:  # update_display() of an earlier display id: not tracked inside a widget
            return
        self._collected.add({"output_type": "display_data", "data": dict(data), "metadata": dict(metadata or {})})

    def clear_output(self, wait: bool = False) -> None:
        self._collected.clear(wait)

    def __getattr__(self, name):
        return getattr(self._real, name)


def _error_output(shell, exc: BaseException) -> dict:
    etype, tb = type(exc), exc.__traceback__
    try:
        lines = shell.InteractiveTB.structured_traceback(etype, exc, tb)
    except Exception:  # noqa: BLE001 - fall back to a plain traceback
        lines = traceback.format_exception(etype, exc, tb)
    return {"output_type": "error", "ename": etype.__name__, "evalue": str(exc), "traceback": list(lines)}


def render_into(out: widgets.Output, fn: Callable[..., Any], *args, append: bool = False, **kwargs) -> Any:
    """Call ``fn(*args, **kwargs)`` and make what it printed and displayed the content of
    ``out`` (replacing it, or after it with ``append``); inline matplotlib figures it left
    open are shown and closed. Returns ``fn``'s result. An exception is shown in ``out`` as
    a traceback (as ``with out:`` does in a kernel) and ``None`` is returned.
    Outside IPython ``fn`` is just called.
    """
    from IPython import get_ipython

    shell = get_ipython()
    if shell is None:
        return fn(*args, **kwargs)
    show_inline_matplotlib_plots()  # figures pending from the caller belong to the caller
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    collected = _Collected()
    saved = shell.display_pub, sys.stdout, sys.stderr
    shell.display_pub = _Publisher(collected, saved[0])
    sys.stdout, sys.stderr = _Stream(collected, "stdout"), _Stream(collected, "stderr")
    result = None
    try:
        result = fn(*args, **kwargs)
        show_inline_matplotlib_plots()
    except Exception as exc:  # noqa: BLE001 - shown in the widget, like ``with out:``
        collected.add(_error_output(shell, exc))
    finally:
        shell.display_pub, sys.stdout, sys.stderr = saved
    outputs = tuple(collected.outputs)
    out.outputs = (tuple(out.outputs) + outputs) if append else outputs
    return result


class interactive(widgets.interactive):  # a drop-in for ipywidgets.interactive, hence the name
    """``ipywidgets.interactive`` that fills its output through :func:`render_into`
    (same signature and behaviour; no frontend-side capture)."""

    def update(self, *args):
        self.kwargs = {}
        if self.manual:
            self.manual_button.disabled = True
        try:
            for widget in self.kwargs_widgets:
                self.kwargs[widget._kwarg] = widget.get_interact_value()

            def call():
                self.result = self.f(**self.kwargs)
                show_inline_matplotlib_plots()
                if self.auto_display and self.result is not None:
                    from IPython.display import display

                    display(self.result)

            render_into(self.out, call, append=not self.clear_output)
        finally:
            if self.manual:
                self.manual_button.disabled = False


#: ``ipywidgets.interact`` / ``interact_manual`` on :class:`interactive`.
interact = interactive.factory()
interact_manual = interact.options(manual=True, manual_name="Run Interact")
