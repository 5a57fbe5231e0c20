"""The ROS-free runs of a scenario (`run_scenario`, through the batch runner), their
verdicts (`RunResult`), statistics (`summarize`) and report pieces (`format_run`,
`summary_table`, `sweep_figure`). The scenario itself is `twipr_bringup.offline.scenario`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from twipr_bringup.metrics import LEAN_NAME, lean_abs_max_deg, lean_range_deg, wilson
from twipr_bringup.offline.batch import run_batch
from twipr_bringup.offline.scenario import Scenario

__all__ = ["RunResult", "format_run", "run_scenario", "summarize", "summary_table",
           "sweep_figure"]


@dataclass
class RunResult:
    """One run of a scenario: what ran, its metrics and the expectation's verdict."""

    design: str
    seed: int
    draw: dict[str, float]
    metrics: dict[str, Any]
    failures: list[str]
    bag: str | None = None

    @property
    def met(self) -> bool:
        return not self.failures

    def to_dict(self) -> dict[str, Any]:
        d = {"pi": self.design, "seed": self.seed, "draw": self.draw,
             "metrics": self.metrics, "met": self.met, "failures": self.failures}
        if self.bag is not None:
            d["bag"] = self.bag
        return d


def run_scenario(sc: Scenario, runs: int | None = None, *, processes: int | None = None,
                 progress: Callable[[int, int], None] | None = None) -> list[RunResult]:
    """Run the scenario ROS-free (the batch runner, one process per core); one RunResult
    per run in the order of `Scenario.plan(runs)`.

    Raises ScenarioError before anything runs: a draw outside a parameter's range.
    """
    plan = sc.plan(runs)
    specs = [sc.run_spec(d, s, draw, where=f"spread (run {i})")
             for i, (d, s, draw) in enumerate(plan)]
    rows = run_batch(specs, processes=processes, metrics_only=True, progress=progress)
    return [RunResult(d, s, dict(draw), dict(m), sc.expect.failures(m))
            for (d, s, draw), m in zip(plan, rows, strict=True)]


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"n": 0, "min": None, "median": None, "max": None, "mean": None, "std": None}
    a = np.asarray(values, dtype=float)
    return {"n": int(a.size), "min": float(a.min()), "median": float(np.median(a)),
            "max": float(a.max()), "mean": float(a.mean()), "std": float(a.std())}


def summarize(results: Sequence[RunResult]) -> dict[str, dict[str, Any]]:
    """Per design: runs, met, success_rate and its 95 % Wilson interval (success_ci95),
    fallen, worst |pitch| [deg], and the spread of the reach (arrival) times [s] and final
    errors [m] (min, median, max, mean, std)."""
    out: dict[str, dict[str, Any]] = {}
    for design in dict.fromkeys(r.design for r in results):
        rs = [r for r in results if r.design == design]
        pitch = [lean_abs_max_deg(r.metrics)
                 for r in rs]
        reach = [r.metrics["reach_time_s"] for r in rs if r.metrics["reach_time_s"] is not None]
        out[design] = {
            "runs": len(rs),
            "met": sum(r.met for r in rs),
            "success_rate": sum(r.met for r in rs) / len(rs),
            "success_ci95": wilson(sum(r.met for r in rs), len(rs)),
            "reached": len(reach),
            "fallen": sum(bool(r.metrics["fallen"]) for r in rs),
            "pitch_abs_max_deg": float(max(pitch)),
            "reach_time_s": _stats(reach),
            "final_error_m": _stats([r.metrics["final_position_error_m"] for r in rs]),
        }
    return out


# --- reporting



def format_run(sc: Scenario, r: RunResult) -> str:
    """One line per run."""
    m = r.metrics
    reach = m["reach_time_s"]
    lo, hi = lean_range_deg(m)
    what = [f"reached {reach:.3f} s" if reach is not None else "not reached",
            f"final {100 * m['final_position_error_m']:.2f} cm",
            f"{LEAN_NAME} {lo:.2f}..{hi:.2f} deg",
            f"yaw {m['yaw_min_deg']:.2f}..{m['yaw_max_deg']:.2f} deg"]
    if m["fallen"]:
        what.insert(0, "FELL")
    draw = ""
    if r.draw:
        draw = " [" + ", ".join(f"{k}={v:.4g}" for k, v in r.draw.items()) + "]"
    verdict = "met" if r.met else "NOT met: " + "; ".join(r.failures)
    bag = f" (bag {r.bag})" if r.bag else ""
    return f"{sc.name} {r.design} seed {r.seed}{draw}: {', '.join(what)} -- {verdict}{bag}"


def _fmt(v: float | None, f: str) -> str:
    return "–" if v is None else format(v, f)


def summary_table(summary: Mapping[str, Mapping[str, Any]]) -> str:
    """The per-design Monte Carlo table (Markdown)."""
    rows = [f"| design | runs | met | success | 95 % interval | fallen | "
            f"worst \\|{LEAN_NAME}\\| [deg] | "
            "reach time min / median / max [s] | reach std [s] | final error max [cm] |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for d, s in summary.items():
        rt, fe = s["reach_time_s"], s["final_error_m"]
        ci = s["success_ci95"]
        rows.append(f"| {d} | {s['runs']} | {s['met']} | {100 * s['success_rate']:.0f} % | "
                    f"{100 * ci[0]:.0f}-{100 * ci[1]:.0f} % | "
                    f"{s['fallen']} | {s['pitch_abs_max_deg']:.2f} | "
                    f"{_fmt(rt['min'], '.3f')} / {_fmt(rt['median'], '.3f')} / "
                    f"{_fmt(rt['max'], '.3f')} | {_fmt(rt['std'], '.3f')} | "
                    f"{_fmt(None if fe['max'] is None else 100 * fe['max'], '.2f')} |")
    return "\n".join(rows)


def sweep_figure(sc: Scenario, results: Sequence[RunResult], path: Path) -> Path:
    """Box plots per design: reach time, worst |pitch| and final error of every run."""
    from twipr_bringup.review.figures import box_figure

    designs = list(dict.fromkeys(r.design for r in results))

    def by(get: Callable[[RunResult], float | None]) -> dict[str, list[float]]:
        return {d: [v for r in results if r.design == d and (v := get(r)) is not None]
                for d in designs}

    return box_figure(
        [("reach time [s]", by(lambda r: r.metrics["reach_time_s"])),
         ("max |pitch from gravity| [deg]", by(lambda r: lean_abs_max_deg(r.metrics))),
         ("final error [cm]", by(lambda r: 100 * r.metrics["final_position_error_m"]))],
        path, title=f"Monte Carlo: {sc.name}, {len(results) // max(len(designs), 1)} runs "
                    "per design")


def _clean(v: Any) -> Any:
    """JSON-ready: non-finite floats become None (a graph run that produced no data)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, Mapping):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v
