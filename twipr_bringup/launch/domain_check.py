"""One graph per domain: bringup names its run and looks at the domain before it starts.

The host with the plant names the run (`new_run`: a run id, the host, the start time;
part of the run config every node gets, so /twipr/ready, /twipr/run_config and the
commands carry it). Before bringup starts a process it looks at the ROS_DOMAIN_ID
(`twipr_msgs_py.node.domain.probe_domain`) and refuses, with one line naming what it
found, when

- it would start the plant and a plant (or a run config, or nodes announced ready for a
  run) is already there: another graph runs on the domain;
- a node it would start already runs there (two of one node);
- it would start a remote half (`--nodes` without the plant) and more than one plant
  is there (which graph would it join?).

Nodes of the graph that wait for a plant elsewhere (a remote half started first) are
not a conflict for the host that brings the plant: they join its run. On a loaded host
discovery can take longer than this look, so every node checks again by itself
(`GraphNode`): of two runs it hears, the later started refuses, whenever it hears the
earlier one, and the earlier ignores the later's messages and reports it.
"""

from __future__ import annotations

import os
import socket
import time
import uuid
from collections.abc import Sequence

from twipr_bringup.graph import NODES, PLANT, RECORDER
from twipr_msgs_py.errors import TwiprError
from twipr_msgs_py.node.domain import DEFAULT_WINDOW, DomainGraph, probe_domain
from twipr_msgs_py.topics import RUN_ID_KEY

__all__ = ["DomainTakenError", "check_domain", "conflict", "new_run"]


class DomainTakenError(TwiprError, ValueError):
    """Another graph (or a node this bringup would start) already runs on the domain."""


def new_run() -> dict[str, str]:
    """The identity of a new run: run id (12 hex digits), host, start time."""
    return {RUN_ID_KEY: uuid.uuid4().hex[:12], "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S"), "started_ns": time.time_ns()}


def conflict(graph: DomainGraph, local: Sequence[str]) -> str | None:
    """Why a bringup that starts the nodes `local` must not start on a domain holding
    `graph` (None: no reason)."""
    domain = os.environ.get("ROS_DOMAIN_ID", "0")
    twice = sorted(set(local) & graph.nodes)
    if PLANT in local and (graph.plant or any(r for r in graph.ready)):
        return f"another graph runs on ROS_DOMAIN_ID={domain}: {graph.describe()}"
    if twice:
        return (f"{', '.join(twice)} already run(s) on ROS_DOMAIN_ID={domain} "
                f"({graph.describe()})")
    if len(graph.runs) > 1:
        return (f"{len(graph.runs)} graphs run on ROS_DOMAIN_ID={domain}, which one to "
                f"join? {graph.describe()}")
    return None


def check_domain(local: Sequence[str], window: float = DEFAULT_WINDOW) -> None:
    """Look at the domain for `window` [s]; raises DomainTakenError (one line: what runs
    there, and what to do) if this bringup must not start."""
    watch = (*(n.name for n in NODES), RECORDER.name)
    # a conflict seen by node names only waits out the window for the run config, so the
    # line can name the run
    graph = probe_domain(window=window, watch=watch,
                         found=lambda g: g.named and conflict(g, local) is not None)
    why = conflict(graph, local)
    if why:
        raise DomainTakenError(f"{why}; stop it first or choose another ROS_DOMAIN_ID")
