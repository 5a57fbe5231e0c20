"""A params file checked before any node starts: one line naming the file, key and reason.

`twipr-bringup --params FILE` hands FILE to every node (`--ros-args --params-file`), and
a bad value would otherwise surface as a traceback from whichever node declares it
first. `check_params_file` loads every section with the schema the nodes and the
ROS-free runner use (`twipr_msgs_py.params.schema`): robot, sensors, sim and seed
(`twipr_sim.params.params_from_mapping`), lqr, reference, current_pi, estimation, and
the nodes' own top-level parameters (clock_mode, plan_max_poses, ...), for the `/**`
section and for each graph node's view of the file (`/**`, then a section named after
the node, as rcl merges them). A top-level key that no section and no node declares is
an error too: a misspelt section name never passes silently. A node's own section must
not set what bringup decides (clock mode, PI design, seed, its ``-p`` overrides): rcl
would let the section win over bringup's command line.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from twipr_bringup.graph import NODES
from twipr_msgs_py.errors import ParameterError, TwiprError
from twipr_msgs_py.params.file import flatten, read_params_file
from twipr_msgs_py.params.overrides import apply_sets

__all__ = ["BRINGUP_DECIDES", "ParamsCheckError", "check_decided", "check_params_file"]


class ParamsCheckError(TwiprError, ValueError):
    """A params file with a bad value, a wrong type or an unknown key (one line)."""


# What every node must agree on (bringup's run config: --clock, --pi, --seed): never in a
# node's own section of the params file.
BRINGUP_DECIDES = ("clock_mode", "current_pi.design", "seed")

# Parameters every graph node has beyond its sections: rclpy's own and bringup's.
_NODE_BUILTINS = ("use_sim_time", "run_config")


def _loaders() -> dict[str, Callable[[Any], Any]]:
    """Section name -> loader of its mapping (raises ParameterError naming the key)."""
    from twipr_control.current_pi import CurrentPiConfig
    from twipr_control.lqr import LqrParams
    from twipr_control.outer_loop import BalanceParams
    from twipr_control.reference import ReferenceParams
    from twipr_control.velocity import CmdVelParams
    from twipr_estimation.odometry import EstimationParams
    from twipr_sim.model import ModelParams
    from twipr_sim.safety import SafetyParams

    return {"model": ModelParams.from_mapping, "safety": SafetyParams.from_mapping,
            "lqr": LqrParams.from_mapping, "reference": ReferenceParams.from_mapping,
            "balance": BalanceParams.from_mapping, "cmd_vel": CmdVelParams.from_mapping,
            "current_pi": CurrentPiConfig.from_mapping,
            "estimation": EstimationParams.from_mapping}


def _node_sections() -> list[Any]:
    """The nodes' own Section classes (top-level names such as clock_mode)."""
    from twipr_bringup.viz.bridge import VizNodeParams
    from twipr_control.current_loop import CurrentPiNodeParams
    from twipr_control.outer_loop import LqrNodeParams
    from twipr_sim.stepper import PlantNodeParams

    return [PlantNodeParams, CurrentPiNodeParams, LqrNodeParams, VizNodeParams]


def check_mapping(data: Mapping[str, Any]) -> None:
    """Validate one merged view of a params file (`read_params_file` output).

    Raises
    ------
    ParameterError : the first bad value, naming its key.
    ParamsCheckError : a top-level key nothing declares.
    """
    from twipr_sim.params import SECTIONS, params_from_mapping

    params_from_mapping(data)  # robot, sensors, sim, seed
    loaders = _loaders()
    loaded = {key: load(data.get(key)) for key, load in loaders.items()}
    # across sections: the plans must fit in what the model's motors can give
    from twipr_control.reference import MotorEnvelope

    MotorEnvelope.from_model(loaded["model"]).check(loaded["reference"])
    node_sections = _node_sections()
    for section in node_sections:  # each node's own top-level parameters
        names = {s.name for s in section.specs()}
        section.from_mapping({k: v for k, v in data.items() if k in names})
    known = {"robot", "sensors", "sim", *loaders, *_NODE_BUILTINS}
    known |= {s.name.split(".")[0] for sec in (*SECTIONS, *node_sections)
              for s in sec.specs()}
    unknown = sorted(str(k) for k in data if k not in known)
    if unknown:
        sections = sorted(k for k in known if k in {"robot", "sensors", "sim", *loaders})
        raise ParamsCheckError(f"unknown parameter(s) {', '.join(unknown)} (sections: "
                               f"{', '.join(sections)}; the nodes' own parameters are "
                               "listed in docs/parameters.md)")


def check_decided(path: str | Path, decided: Mapping[str, Sequence[str]] | None = None
                  ) -> None:
    """Raise `ParamsCheckError` if a node's own section of the file sets a parameter that
    bringup decides: the run config (`BRINGUP_DECIDES`: every node must agree on it) or
    one that bringup passes to that node (`decided`: node -> dotted names, its ``-p``
    overrides). rcl applies a node's own section after the ``/**`` one, and bringup's
    ``-p`` values land in ``/**``: the section would win silently."""
    raw = read_params_file(path, raw=True)
    if not any(isinstance(v, Mapping) and "ros__parameters" in v for v in raw.values()):
        return  # a plain mapping: no node sections
    for key, section in raw.items():
        node = str(key).lstrip("/")
        if node == "**" or not isinstance(section, Mapping):
            continue
        names = set(flatten(section.get("ros__parameters") or {}))
        taken = sorted(names & {*BRINGUP_DECIDES, *(decided or {}).get(node, ())})
        if taken:
            raise ParamsCheckError(
                f"{path}: section {key} sets {', '.join(taken)}, which twipr-bringup "
                "decides for every node (--clock, --pi, --seed, --set); put it under /** "
                "or on the command line")


def check_params_file(path: str | Path, sets: Sequence[str] = (),
                      decided: Mapping[str, Sequence[str]] | None = None) -> None:
    """Raise `ParamsCheckError` with one line `FILE: [node section: ]key ... reason` if
    any value of the params file at `path`, with the ``KEY=VALUE`` overrides `sets`
    applied (``--set``), is bad, of the wrong type or unknown, or if a node section sets
    what bringup decides (`check_decided`).

    Also raises `ParamsFileError` (a ValueError) for a missing or unreadable file.
    """
    check_decided(path, decided)
    views: list[tuple[str, dict[str, Any]]] = [("", read_params_file(path))]
    views += [(f"section {n.name}: ", read_params_file(path, n.name)) for n in NODES]
    if sets:
        try:
            views = [(where, apply_sets(data, sets)) for where, data in views]
        except ParameterError as exc:
            raise ParamsCheckError(str(exc)) from exc
        path = f"{path} with --set"
    seen: list[dict[str, Any]] = []
    for where, data in views:
        if data in seen:  # a node without a section of its own: the /** view again
            continue
        seen.append(data)
        try:
            check_mapping(data)
        except (ValueError, TypeError) as exc:
            raise ParamsCheckError(f"{path}: {where}{exc}") from exc
