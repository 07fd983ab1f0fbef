"""The package's shape: layers, no import cycles, no imports hidden in functions, packaging.

Layers, bottom to top (a module imports only from its own layer or below):

    core < data, noise < localization, mapping < loops < validation < pipeline
         < viz < sweeps < widgets < cli

``viz`` sits below ``sweeps`` and ``cli`` because results folders (written by both) carry
plots; ``viz`` itself imports only ``core`` and ``validation``. The algorithm layers
(everything below ``viz``) never import matplotlib, ipywidgets or ``viz``/``widgets``.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import tomllib
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "voxslam"

LAYERS = [
    {"core"},
    {"data", "noise"},
    {"localization", "mapping"},
    {"loops", "relocalization"},
    {"validation"},
    {"pipeline"},
    {"viz"},
    {"sweeps"},
    {"widgets"},
    {"cli", "__main__"},   # python -m voxslam: the command line
]
#: Optional dependencies a function may import lazily (everything else is imported at module level).
OPTIONAL_IMPORTS = {"dask", "distributed", "pyarrow", "plotly", "IPython", "ipywidgets", "cloudpickle",
                    "multiprocessing"}
PLOTTING = {"matplotlib", "ipywidgets", "plotly", "IPython"}
#: (module, import) pairs deferred into the function that needs them, for start-up time:
#: a ``voxslam run`` on recorded data needs neither (issue 17, measured with -X importtime)
DEFERRED_IMPORTS = {
    ("voxslam.cli", "voxslam.sweeps"): "scipy.stats and pandas, 1.4 s, only for `voxslam sweep`",
    ("voxslam.data.simulator.path", "scipy.interpolate"): "0.6 s, only when a sequence is simulated",
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _resolve(module: str, is_package: bool, level: int, name: str | None) -> str:
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def _imports(path: Path, modules: dict[str, Path]):
    """(lineno, imported module, at module level?) for every import in ``path``; module
    level means not inside a function or class body (a module-level ``try``/``if`` counts)."""
    module = _module_name(path)
    tree = ast.parse(path.read_text(encoding="utf-8"))
    nested = {id(inner) for scope in ast.walk(tree)
              if isinstance(scope, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Lambda))
              for inner in ast.walk(scope) if inner is not scope}
    top = {id(node) for node in ast.walk(tree) if id(node) not in nested}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            target = node.module if node.level == 0 else _resolve(module, path.name == "__init__.py",
                                                                     node.level, node.module)
            target = target or ""
            names = [f"{target}.{a.name}" for a in node.names]
            for full in names:
                out.append((node.lineno, full if full in modules else target, id(node) in top))
        elif isinstance(node, ast.Import):
            for alias in node.names:
                out.append((node.lineno, alias.name, id(node) in top))
    return out


def _layer(module: str) -> int:
    parts = module.split(".")
    if len(parts) == 1:  # voxslam/__init__.py: the public front door, may import anything below cli
        return len(LAYERS) - 1
    for i, names in enumerate(LAYERS):
        if parts[1] in names:
            return i
    raise AssertionError(f"{module}: not in any layer; add its folder to LAYERS in {__file__}")


def test_every_module_is_in_a_layer():
    for module in _modules():
        _layer(module)


def test_no_import_goes_up_a_layer():
    modules = _modules()
    bad = []
    for module, path in modules.items():
        if module == "voxslam":
            continue
        for line, target, _ in _imports(path, modules):
            if target.startswith("voxslam.") and _layer(target) > _layer(module):
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {target}")
    assert not bad, "imports up the layers:\n" + "\n".join(bad)


def test_no_import_cycles():
    modules = _modules()
    graph = {m: {t for _, t, top in _imports(p, modules) if top and t in modules and t != m}
             for m, p in modules.items()}
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(node, stack):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycle.extend(stack[stack.index(nxt):] + [nxt])
                return True
            if nxt not in state and visit(nxt, stack):
                return True
        stack.pop()
        state[node] = 2
        return False

    for m in sorted(graph):
        if m not in state and visit(m, []):
            break
    assert not cycle, "import cycle: " + " -> ".join(cycle)


def test_imports_inside_functions_only_for_optional_dependencies():
    modules = _modules()
    bad = [f"{path.relative_to(ROOT)}:{line} imports {target} inside a function"
           for name, path in modules.items() for line, target, top in _imports(path, modules)
           if not top and target.split(".")[0] not in OPTIONAL_IMPORTS
           and not any(name == m and (target == t or target.startswith(t + ".")) for m, t in DEFERRED_IMPORTS)]
    assert not bad, "\n".join(bad)


def test_algorithms_never_import_plotting_or_widgets():
    modules = _modules()
    viz = next(i for i, names in enumerate(LAYERS) if "viz" in names)
    bad = []
    for module, path in modules.items():
        if module == "voxslam" or _layer(module) >= viz:
            continue
        for line, target, _ in _imports(path, modules):
            if target.split(".")[0] in PLOTTING or target.startswith(("voxslam.viz", "voxslam.widgets")):
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {target}")
    assert not bad, "\n".join(bad)


def _third_party_imports() -> set[str]:
    modules = _modules()
    names = set()
    for path in modules.values():
        for _, target, _ in _imports(path, modules):
            root = target.split(".")[0]
            if root and root != "voxslam" and root not in sys.stdlib_module_names:
                names.add(root)
    return names


#: import name -> distribution name, where they differ
DISTRIBUTIONS = {"yaml": "pyyaml", "PIL": "pillow", "IPython": "ipython"}
#: optional dependencies (extras) and what installs them
EXTRAS_ONLY = {"dask", "distributed", "cloudpickle", "plotly", "IPython"}


def test_pyproject_declares_every_runtime_dependency():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    declared = {d.split(";")[0].split("[")[0].split("=")[0].split(">")[0].split("<")[0].strip().lower()
                for d in meta["dependencies"]}
    extras = {d.split("[")[0].split("=")[0].split(">")[0].strip().lower()
              for deps in meta.get("optional-dependencies", {}).values() for d in deps}
    missing = []
    for name in sorted(_third_party_imports()):
        dist = DISTRIBUTIONS.get(name, name).lower()
        if dist in declared or (name in EXTRAS_ONLY and dist in extras):
            continue
        missing.append(f"{name} (distribution {dist})")
    assert not missing, "imported but not declared in pyproject.toml: " + ", ".join(missing)


@pytest.mark.slow
def test_pip_install_into_fresh_venv_gives_a_working_package(tmp_path):
    """``pip install .`` into an empty venv, then ``import voxslam`` and ``voxslam --help``."""
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    install = subprocess.run([str(py), "-m", "pip", "install", "-q", str(ROOT)], capture_output=True, text=True,
                             timeout=1800, env=env, cwd=tmp_path)
    assert install.returncode == 0, install.stderr[-3000:]
    check = subprocess.run([str(py), "-c", "import voxslam, voxslam.cli, voxslam.sweeps, voxslam.viz.validation; "
                            "print(voxslam.__version__)"], capture_output=True, text=True, timeout=300, env=env,
                           cwd=tmp_path)
    assert check.returncode == 0, check.stderr[-3000:]
    cli = env_dir / "bin" / "voxslam"
    help_out = subprocess.run([str(cli), "--help"], capture_output=True, text=True, timeout=300, env=env,
                              cwd=tmp_path)
    assert help_out.returncode == 0 and "run" in help_out.stdout, help_out.stderr[-3000:]


def test_widgets_never_capture_output_through_the_frontend():
    """``with out:`` and ``ipywidgets.interact`` make headless clients (nbconvert, papermill)
    send every captured output back on the shell channel, which loses execute replies
    (jupyter/nbclient#312): notebooks stall until the cell timeout. Use
    :mod:`voxslam.widgets.output` instead (see its docstring)."""
    import json
    import re

    pattern = re.compile(r"^\s*with\s+\w+\s*:|\b(?:ipywidgets|widgets)\.interact\w*\s*\(|"
                         r"from ipywidgets import .*\binteract", re.M)
    sources = {str(p.relative_to(ROOT)): p.read_text(encoding="utf-8") for p in (PACKAGE / "widgets").glob("*.py")
               if p.name != "output.py"}
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        cells = json.loads(nb.read_text(encoding="utf-8"))["cells"]
        sources[str(nb.relative_to(ROOT))] = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
    bad = []
    for name, text in sources.items():
        text = "\n".join(line.split("#", 1)[0] for line in text.splitlines())  # code, not comments
        for m in pattern.finditer(text):
            line = text[m.start():text.find("\n", m.start())].strip()
            if line.startswith("with") and not re.match(r"with\s+(out|output|\w*_out|\w*output\w*)\s*:", line):
                continue  # other context managers are fine
            bad.append(f"{name}: {line}")
    assert not bad, "frontend-captured widget output:\n" + "\n".join(bad)


def test_the_command_line_starts_without_the_deferred_imports():
    """``voxslam run`` on recorded data pays no import it does not use (issue 17)."""
    code = ("import sys, voxslam.cli; print(' '.join(m for m in ('pandas', 'scipy.stats', 'scipy.interpolate', "
            "'voxslam.sweeps') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "", f"imported at start-up: {out.stdout.strip()}"
