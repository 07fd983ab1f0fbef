"""Build the course book: execute the notebooks and render them as static HTML pages.

Called by ``scripts/book.sh`` (which sets up ``.venv`` first). Every chapter
(``notebooks/NN_*.ipynb``) is executed with its shipped parameters by nbconvert's stock
``ExecutePreprocessor`` (nbclient, what ``jupyter nbconvert --execute`` runs) in the
``notebooks/`` folder, and exported with nbconvert's ``HTMLExporter`` (figures embedded) to
``book/_build/html/NN_*.html``; the glossary notebook (markdown only) is rendered too, links
between notebooks are pointed at the HTML pages, and ``index.html`` lists the chapters with
their learning objectives and the time each took. The executed notebooks are kept in
``book/_build/executed/``.

Usage: ``python scripts/book.py [--quick] [--only NN ...] [--timeout S]``; ``--quick`` runs
the short CI parameters of ``tests/test_notebooks.py`` instead (a smoke build).

``python scripts/book.py --from-executed DIR [--since EPOCH]`` executes nothing: it renders the
already executed notebooks in DIR (``notebooks/_executed/``, written by
``tests/test_notebooks.py``) into ``book/_build/ci/`` (seconds, not minutes). ``scripts/test.sh``
runs it after the tests, so CI proves the book builds; ``--since`` skips copies older than
that time (left from an earlier test run), and a copy that holds an error output fails.
"""

from __future__ import annotations

import argparse
import html
import importlib.util
import json
import os
import re
import shutil
import sys
import time
from pathlib import Path

import nbformat
from nbconvert import HTMLExporter
from nbconvert.preprocessors import CellExecutionError, ExecutePreprocessor

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = ROOT / "notebooks"
BUILD = ROOT / "book" / "_build"
HTML_DIR = BUILD / "html"
EXECUTED_DIR = BUILD / "executed"
PAGES = BUILD / "pages.json"  # title, objectives, time and error of every page built so far
CI_DIR = BUILD / "ci"          # --from-executed: the pages of the notebooks the tests executed


