"""The package layers: imports flow one way, and the ROS-free simulator needs no ROS.

twipr_msgs_py ← twipr_sim ← twipr_estimation, twipr_control ← twipr_bringup: a module may
import its own package and the ones below it, never a package of its own or a higher
rank, not even lazily inside a function.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
RANK = {"twipr_msgs_py": 0, "twipr_sim": 1, "twipr_estimation": 2, "twipr_control": 2,
        "twipr_bringup": 3}
ROS_PACKAGES = ("rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "sensor_msgs",
                "geometry_msgs", "nav_msgs", "rosgraph_msgs", "diagnostic_msgs", "std_srvs",
                "lifecycle_msgs", "mcap_ros2", "rpyutils", "rosidl_parser")


def imported_modules(path: Path, base: Path | None = None) -> list[str]:
    """Absolute module names of every import in `path`, at any nesting level; with `base`
    (the folder the package names start from) relative imports too, resolved against
    the file's package."""
    package = (path.relative_to(base).with_suffix("").parts[:-1] if base is not None
               else ())
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append(node.module)
        elif isinstance(node, ast.ImportFrom) and node.level and base is not None:
            parent = package[:len(package) - node.level + 1]
            out.append(".".join([*parent, *([node.module] if node.module else [])]))
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)):
            out.append(node.args[0].value)
    return out


def layer_violations(files: list[tuple[str, Path]]) -> list[str]:
    bad = []
    for pkg, path in files:
        for mod in imported_modules(path):
            top = mod.split(".")[0]
            if top in RANK and top != pkg and RANK[top] >= RANK[pkg]:
                bad.append(f"{path.relative_to(REPO) if path.is_relative_to(REPO) else path}"
                           f" imports {mod}")
    return bad


def test_the_scan_sees_a_lazy_import_running_back_up(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("import math\ndef f():\n    from twipr_bringup.graph import NODES\n")
    assert layer_violations([("twipr_sim", probe)]) == [f"{probe} imports twipr_bringup.graph"]
    assert layer_violations([("twipr_bringup", probe)]) == []


def test_imports_flow_one_way():
    files = [(pkg, p) for pkg in RANK for p in sorted((REPO / pkg).rglob("*.py"))]
    assert len(files) > 30
    assert layer_violations(files) == []


BLOCK_ROS = """
import importlib.abc, json, sys
BLOCKED = set({blocked!r})
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{{name}} is blocked: the simulator must not need ROS")
sys.meta_path.insert(0, Block())
from twipr_bringup.offline.simulate import main
rc = main(["--json", "--duration", "0.5"])
print(json.dumps({{"rc": rc, "ros": sorted(m for m in sys.modules
                                       if m.split(".")[0] in BLOCKED)}}))
"""


def test_the_ros_free_simulator_runs_with_no_ros_package_importable():
    code = BLOCK_ROS.format(blocked=ROS_PACKAGES)
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result == {"rc": 0, "ros": []}


def test_the_block_can_fail():
    code = BLOCK_ROS.format(blocked=ROS_PACKAGES).replace(
        "from twipr_bringup.offline.simulate import main", "import std_msgs.msg")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode != 0 and "blocked" in out.stderr
