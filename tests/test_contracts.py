"""Typed contracts between the stages: one owner of the voxel map (the pipeline), the
:class:`~voxslam.localization.base.Branch` enum covering every emitted branch, and code and
notebooks reading typed fields, never ``StepResult.message`` text."""

from __future__ import annotations

import ast
import json
import re
from pathlib import Path

from voxslam.data import open_dataset
from voxslam.data.simulator import simulate
from voxslam.localization import Branch, LocalMapOdometry, ThesisLocalizer
from voxslam.localization import thesis as thesis_module
from voxslam.localization.odometry import localizer as odometry_module
from voxslam.loops import DriftingGroundTruth, LoopClosingLocalizer
from voxslam.pipeline import Session
from voxslam.relocalization import localizer as relocalization_module

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "voxslam"


def test_branch_covers_every_branch_the_localizers_emit():
    emitted = (set(thesis_module.BRANCHES) | set(odometry_module.BRANCHES) | set(relocalization_module.BRANCHES)
               | {Branch.DRIFT})
    assert emitted == set(Branch)
    assert [str(b) for b in thesis_module.BRANCHES] == ["init", "frame_to_frame", "keyframe_check", "new_keyframe",
                                                        "skipped"]
    assert [str(b) for b in odometry_module.BRANCHES] == ["init", "tracking", "new_keyframe", "fallback", "reset",
                                                          "skipped"]
    assert [str(b) for b in relocalization_module.BRANCHES] == ["relocalized", "lost"]
    assert Branch.INIT == "init" and f"{Branch.NEW_KEYFRAME}" == "new_keyframe"
    assert json.dumps({Branch.SKIPPED: 1}) == '{"skipped": 1}'


def test_localizers_pass_branches_as_the_enum():
    """No plain string branch in a ``StepResult(...)`` / ``_result(...)`` call."""
    bad = []
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Call):
                continue
            name = getattr(node.func, "attr", getattr(node.func, "id", ""))
            if name == "_result" and len(node.args) >= 2:
                arg = node.args[1]
            elif name == "StepResult" and len(node.args) >= 4:
                arg = node.args[3]
            else:
                arg = next((k.value for k in node.keywords if k.arg == "branch" and name == "StepResult"), None)
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not bad, "plain string branches: " + ", ".join(bad)


def test_localizers_hold_no_map_they_write():
    """Only the pipeline creates and inserts into the voxel map: localization and loops
    never import ``VoxelMap`` (except the rebuild function the pipeline calls and the report
    type that carries the map before correction) nor call ``.map.insert``."""
    allowed = {"loops/correction.py", "loops/report.py"}
    users = []
    for folder in ("localization", "loops"):
        for path in (PACKAGE / folder).rglob("*.py"):
            rel = str(path.relative_to(PACKAGE))
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if (isinstance(node, ast.ImportFrom) and any(a.name == "VoxelMap" for a in node.names)
                        and rel not in allowed):
                    users.append(f"{rel}:{node.lineno} imports VoxelMap")
                if (isinstance(node, ast.Attribute) and node.attr in ("insert", "insert_points")
                        and isinstance(node.value, ast.Attribute) and node.value.attr == "map"):
                    users.append(f"{rel}:{node.lineno} writes a map")
    assert not users, "map writers besides the pipeline:\n" + "\n".join(users)
    for localizer in (ThesisLocalizer(), LocalMapOdometry(), DriftingGroundTruth(),
                      LoopClosingLocalizer(LocalMapOdometry())):
        for name in ("attach_map", "step", "finish"):
            assert callable(getattr(localizer, name)), (localizer, name)
        assert isinstance(type(localizer).corrects_poses, bool)
    assert LoopClosingLocalizer.corrects_poses and not LocalMapOdometry.corrects_poses


def test_session_keeps_every_map_update_for_the_map_package(tmp_path):
    """Every localizer's map updates are kept (the results folder's map package holds them),
    with their luma; a frame without an update adds none."""
    frames = open_dataset(simulate(tmp_path / "bag", seed=3, n_frames=12, resolution=(80, 60), progress=False))
    session = Session(LocalMapOdometry())
    steps = [session.step(frame) for frame in frames]
    kept = session.keyframes()
    assert [pos for pos, _, _ in kept] == [i for i, s in enumerate(steps) if s.map_update is not None]
    assert kept and all(pts.ndim == 2 and pts.shape[1] == 3 for _, pts, _ in kept)


#: reading prose: ``"word" in x.message``, ``x.message.startswith(...)``, ``re.search(..., x.message)``
MESSAGE_PARSING = re.compile(r"""(["'][^"'\n]*["']\s+(not\s+)?in\s+[\w\[\]\.]*message\b)"""
                             r"""|(message\s*\.\s*(startswith|endswith|find|index|split|count)\b)"""
                             r"""|(re\.\w+\([^)\n]*message\))""")


def _code_cells(path: Path) -> str:
    cells = json.loads(path.read_text(encoding="utf-8"))["cells"]
    return "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")


def test_no_code_or_notebook_parses_message_text():
    sources = {str(p.relative_to(ROOT)): p.read_text(encoding="utf-8")
               for folder in ("voxslam", "benchmarks") for p in (ROOT / folder).rglob("*.py")}
    sources.update({str(p.relative_to(ROOT)): _code_cells(p) for p in (ROOT / "notebooks").glob("*.ipynb")})
    bad = [f"{name}: {m.group(0)}" for name, text in sources.items() for m in MESSAGE_PARSING.finditer(text)]
    assert not bad, "read StepResult fields instead of message text:\n" + "\n".join(bad)
