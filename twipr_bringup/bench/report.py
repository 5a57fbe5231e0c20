"""twipr-bench's targets and its report: the JSON object, the table, the machine.

Pure functions (tested without running anything). Design notes: docs/internals.md
(twipr_bringup.bench).
"""

from __future__ import annotations

import contextlib
import math
import os
import platform
import subprocess
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from twipr_bringup.metrics import FALL_PITCH_DEG  # the crash angle [deg]

__all__ = [
    "FIGURE_KEYS",
    "TARGETS",
    "Target",
    "build_report",
    "figures_line",
    "format_table",
    "machine_info",
]


FIGURE_KEYS = (
    "rtf_graph_composed", "rtf_graph_processes", "rtf_graph_composed_recording",
    "rtf_runner_single", "rtf_runner_batch", "rtf_baseline_solve_ivp",
    "realtime_achieved_factor", "realtime_max_pitch_deg", "recorder_lost",
    "review_60s_bag_s", "skeleton", "rtf_graph_processes_vs_skeleton",
    "rtf_graph_composed_foxglove",
)


@dataclass(frozen=True)
class Target:
    name: str
    text: str
    check: Callable[[Mapping[str, Any]], bool | None]


def _num(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


def _ge(key: str, bound: float) -> Callable[[Mapping[str, Any]], bool | None]:
    def check(f: Mapping[str, Any]) -> bool | None:
        v = _num(f.get(key))
        return None if v is None else v >= bound
    return check


def _processes_check(f: Mapping[str, Any]) -> bool | None:
    v, frac = _num(f.get("rtf_graph_processes")), _num(f.get("rtf_graph_processes_vs_skeleton"))
    if v is None:
        return None
    return v >= 1.0 or (frac is not None and frac >= 0.85)


def _baseline_check(f: Mapping[str, Any]) -> bool | None:
    r, b = _num(f.get("rtf_runner_single")), _num(f.get("rtf_baseline_solve_ivp"))
    return None if r is None or b is None or b <= 0 else r >= 20.0 * b


def _recorder_check(f: Mapping[str, Any]) -> bool | None:
    v = _num(f.get("recorder_lost"))
    return None if v is None else v == 0


def _foxglove_check(f: Mapping[str, Any]) -> bool | None:
    v, base = _num(f.get("rtf_graph_composed_foxglove")), _num(f.get("rtf_graph_composed"))
    return None if v is None or not base else v >= 0.9 * base


def _stays_up_check(f: Mapping[str, Any]) -> bool | None:
    v = _num(f.get("realtime_max_pitch_deg"))
    return None if v is None else v < FALL_PITCH_DEG


TARGETS: tuple[Target, ...] = (
    Target("composed_lockstep", "rtf_graph_composed >= 3", _ge("rtf_graph_composed", 3.0)),
    Target("composed_recording", "rtf_graph_composed_recording >= 2",
           _ge("rtf_graph_composed_recording", 2.0)),
    Target("processes_lockstep", "rtf_graph_processes >= 1, or >= 0.85 of the skeleton "
           "limit", _processes_check),
    Target("runner_single", "rtf_runner_single >= 200", _ge("rtf_runner_single", 200.0)),
    Target("runner_vs_baseline", "rtf_runner_single >= 20 x rtf_baseline_solve_ivp",
           _baseline_check),
    Target("runner_batch", "rtf_runner_batch >= 400", _ge("rtf_runner_batch", 400.0)),
    Target("recorder", "recorder_lost == 0", _recorder_check),
    Target("foxglove_cost", "rtf_graph_composed_foxglove >= 0.9 x rtf_graph_composed",
           _foxglove_check),
    Target("realtime", "realtime_achieved_factor >= 0.95",
           _ge("realtime_achieved_factor", 0.95)),
    Target("realtime_stays_up", f"realtime_max_pitch_deg < {FALL_PITCH_DEG:g} (not fallen)",
           _stays_up_check),
)


def _clean(v: Any) -> Any:
    """JSON-safe: NaN/inf -> None, tuples -> lists, recursively."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, Mapping):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def build_report(figures: Mapping[str, Any], *, quick: bool, machine: Mapping[str, Any],
                 date: str, details: Mapping[str, Any] | None = None,
                 notes: Sequence[str] = (), errors: Mapping[str, str] | None = None,
                 wall_s: float | None = None, measured_as: Mapping[str, str] | None = None
                 ) -> dict[str, Any]:
    """The JSON object of `twipr-bench --json` from measured figures (missing ones: null)."""
    figs = {k: figures.get(k) for k in FIGURE_KEYS}
    figs.update({k: v for k, v in figures.items() if k not in figs})
    report: dict[str, Any] = {**figs, "machine": dict(machine), "date": date, "quick": quick}
    report["targets"] = {t.name: t.text for t in TARGETS}
    report["met"] = {t.name: t.check(figs) for t in TARGETS}
    report["measured_as"] = dict(measured_as or {})
    report["details"] = dict(details or {})
    report["notes"] = list(notes)
    report["errors"] = dict(errors or {})
    if wall_s is not None:
        report["bench_wall_s"] = wall_s
    return _clean(report)


_ROWS = (  # (key, label, unit, target text)
    ("rtf_graph_composed", "graph lockstep, composed", "x", ">= 3x", "composed_lockstep"),
    ("rtf_graph_processes", "graph lockstep, one process per node", "x",
     ">= 1x or >= 85 % of skeleton", "processes_lockstep"),
    ("rtf_graph_processes_vs_skeleton", "  ... as a fraction of the skeleton limit", "",
     "", None),
    ("rtf_graph_processes_pipelined", "  ... with a 1-sample PI delay (pipelined)", "x", "",
     None),
    ("rtf_graph_processes_pipelined_vs_skeleton", "  ... as a fraction of its skeleton", "",
     "", None),
    ("rtf_graph_composed_recording", "graph lockstep, composed + recorder", "x", ">= 2x",
     "composed_recording"),
    ("rtf_graph_composed_foxglove", "graph lockstep, composed + --foxglove", "x",
     ">= 90 % of composed", "foxglove_cost"),
    ("rtf_graph_two_hosts", "graph lockstep over two hosts (network namespaces)", "x", "",
     None),
    ("recorder_lost", "recorder: messages lost", "", "0", "recorder"),
    ("realtime_achieved_factor", "--clock realtime, composed: sim s / wall s", "x",
     ">= 0.95x", "realtime"),
    ("realtime_max_pitch_deg", "  ... max |pitch| (robot stays up)", " deg",
     f"< {FALL_PITCH_DEG:g} deg", "realtime_stays_up"),
    ("rtf_runner_single", "ROS-free runner, one run", "x", ">= 200x", "runner_single"),
    ("rtf_baseline_solve_ivp", "plain solve_ivp baseline", "x", "runner >= 20x this",
     "runner_vs_baseline"),
    ("rtf_runner_batch", "Monte Carlo batch, aggregate", "x", ">= 400x", "runner_batch"),
    ("review_60s_bag_s", "twipr-review of a 60 s bag", " s wall", "", None),
    ("sweep_local_runs_per_s", "sweep (twipr-scenario --runs), local processes", " runs/s",
     "", None),
    ("sweep_cluster_runs_per_s", "  ... on a two-worker Dask cluster (127.0.0.1)", " runs/s",
     "", None),
)


def _fmt(v: Any, unit: str) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        digits = 3 if abs(v) < 10 else 1
        return f"{v:.{digits}f}{unit}"
    return f"{v}{unit}"


def figures_line(figs: Mapping[str, Any], unit: str) -> str:
    """`name value, ...` with each value rounded as in the table (not 52.94984233541164)."""
    return ", ".join(f"{k} {_fmt(v, unit)}" for k, v in figs.items())


def format_table(report: Mapping[str, Any]) -> str:
    """The readable table printed without --json."""
    m = report.get("machine", {})
    lines = [f"twipr-bench{' --quick' if report.get('quick') else ''}  {report.get('date')}",
             f"machine: {m.get('cpu')}, {m.get('cores')} cores, Python {m.get('python')}, "
             f"load average at start {m.get('load_average')}", ""]
    head = ("figure", "value", "target", "met", "measured as")
    rows = []
    met = report.get("met", {})
    how = report.get("measured_as", {})
    for key, label, unit, target, tname in _ROWS:
        ok = met.get(tname) if tname else None
        flag = "" if tname is None else ("met" if ok else ("NOT met" if ok is False else "n/a"))
        rows.append((label, _fmt(report.get(key), unit), target, flag, how.get(key, "")))
    widths = [max(len(r[i]) for r in (head, *rows)) for i in range(len(head))]
    for r in (head, *rows):
        lines.append("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    sk = report.get("skeleton") or {}
    if sk:
        lines += ["", "skeleton limit (plant -> PIs -> plant, raw CDR, EventsExecutor, "
                  "no compute), real-time factor:"]
        lines += [f"  {name:32s} {_fmt(v, 'x')}" for name, v in sk.items()]
    if report.get("notes"):
        lines += ["", "notes:"] + [f"  - {n}" for n in report["notes"]]
    if report.get("errors"):
        lines += ["", "errors:"] + [f"  - {k}: {v}" for k, v in report["errors"].items()]
    return "\n".join(lines)


def machine_info() -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    info: dict[str, Any] = {
        "cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
        "platform": platform.platform(terse=True),
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        here = Path(__file__).resolve().parent.parent
        rev = subprocess.run(["git", "-C", str(here), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "-uno"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        if rev:
            info["commit"] = rev + ("+dirty" if dirty else "")
    return info
