"""ROS-style parameter files shared by the nodes and the ROS-free runner.

One YAML file configures everything. Shared values sit under the wildcard section
`/**: ros__parameters:` (rclpy applies it to every node), per-node values under the node
name. The cores read the nested mapping; nodes see the same values as dotted parameter
names (`robot.body_mass`), exactly as `--ros-args --params-file FILE` would give them.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from twipr_msgs_py.errors import TwiprError


class ParamsFileError(TwiprError, ValueError):
    """The parameter file is missing, unreadable or not in ROS params layout."""


def read_params_file(path: str | Path | None = None, node: str | None = None) -> dict[str, Any]:
    """Nested parameter mapping: the `/**` section, then `node`'s section on top.

    A plain mapping without `ros__parameters` is accepted too (handy for small test
    files). `path=None` is no file: every parameter keeps its declared default.
    """
    if path is None:
        return {}
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except FileNotFoundError as exc:
        raise ParamsFileError(f"parameter file not found: {p}") from exc
    except (OSError, yaml.YAMLError) as exc:
        raise ParamsFileError(f"cannot read parameter file {p}: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ParamsFileError(f"{p}: top level must be a mapping, got {type(data).__name__}")
    sections = [k for k, v in data.items() if isinstance(v, Mapping) and "ros__parameters" in v]
    if not sections:
        return dict(data)
    merged: dict[str, Any] = {}
    for key in ("/**", node, f"/{node}" if node else None):
        if key and key in data:
            section = data[key].get("ros__parameters") or {}
            if not isinstance(section, Mapping):
                raise ParamsFileError(f"{p}: {key}.ros__parameters must be a mapping")
            _deep_update(merged, section)
    return merged


def _deep_update(dst: dict[str, Any], src: Mapping[str, Any]) -> None:
    for k, v in src.items():
        if isinstance(v, Mapping) and isinstance(dst.get(k), dict):
            _deep_update(dst[k], v)
        else:
            dst[k] = dict(v) if isinstance(v, Mapping) else v


def flatten(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """{'robot': {'body_mass': 0.5}} -> {'robot.body_mass': 0.5} (ROS parameter names)."""
    out: dict[str, Any] = {}
    for k, v in mapping.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, name + "."))
        else:
            out[name] = v
    return out


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Inverse of `flatten`: dotted names back to a nested mapping."""
    out: dict[str, Any] = {}
    for name, v in flat.items():
        node = out
        *parents, leaf = name.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = v
    return out


def format_param(value: Any) -> str:
    """A value as the right-hand side of `-p name:=value` (YAML, as rcl parses it)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(format_param(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)
    if (isinstance(value, str) and not _PLAIN.fullmatch(value)) or value in _YAML_WORDS:
        return "'" + str(value).replace("'", "''") + "'"  # a YAML single-quoted string
    return str(value)


# strings rcl's YAML reads back as the same string without quotes
_PLAIN = re.compile(r"[A-Za-z_/][A-Za-z0-9_./-]*")
_YAML_WORDS = {"true", "false", "yes", "no", "on", "off", "null", "~", "True", "False",
               "TRUE", "FALSE", "Null", "NULL", "y", "n", "Y", "N"}


def node_args(params_file: str | Path, name: str, params: Mapping[str, Any]) -> list[str]:
    """`--ros-args` of one node: params file, node name remap, `-p key:=value` overrides.

    The same arguments serve a node in its own process (bringup) and a node composed in
    one process (`Node(cli_args=...)`), so both read their parameters the same way.
    """
    args = ["--ros-args", "--params-file", str(params_file), "-r", f"__node:={name}"]
    for key, value in params.items():
        args += ["-p", f"{key}:={format_param(value)}"]
    return args


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split a command line into the tool's own arguments and `--ros-args ...` (for rclpy)."""
    args = list(argv)
    if "--ros-args" in args:
        i = args.index("--ros-args")
        return args[:i], args[i:]
    return args, []
