"""The run context stored in every bag: what run it holds, so the next reader knows.

Design notes: docs/internals.md (twipr_bringup.bag.run_info).
"""

from __future__ import annotations

import json
import math
import shlex
import subprocess
import sys
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from functools import cache
from pathlib import Path
from typing import Any

from twipr_bringup.bag.reader import RUN_RECORD
from twipr_bringup.graph import configuration_name
from twipr_msgs_py.geometry import wrap_angle
from twipr_msgs_py.params.file import read_params_file

CUSTOM_PREFIX = RUN_RECORD + "."
REPO = Path(__file__).resolve().parents[2]


@cache
def project_version() -> str:
    """"<package version>" plus " (git <describe>)" when run from a git checkout."""
    try:
        from importlib.metadata import version

        v = version("twipr")
    except Exception:
        v = "unknown"
    try:
        out = subprocess.run(["git", "-C", str(REPO), "describe", "--always", "--dirty",
                              "--tags"], capture_output=True, text=True, timeout=5)
        if out.returncode == 0 and out.stdout.strip():
            v += f" (git {out.stdout.strip()})"
    except (OSError, subprocess.SubprocessError):
        pass
    return v


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command as a user typed it: program name (not its path) and arguments."""
    argv = list(sys.argv if argv is None else argv)
    if not argv:
        return ""
    prog = Path(argv[0])
    if prog.suffix == ".py":  # python -m package.module
        try:
            mod = prog.resolve().relative_to(REPO).with_suffix("")
            return shlex.join(["python", "-m", ".".join(mod.parts), *argv[1:]])
        except ValueError:
            pass
    return shlex.join([prog.name, *argv[1:]])


def _deep_update(dst: dict[str, Any], src: Mapping[str, Any]) -> None:
    for k, v in src.items():
        if isinstance(v, Mapping) and isinstance(dst.get(k), dict):
            _deep_update(dst[k], v)
        else:
            dst[k] = v


def _node_sections(params_file: Path) -> dict[str, dict[str, Any]]:
    """Per-node sections of a ROS params file (everything but `/**`), typed as the nodes
    read them (`read_params_file`); none if the file cannot be read."""
    try:
        data = read_params_file(params_file, raw=True)
    except (OSError, ValueError):
        return {}
    out = {}
    for key, val in data.items():
        if key == "/**" or not isinstance(val, Mapping):
            continue
        params = val.get("ros__parameters")
        if isinstance(params, Mapping):
            out[str(key).lstrip("/")] = dict(params)
    return out


def bringup_run_info(cfg: Any, overrides: Mapping[str, Mapping[str, Any]],
                     argv: Sequence[str] | None = None) -> dict[str, Any]:
    """The run context of a bringup: `cfg` is a BringupConfig (params_file, clock, composed,
    pi, seed), `overrides` its per-node parameter overrides (build_overrides)."""
    params_file = Path(cfg.params_file).resolve()
    shared = read_params_file(params_file)
    if cfg.seed is not None:
        shared["seed"] = int(cfg.seed)
    if cfg.pi is not None:
        shared.setdefault("current_pi", {})["design"] = cfg.pi
    nodes = _node_sections(params_file)
    node_params: dict[str, Any] = {}
    for name, over in overrides.items():
        p = dict(nodes.get(name, {}))
        _deep_update(p, dict(over))
        node_params[name] = p
    design = cfg.pi or (shared.get("current_pi") or {}).get("design")
    return {
        "configuration": configuration_name(params_file),
        "pi_design": design,
        "seed": shared.get("seed"),
        "clock_mode": cfg.clock,
        "layout": "composed" if cfg.composed else "processes",
        "params_file": str(params_file),
        "parameters": shared,
        "node_parameters": node_params,
        "version": project_version(),
        "command_line": command_line(argv),
        "started": datetime.now(UTC).isoformat(timespec="seconds"),
    }


def load_run_info(text: str) -> dict[str, Any]:
    """``--run-info`` value: a JSON object, or the path of a file holding one."""
    src = text.strip()
    if not src.startswith("{"):
        try:
            src = Path(text).read_text()
        except OSError as exc:
            raise ValueError(f"--run-info: not a JSON object and not a readable file: "
                             f"{exc}") from exc
    try:
        info = json.loads(src)
    except ValueError as exc:
        raise ValueError(f"--run-info: invalid JSON ({exc})") from exc
    if not isinstance(info, dict):
        raise ValueError("--run-info: expected a JSON object")
    return info


def to_record(info: Mapping[str, Any]) -> dict[str, str]:
    """Run context -> MCAP metadata record (key -> text; JSON for anything not a string)."""
    return {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in info.items()
            if v is not None}


def to_custom_data(info: Mapping[str, Any]) -> dict[str, str]:
    """Run context -> metadata.yaml custom_data entries (``twipr_run.<key>``)."""
    return {CUSTOM_PREFIX + k: v for k, v in to_record(info).items()}


def goal_entry(log_ns: int, msg: Any, source: str = "/goal_pose") -> dict[str, Any]:
    """A goal (PoseStamped, or a /plan's last pose) -> its run-context entry."""
    p, q = msg.pose.position, msg.pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return {"t_s": round(log_ns * 1e-9, 9), "x": float(p.x), "y": float(p.y),
            "yaw_deg": round(math.degrees(yaw), 9), "frame_id": str(msg.header.frame_id),
            "source": source}


def same_goal(a: Mapping[str, Any] | None, b: Mapping[str, Any]) -> bool:
    """Two goal entries name the same pose (within 1 µm and 1e-6°)."""
    return a is not None and abs(a["x"] - b["x"]) < 1e-6 and abs(a["y"] - b["y"]) < 1e-6 \
        and abs(wrap_angle(math.radians(a["yaw_deg"] - b["yaw_deg"]))) < math.radians(1e-6)


def describe(info: Mapping[str, Any]) -> list[str]:
    """Human-readable lines of a run context (bag info, review)."""
    if not info:
        return []
    head = ", ".join(f"{label} {info[k]}" for k, label in (
        ("configuration", "configuration"), ("pi_design", "PI"), ("seed", "seed"),
        ("clock_mode", "clock"), ("layout", "layout"))
        if info.get(k) is not None)
    lines = [head] if head else []
    goals = info.get("goals")
    if isinstance(goals, list) and goals:
        lines.append("goals: " + "; ".join(
            f"({g.get('x', 0):.3f} m, {g.get('y', 0):.3f} m, {g.get('yaw_deg', 0):.1f}°) "
            f"at {g.get('t_s', 0):.4f} s" for g in goals if isinstance(g, Mapping)))
    for key in ("version", "command_line", "started", "params_file"):
        if info.get(key):
            lines.append(f"{key.replace('_', ' ')}: {info[key]}")
    return lines


def run_label(info: Mapping[str, Any]) -> str:
    """Short label of a run for legends: "robust, seed 0" (empty if unknown)."""
    parts = []
    if info.get("pi_design"):
        parts.append(str(info["pi_design"]))
    if info.get("seed") is not None:
        parts.append(f"seed {info['seed']}")
    return ", ".join(parts)
