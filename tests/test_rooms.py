"""The rooms of twipr_bringup: its subfolders and top-level modules import one another
only along a declared order (a DAG), and offline/ imports no ROS package.

A room is a subfolder (`offline/`, `review/`, ...) or a top-level module (`graph.py`,
`metrics.py`, ...). `MAY_IMPORT` declares, for every room, the rooms it may import; a
room's own modules import one another freely. Every import counts, at any nesting
level, under `if TYPE_CHECKING:` too (as in test_layers.py, which orders the packages).
Docs: docs/architecture.md ("The rooms of twipr_bringup").
"""

from __future__ import annotations

from graphlib import CycleError, TopologicalSorter
from pathlib import Path

import pytest
import test_layers as layers  # the package layers' import scan

REPO = Path(__file__).resolve().parent.parent
BRINGUP = REPO / "twipr_bringup"

# room -> the rooms it may import (nothing else of twipr_bringup)
MAY_IMPORT: dict[str, frozenset[str]] = {k: frozenset(v) for k, v in {
    # leaves: everything may import them
    "graph": (), "metrics": (), "progress": (), "processes": (), "controller": (),
    "bag": ("graph",),
    "viz": ("bag", "graph"),
    "params_check": ("graph", "viz"),
    "rosbag": ("bag", "graph", "viz"),
    "review": ("bag", "metrics", "progress", "viz"),
    "launch": ("bag", "controller", "graph", "params_check", "processes", "rosbag", "viz"),
    # ROS-free: no ROS package, nothing that drives the graph
    "offline": ("controller", "graph", "metrics", "params_check", "processes", "progress",
                "review"),
    "gym": ("controller", "offline"),
    "tools": ("controller", "graph", "metrics", "viz"),
    # drives the live graph: GraphSession, the demo, twipr-scenario
    "session": ("graph", "metrics", "offline", "processes", "progress", "tools", "viz"),
    "bench": ("bag", "graph", "launch", "metrics", "offline", "processes", "progress",
              "session", "viz"),
}.items()}
ROS_FREE_ROOMS = ("offline", "metrics", "progress", "processes", "graph")


def _ros_packages() -> tuple[str, ...]:
    return tuple(layers.ROS_PACKAGES)


def imported_modules(path: Path, base: Path = REPO) -> list[str]:
    """Absolute module names of every import in `path` (test_layers' scan, relative
    imports resolved from `base`)."""
    return layers.imported_modules(path, base)


def room_of(path: Path, root: Path = BRINGUP) -> str:
    rel = path.relative_to(root)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def room_files(root: Path = BRINGUP) -> list[Path]:
    return [p for p in sorted(root.rglob("*.py")) if p.name != "__init__.py" or
            p.parent != root]


def room_violations(files: list[Path], may_import: dict[str, frozenset[str]],
                    root: Path = BRINGUP, package: str = "twipr_bringup") -> list[str]:
    """`FILE imports MODULE` for each import of another room that `may_import` does not
    allow, and `FILE: undeclared room R` for a room it does not name."""
    bad = []
    for path in files:
        src = room_of(path, root)
        if src not in may_import:
            bad.append(f"{path.relative_to(root)}: undeclared room {src}")
            continue
        for mod in imported_modules(path, root.parent):
            parts = mod.split(".")
            if parts[0] != package or len(parts) < 2:
                continue
            dst = parts[1]
            if dst != src and dst not in may_import[src]:
                bad.append(f"{path.relative_to(root)} imports {mod}")
    return bad


def test_the_declared_order_is_a_dag_over_rooms_that_exist():
    try:
        order = list(TopologicalSorter(MAY_IMPORT).static_order())
    except CycleError as exc:  # pragma: no cover - the declaration itself is wrong
        pytest.fail(f"the declared room order has a cycle: {exc.args[1]}")
    assert set(order) == set(MAY_IMPORT)  # every target is itself declared
    missing = [r for r in MAY_IMPORT
               if not (BRINGUP / r).is_dir() and not (BRINGUP / f"{r}.py").is_file()]
    assert missing == [], f"declared rooms that do not exist: {missing}"


def test_a_cycle_in_the_order_is_found():
    with pytest.raises(CycleError):
        list(TopologicalSorter({"a": {"b"}, "b": {"a"}}).static_order())


def test_the_scan_sees_an_import_against_the_order(tmp_path):
    pkg = tmp_path / "twipr_bringup"
    (pkg / "offline").mkdir(parents=True)
    (pkg / "tools").mkdir()
    probe = pkg / "offline" / "probe.py"
    probe.write_text("import math\nfrom typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                     "    from twipr_bringup.review.data import RunData\n"
                     "def f():\n    from twipr_bringup.tools.goal import GoalClient\n")
    (pkg / "tools" / "rel.py").write_text("from ..offline import probe\n")
    rules = {"offline": frozenset({"review"}), "tools": frozenset()}
    assert room_violations([probe], rules, pkg) == [
        "offline/probe.py imports twipr_bringup.tools.goal"]
    assert room_violations([probe], {"offline": frozenset()}, pkg) == [
        "offline/probe.py imports twipr_bringup.review.data",
        "offline/probe.py imports twipr_bringup.tools.goal"]
    assert room_violations([pkg / "tools" / "rel.py"], rules, pkg) == [
        "tools/rel.py imports twipr_bringup.offline"]
    assert room_violations([probe], {}, pkg) == ["offline/probe.py: undeclared room offline"]


def test_the_rooms_import_along_the_declared_order():
    files = room_files()
    assert len(files) > 50
    assert {room_of(p) for p in files} == set(MAY_IMPORT), "a room is not declared"
    assert room_violations(files, MAY_IMPORT) == []


def ros_imports(path: Path, ros: tuple[str, ...]) -> list[str]:
    base = REPO if path.is_relative_to(REPO) else path.parent
    return [m for m in imported_modules(path, base) if m.split(".")[0] in ros]


def test_the_ros_scan_can_fail(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    import rclpy.node\n    from std_msgs.msg import String\n")
    assert ros_imports(probe, _ros_packages()) == ["rclpy.node", "std_msgs.msg"]


def test_offline_imports_no_ros_package():
    ros = _ros_packages()
    assert "rclpy" in ros
    files = [p for r in ROS_FREE_ROOMS
             for p in ([BRINGUP / f"{r}.py"] if (BRINGUP / f"{r}.py").is_file()
                       else sorted((BRINGUP / r).rglob("*.py")))]
    assert any(p.parent.name == "offline" for p in files)
    offenders = {str(p.relative_to(REPO)): hits for p in files if (hits := ros_imports(p, ros))}
    assert offenders == {}