def ci_harness():
    """``tests/test_notebooks.py`` as a module: its CI parameters and parameter injection."""
    spec = importlib.util.spec_from_file_location("voxslam_notebook_tests", ROOT / "tests" / "test_notebooks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def link_html(page: str) -> str:
    """Point links to sibling notebooks (``href="04_mapping.ipynb#..."``) at their HTML pages."""
    return re.sub(r'href="((?:\d\d_[\w-]+|glossary)\.)ipynb(#[^"]*)?"',
                  lambda m: f'href="{m.group(1)}html{m.group(2) or ""}"', page)


def title_and_objectives(nb) -> tuple[str, str]:
    """The chapter title (first heading) and its learning-objectives markdown (or "")."""
    title, objectives = "", ""
    for cell in nb.cells:
        if cell.cell_type != "markdown":
            continue
        if not title:
            match = re.search(r"^#\s+(.+)$", cell.source, re.M)
            title = match.group(1).strip() if match else ""
        if cell.get("id") == "learning-objectives":
            objectives = cell.source
    return title, objectives


def objectives_html(markdown: str) -> str:
    """The bullet list of a learning-objectives cell as HTML (each bullet escaped, `code` as
    <code>, $math$ left for MathJax)."""
    items = [line[2:].strip() for line in markdown.splitlines() if line.startswith("- ")]
    if not items:
        return ""
    code = re.compile(r"`([^`]+)`")
    bullets = ("<li>" + code.sub(r"<code>\1</code>", html.escape(item)) + "</li>" for item in items)
    return "<ul>" + "".join(bullets) + "</ul>"


def error_outputs(nb) -> str:
    """The first error output of an executed notebook ("ename: evalue"), or ""."""
    for cell in nb.cells:
        for out in cell.get("outputs", []) if cell.cell_type == "code" else []:
            if out.get("output_type") == "error":
                return f"{out.get('ename', 'Error')}: {out.get('evalue', '')}"
    return ""


PLOTLY_MIME = "application/vnd.plotly.v1+json"


def plotly_as_html(nb) -> int:
    """Give every plotly output that has only plotly's JSON (what a kernel without a plotly
    HTML renderer, e.g. the tests', writes) an HTML rendering, which nbconvert can show
    (plotly.js from its CDN). Returns the number of outputs converted."""
    import plotly.io as pio

    converted = 0
    for cell in nb.cells:
        for out in cell.get("outputs", []) if cell.cell_type == "code" else []:
            data = out.get("data", {})
            if PLOTLY_MIME in data and "text/html" not in data:
                data["text/html"] = pio.to_html(data[PLOTLY_MIME], include_plotlyjs="cdn", full_html=False)
                converted += 1
    return converted


def export(nb, title: str, out: Path) -> None:
    """One notebook as a static HTML page (figures embedded, links to sibling pages)."""
    plotly_as_html(nb)
    body, _ = HTMLExporter().from_notebook_node(nb, resources={"metadata": {"name": title}})
    out.write_text(link_html(body), encoding="utf-8")


def render_executed(path: Path, html_dir: Path, harness) -> dict:
    """Export an already executed notebook (no kernel); its time is the kernel's busy time
    recorded in the cells' execution metadata."""
    nb = nbformat.read(path, as_version=4)
    title, objectives = title_and_objectives(nb)
    export(nb, title or path.stem, html_dir / (path.stem + ".html"))
    return {"name": path.stem, "title": title or path.stem, "objectives": objectives,
            "seconds": harness.kernel_busy_seconds(nb), "error": error_outputs(nb), "executed": True, "quick": True}


def render(path: Path, *, execute: bool, parameters: dict | None, harness, timeout: int) -> dict:
    nb = nbformat.read(path, as_version=4)
    title, objectives = title_and_objectives(nb)
    if parameters:
        harness.inject_parameters(nb, parameters)
    error = ""
    started = time.monotonic()
    if execute:
        ep = ExecutePreprocessor(timeout=timeout, kernel_name="python3")
        try:
            ep.preprocess(nb, {"metadata": {"path": str(NOTEBOOKS)}})
        except CellExecutionError as exc:  # keep what ran; the page shows the error
            text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip()  # without the traceback's colours
            error = text.splitlines()[-1] if text else type(exc).__name__
    seconds = time.monotonic() - started
    nbformat.write(nb, EXECUTED_DIR / path.name)
    export(nb, title or path.stem, HTML_DIR / (path.stem + ".html"))
    return {"name": path.stem, "title": title or path.stem, "objectives": objectives, "seconds": seconds,
            "error": error, "executed": execute, "quick": bool(parameters)}


def write_index(pages: list[dict], quick: bool, html_dir: Path = HTML_DIR, executed_by: str = "") -> Path:
    rows = []
    for page in pages:
        if page["name"] == "glossary":
            continue
        status = (f'<span class="err">failed: {html.escape(page["error"])}</span>' if page["error"]
                  else f'{page["seconds"] / 60:.1f} min' if page["seconds"] >= 60 else f'{page["seconds"]:.0f} s')
        if page.get("quick") != quick:
            status += ", CI parameters" if page.get("quick") else ", shipped parameters"
        rows.append(f'<li><a href="{page["name"]}.html">{html.escape(page["title"])}</a> '
                    f'<span class="time">({status} to execute here)</span>{objectives_html(page["objectives"])}</li>')
    params = ("the short CI parameters of <code>tests/test_notebooks.py</code> (<code>--quick</code>)" if quick
              else "the parameters each notebook ships with")
    if executed_by:
        params = executed_by
    text = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>voxslam: the course</title>
<style>body{{font-family:system-ui,sans-serif;max-width:60rem;margin:2rem auto;padding:0 1rem;line-height:1.5}}
li{{margin-bottom:.8rem}} ul ul li{{margin-bottom:.1rem}} .time{{color:#666;font-size:.9em}} .err{{color:#b00}}</style>
<script>window.MathJax = {{tex2jax: {{inlineMath: [["$", "$"]], processEscapes: true}}}};</script>
<script src="https://cdnjs.cloudflare.com/ajax/libs/mathjax/2.7.7/MathJax.js?config=TeX-AMS_CHTML"></script>
</head><body>
<h1>voxslam: localization and voxel mapping from RGB-D point clouds</h1>
<p>Seven chapters, in order. Each states what it teaches, derives the method's math, checks a
hand-written computation against the package, and ends with exercises whose solutions are in
<a href="solutions.py">solutions.py</a>. The pages were executed with {params}
({time.strftime("%Y-%m-%d %H:%M")}); run the notebooks yourself with
<code>bash scripts/setup.sh &amp;&amp; .venv/bin/jupyter lab notebooks/</code>.</p>
<ol>
{chr(10).join(rows)}
</ol>
<p><a href="glossary.html">Glossary and references</a></p>
</body></html>
"""
    index = html_dir / "index.html"
    index.write_text(text, encoding="utf-8")
    return index


def from_executed(folder: Path, since: float | None, only) -> int:
    """Render the executed notebooks in ``folder`` into :data:`CI_DIR` without executing them."""
    harness = ci_harness()
    chapters = sorted(folder.glob("[0-9][0-9]_*.ipynb"))
    if only:
        chapters = [p for p in chapters if p.name[:2] in set(only)]
    stale = [p for p in chapters if since is not None and p.stat().st_mtime < since]
    chapters = [p for p in chapters if p not in stale]
    if stale:
        print(f"[book] skipped (not executed in this run): {', '.join(p.name for p in stale)}")
    if not chapters:
        print(f"[book] no executed notebooks in {folder} to render")
        return 0
    CI_DIR.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    pages = [render_executed(p, CI_DIR, harness) for p in chapters]
    glossary = nbformat.read(NOTEBOOKS / "glossary.ipynb", as_version=4)
    export(glossary, title_and_objectives(glossary)[0] or "glossary", CI_DIR / "glossary.html")
    shutil.copy2(NOTEBOOKS / "solutions.py", CI_DIR / "solutions.py")
    index = write_index(pages, True, CI_DIR, executed_by="the short CI parameters of "
                        "<code>tests/test_notebooks.py</code>, by the test suite (pages rendered from its executed copies)")
    print(f"[book] {len(pages)} executed chapters + glossary rendered in {time.monotonic() - started:.1f} s: {index}")
    failed = [f"{p['name']} ({p['error']})" for p in pages if p["error"]]
    if failed:
        print(f"[book] executed with errors: {'; '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the short CI parameters (a smoke build)")
    parser.add_argument("--only", nargs="+", metavar="NN", help="chapters to build, e.g. 03 05 (default: all)")
    parser.add_argument("--timeout", type=int, default=3600, help="per-cell execution timeout (s)")
    parser.add_argument("--from-executed", type=Path, metavar="DIR",
                        help="render the executed notebooks in DIR (no execution) into book/_build/ci/")
    parser.add_argument("--since", type=float, metavar="EPOCH",
                        help="with --from-executed: skip copies last written before this time (s since 1970)")
    args = parser.parse_args(argv)
    if args.from_executed is not None:
        return from_executed(args.from_executed, args.since, args.only)

    harness = ci_harness() if args.quick else None
    chapters = sorted(NOTEBOOKS.glob("[0-9][0-9]_*.ipynb"))
    if args.only:
        chapters = [p for p in chapters if p.name[:2] in set(args.only)]
    HTML_DIR.mkdir(parents=True, exist_ok=True)
    EXECUTED_DIR.mkdir(parents=True, exist_ok=True)
    # plotly figures also as HTML (nbconvert drops the plotly-only mimetype); inline matplotlib
    os.environ.setdefault("PLOTLY_RENDERER", "plotly_mimetype+notebook")
    os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
    pages = []
    for path in chapters:
        params = harness.CI_PARAMETERS.get(path.name, {}) if args.quick else None
        print(f"[book] executing {path.name} ...", flush=True)
        page = render(path, execute=True, parameters=params, harness=harness, timeout=args.timeout)
        print(f"[book] {path.name}: {page['seconds']:.0f} s" + (f"  FAILED: {page['error']}" if page["error"] else ""),
              flush=True)
        pages.append(page)
    glossary = NOTEBOOKS / "glossary.ipynb"
    pages.append(render(glossary, execute=False, parameters=None, harness=harness, timeout=args.timeout))
    shutil.copy2(NOTEBOOKS / "solutions.py", HTML_DIR / "solutions.py")
    # the index lists every page built so far: a partial build (--only) updates its chapters' entries
    known = json.loads(PAGES.read_text(encoding="utf-8")) if PAGES.is_file() else {}
    known.update({p["name"]: p for p in pages})
    PAGES.write_text(json.dumps(known, indent=1), encoding="utf-8")
    print(f"[book] {write_index([known[k] for k in sorted(known)], args.quick)}")
    failed = [p["name"] for p in pages if p["error"]]
    if failed:
        print(f"[book] failed: {', '.join(failed)} (their pages show the error)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
