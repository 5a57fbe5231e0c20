"""The robot a recorded run simulated, from the bag's run context (no ROS imports)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from twipr_sim.params import TwiprParams, params_from_mapping

__all__ = ["params_of_run"]


def params_of_run(run_info: Mapping[str, Any] | None) -> TwiprParams:
    """The simulated robot of a run from its run context (twipr_bringup.bag.run_info:
    the params file's values with the plant's overrides); the defaults when unknown."""
    from twipr_msgs_py.params.file import unflatten

    info = dict(run_info or {})
    shared = dict(info.get("parameters") or {})
    plant = (info.get("node_parameters") or {}).get("twipr_plant") or {}
    dotted = {k: v for k, v in plant.items() if k.split(".")[0] in ("robot", "sensors")}
    for key, section in unflatten(dotted).items():
        if isinstance(section, Mapping):
            shared[key] = {**(shared.get(key) or {}), **section}
    try:
        return params_from_mapping(shared)
    except (ValueError, TypeError):
        return TwiprParams()
