"""Pure cores: no module of the cores (nor twipr_bringup's ROS-free parts) imports rclpy.

Checked two ways: a static scan of every import statement, and for real by importing
all core modules in a fresh interpreter and looking at sys.modules (catches transitive
imports too). The ROS-free parts of twipr_bringup are named file by file and every
name must exist: a moved or renamed file fails the test instead of dropping out of it.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
CORE_PACKAGES = ("twipr_sim", "twipr_estimation", "twipr_control")
# twipr_bringup's ROS-free modules (paths under twipr_bringup/); every file of offline/
# must be listed too (test_every_offline_module_is_listed)
ROS_FREE_BRINGUP = (
    "graph.py", "metrics.py", "progress.py", "processes.py", "controller/contract.py",
    "offline/__init__.py", "offline/batch.py", "offline/cluster.py", "offline/compare.py",
    "offline/fused.py", "offline/preload.py",
    "offline/runner.py", "offline/scenario.py", "offline/scenario_run.py",
    "offline/simulate.py", "offline/speed.py",
    "offline/sweep.py", "offline/sweep_report.py", "offline/warm.py",
)


def listed_files(root: Path, names: tuple[str, ...]) -> list[Path]:
    """`root / name` for each name; AssertionError naming every listed file that is
    missing (a guard must not skip what it cannot find)."""
    missing = [n for n in names if not (root / n).is_file()]
    assert not missing, f"listed as ROS-free but missing under {root}: {missing}"
    return [root / n for n in names]


def core_files() -> list[Path]:
    files = [
        p for pkg in CORE_PACKAGES for p in sorted((REPO / pkg).glob("*.py"))
        if not p.name.endswith("_node.py")
    ]
    return files + listed_files(REPO / "twipr_bringup", ROS_FREE_BRINGUP)


def test_a_missing_listed_file_fails(tmp_path):
    (tmp_path / "here.py").write_text("")
    assert listed_files(tmp_path, ("here.py",)) == [tmp_path / "here.py"]
    with pytest.raises(AssertionError, match=r"gone\.py"):
        listed_files(tmp_path, ("here.py", "gone.py"))


def test_every_offline_module_is_listed():
    offline = {f"offline/{p.name}" for p in (REPO / "twipr_bringup" / "offline").glob("*.py")}
    assert offline - set(ROS_FREE_BRINGUP) == set()


def module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def rclpy_imports(path: Path) -> list[str]:
    """Import statements of `path` that name rclpy (at any nesting level)."""
    hits = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            hits += [a.name for a in node.names if a.name.split(".")[0] == "rclpy"]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.split(".")[0] == "rclpy":
                hits.append(node.module)
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant)
              and str(node.args[0].value).split(".")[0] == "rclpy"):
            hits.append(str(node.args[0].value))
    return hits


def test_the_scan_finds_an_rclpy_import(tmp_path):
    # the static check can fail: it sees plain, from- and nested imports
    probe = tmp_path / "probe.py"
    probe.write_text("import os\ndef f():\n    from rclpy.node import Node\n    import rclpy\n")
    assert rclpy_imports(probe) == ["rclpy.node", "rclpy"]


def test_static_scan_no_rclpy_in_cores():
    files = core_files()
    assert len(files) >= 6, [str(f) for f in files]  # the cores exist
    offenders = {str(f.relative_to(REPO)): rclpy_imports(f) for f in files}
    assert {k: v for k, v in offenders.items() if v} == {}


def test_importing_every_core_module_does_not_load_rclpy():
    names = [module_name(f) for f in core_files()]
    code = (
        "import importlib, json, sys\n"
        f"names = {names!r}\n"
        "for n in names:\n"
        "    importlib.import_module(n)\n"
        "ros = sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy')\n"
        "print(json.dumps({'loaded': [n for n in names if n in sys.modules], 'rclpy': ros}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, timeout=120, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert sorted(result["loaded"]) == sorted(names)
    assert result["rclpy"] == []


def test_the_subprocess_check_can_fail():
    # a node module does import rclpy, so the same probe sees it there
    code = "import sys, rclpy; print('rclpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, timeout=120, check=True)
    assert out.stdout.strip().splitlines()[-1] == "True"
