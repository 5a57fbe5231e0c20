"""Composed mode: every node of the graph in one process, on one executor.

Same node classes, same topics (real DDS, so a recorder or RViz in another process still
sees everything); what changes is latency: in-process delivery with the EventsExecutor is
several times faster than one process per node (REFERENCE §2), so lockstep runs faster.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException

from twipr_bringup.graph import DEFAULT_PARAMS_FILE, NODES, PLANT, replaced
from twipr_msgs_py.cli import OneLineParser
from twipr_msgs_py.jit import prepare
from twipr_msgs_py.node import EXECUTORS, make_executor, spin_nodes, wait_for_start
from twipr_msgs_py.params.file import node_args
from twipr_msgs_py.topics import CLOCK_MODES

__all__ = ["build_nodes", "node_args", "run_composed"]

# Parameters every node declares that follow the plant's value unless set per node.
_SHARED_FROM_PLANT = ("clock_mode",)


def build_nodes(params_file: str | None, overrides: Mapping[str, Mapping[str, object]] | None,
                context: Any = None, nodes: Sequence[str] | None = None,
                replace: Mapping[str, str] | None = None) -> list[Any]:
    """The graph's nodes (twipr_bringup.graph.NODES, or those named in `nodes`; the plant
    last), configured like separate processes would be; `replace` = {node: MODULE:CLASS}
    puts a controller host there (twipr-bringup --replace)."""
    pf = str(params_file or DEFAULT_PARAMS_FILE)
    ov = {k: dict(v) for k, v in (overrides or {}).items()}
    plant_ov = ov.get(PLANT, {})
    specs = [s for s in NODES if s.name != PLANT] + [s for s in NODES if s.name == PLANT]
    specs = [replaced(s, replace[s.name]) if s.name in (replace or {}) else s
             for s in specs if nodes is None or s.name in nodes]
    built: list[Any] = []
    try:
        for spec in specs:
            params: dict[str, object] = dict(spec.params)
            if spec.name != PLANT:
                for key in _SHARED_FROM_PLANT:
                    if key in plant_ov:
                        params[key] = plant_ov[key]
            params.update(ov.get(spec.name, {}))
            built.append(spec.node_class()(spec.name, context=context,
                                           cli_args=node_args(pf, spec.name, params)))
    except BaseException:
        for n in built:
            n.destroy_node()
        raise
    return built


def run_composed(params_file: str, overrides: dict[str, dict[str, object]] | None = None,
                 executor: str = "events", args: Sequence[str] | None = None,
                 nodes: Sequence[str] | None = None,
                 replace: Mapping[str, str] | None = None) -> int:
    """Run the graph (or the nodes named in `nodes`) in this process until Ctrl-C,
    SIGTERM or the plant's duration.

    overrides: node name -> {parameter: value} on top of the params file. Returns 0, or 2
    if a node refused to start (run config other than the plant's host's).
    """
    from rclpy.signals import SignalHandlerOptions

    prepare()  # numba's start (~0.9 s) while bringup looks at the domain
    wait_for_start()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    built: list[Any] = []
    try:
        built = build_nodes(params_file, overrides, nodes=nodes, replace=replace)
        spin_nodes(built, make_executor(executor))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for n in built:
            n.destroy_node()
        rclpy.try_shutdown()
    return 2 if any(getattr(n, "refused", None) for n in built) else 0


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m twipr_bringup.launch.composed [--params FILE] [--executor events|single]
    [--clock lockstep|realtime|freerun] [--duration S]`."""
    p = OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("--params", default=str(DEFAULT_PARAMS_FILE))
    p.add_argument("--executor", choices=EXECUTORS, default="events")
    p.add_argument("--clock", choices=CLOCK_MODES, default=None)
    p.add_argument("--duration", type=float, default=None, help="sim time to run [s]")
    a = p.parse_args(argv)
    plant: dict[str, object] = {}
    if a.clock:
        plant["clock_mode"] = a.clock
    if a.duration is not None:
        plant["duration"] = a.duration
    return run_composed(a.params, {PLANT: plant}, a.executor)


if __name__ == "__main__":
    raise SystemExit(main())
