"""`probe_domain`: what of a TWIPR graph already runs on this ROS_DOMAIN_ID.

A short look at the domain from a Context of its own: the node names the graph shows,
the latched /twipr/run_config of every plant (its run), and the latched /twipr/ready
announcements (which run's nodes are up). Bringup asks it before it starts anything, and
twipr-replay before it plays into the domain (docs/safety.md, "One graph per domain").
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from twipr_msgs_py.topics import PLANT, READY, RUN_CONFIG, RUN_ID_KEY, describe_run, split_run

__all__ = ["DEFAULT_WINDOW", "DomainGraph", "probe_domain"]

# [s of wall time] how long an empty domain is watched: participants on one host discover
# each other within tens of ms (Fast DDS answers a new participant at once), and latched
# messages follow on matching; a graph found ends the look early
DEFAULT_WINDOW = 1.0


@dataclass
class DomainGraph:
    """What the probe saw."""

    nodes: set[str] = field(default_factory=set)  # node names on the domain
    runs: dict[str, dict[str, Any]] = field(default_factory=dict)  # run id -> run config
    ready: dict[str, set[str]] = field(default_factory=dict)  # run id -> nodes ready

    @property
    def plant(self) -> bool:
        """A plant runs (a node named like it, or a run config heard)."""
        return PLANT in self.nodes or bool(self.runs)

    def describe(self) -> str:
        """One phrase naming what runs: its runs (from their run config, or from the
        ready announcements that carry them), or else the graph nodes seen."""
        parts = []
        for run in sorted(set(self.runs) | {r for r in self.ready if r}):
            nodes = sorted(self.ready.get(run, set())
                           | ({PLANT} & self.nodes if run in self.runs else set()))
            parts.append(describe_run(self.runs.get(run, {RUN_ID_KEY: run}))
                         + (f" with {', '.join(nodes)}" if nodes else ""))
        return "; ".join(parts) or "nodes " + ", ".join(sorted(self.nodes))

    @property
    def named(self) -> bool:
        """A run was heard by its id (its run config or its nodes' ready)."""
        return bool(self.runs) or any(self.ready)


def probe_domain(context: Any = None, window: float = DEFAULT_WINDOW,
                 found: Callable[[DomainGraph], bool] | None = None,
                 watch: tuple[str, ...] = ()) -> DomainGraph:
    """Watch the domain for `window` [s] (ended early once `found(graph)` holds).

    `watch` names the nodes to look for in the graph (others are left out of `nodes`).
    `context` is an initialised rclpy Context (None: a private one, shut down after).
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    own = context is None
    if own:
        context = rclpy.Context()
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    graph = DomainGraph()
    node = rclpy.create_node("twipr_domain_check", context=context,
                             start_parameter_services=False)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def on_config(msg: Any) -> None:
        try:
            config = json.loads(msg.data)
        except ValueError:
            config = {}
        graph.runs[str(config.get(RUN_ID_KEY) or "")] = config

    def on_ready(msg: Any) -> None:
        name, run = split_run(msg.data)
        graph.ready.setdefault(run, set()).add(name)

    node.create_subscription(RUN_CONFIG.msg_class, RUN_CONFIG.name, on_config,
                             RUN_CONFIG.qos())
    node.create_subscription(READY.msg_class, READY.name, on_ready, READY.qos())
    try:
        end = time.monotonic() + window
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
            graph.nodes = {n for n, _ns in node.get_node_names_and_namespaces()
                           if not watch or n in watch}
            if found is not None and found(graph):
                break
    finally:
        executor.shutdown()
        node.destroy_node()
        if own:
            context.try_shutdown()
    return graph
