"""Pure cores: no module of the cores (nor the ROS-free runner) imports rclpy.

Checked two ways: a static scan of every import statement, and for real by importing
all core modules in a fresh interpreter and looking at sys.modules (catches transitive
imports too).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CORE_PACKAGES = ("twipr_sim", "twipr_estimation", "twipr_control")
ROS_FREE_BRINGUP = ("runner.py", "metrics.py", "simulate_cli.py")


def core_files() -> list[Path]:
    files = [
        p for pkg in CORE_PACKAGES for p in sorted((REPO / pkg).glob("*.py"))
        if not p.name.endswith("_node.py")
    ]
    files += [REPO / "twipr_bringup" / n for n in ROS_FREE_BRINGUP
              if (REPO / "twipr_bringup" / n).exists()]
    return files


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
