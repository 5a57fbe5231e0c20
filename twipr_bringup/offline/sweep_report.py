"""The statistics report of a sweep (one HTML page in the review's style).

    write_sweep_report(sc, sweep.rows, out)   # out/sweep_report.html (+ its PNG figures)

From the rows of `twipr_bringup.offline.sweep` (one per run: design, seed, draw, metrics,
verdict):

- the success rate per design with its Wilson 95 % confidence interval (`wilson`);
- histograms of the reach time, the peak |pitch from gravity| (`LEAN_NAME`, the one
  meaning of "pitch" in a sweep: the body's lean from upright) and the final error;
- the worst runs, each with the one command that reproduces it (`reproduce_command`:
  `twipr-simulate --seed ... --set ...`);
- which drawn parameters matter: Spearman rank correlation of each drawn parameter with
  failure (0 met / 1 not) and with the peak |pitch from gravity|, over all runs.
"""

from __future__ import annotations

import json
import math
import shlex
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from twipr_bringup.metrics import LEAN_NAME, WILSON_Z, lean_abs_max_deg, wilson
from twipr_bringup.offline.scenario import Scenario
from twipr_bringup.review.report import html_image, html_page, html_table

__all__ = ["WILSON_Z", "rank_correlations", "reproduce_command", "wilson",
           "worst_rows", "write_sweep_report"]

REPORT_FILE = "sweep_report.html"


def _peak(row: Mapping[str, Any]) -> float:
    return lean_abs_max_deg(row["metrics"])


def rank_correlations(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, float | None]]:
    """Per drawn parameter: Spearman's rho with failure and with the peak |pitch from
    gravity| (None where it is undefined: a constant column, fewer than 3 runs)."""
    from scipy.stats import spearmanr

    keys = list(dict.fromkeys(k for r in rows for k in r["draw"]))
    fail = np.array([0.0 if r["met"] else 1.0 for r in rows])
    peak = np.array([_peak(r) for r in rows])
    out: dict[str, dict[str, float | None]] = {}
    for k in keys:
        x = np.array([float(r["draw"].get(k, math.nan)) for r in rows])
        res: dict[str, float | None] = {}
        for name, y in (("failure", fail), ("peak_pitch", peak)):
            ok = np.isfinite(x) & np.isfinite(y)
            if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
                res[name] = None
            else:
                rho = float(spearmanr(x[ok], y[ok]).statistic)
                res[name] = rho if math.isfinite(rho) else None
        out[k] = res
    return out


def worst_rows(rows: Sequence[Mapping[str, Any]], n: int = 5) -> list[Mapping[str, Any]]:
    """The n worst runs: those that missed the expectation first, then by peak |pitch
    from gravity|, then by final error."""
    return sorted(rows, key=lambda r: (r["met"], -_peak(r),
                                       -(r["metrics"]["final_position_error_m"] or 0.0)))[:n]


def reproduce_command(sc: Scenario, row: Mapping[str, Any]) -> str | None:
    """The `twipr-simulate` command line that reruns this row's run alone (same seed,
    design, params, draw, goal and pushes), or None if twipr-simulate cannot express the
    scenario (several goals, or a goal after t = 0)."""
    if len(sc.goals) != 1 or sc.goals[0].t != 0.0:
        return None
    g = sc.goals[0]
    argv = ["twipr-simulate", "--seed", str(row["seed"]), "--pi", row["pi"],
            "--goal", repr(g.x), repr(g.y), repr(math.degrees(g.yaw)),
            "--duration", repr(sc.duration)]
    if sc.params_file is not None:
        argv += ["--params", str(sc.params_file)]
    for k, v in [*sc.sets, *row["draw"].items()]:
        argv += ["--set", f"{k}={json.dumps(v)}"]
    for p in sc.pushes:
        argv += ["--push", repr(p.t), repr(p.force), repr(p.duration)]
    return shlex.join(argv)


def _f(v: Any, fmt: str) -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def write_sweep_report(sc: Scenario, rows: Sequence[Mapping[str, Any]], out: Path,
                       total: int | None = None) -> Path:
    """Write out/sweep_report.html (and the histogram PNG beside it); returns its path.
    total: the runs the sweep planned (a report of an incomplete sweep says so)."""
    from twipr_bringup.review.figures import histogram_figure

    out.mkdir(parents=True, exist_ok=True)
    designs = list(dict.fromkeys(r["pi"] for r in rows))
    by = {d: [r for r in rows if r["pi"] == d] for d in designs}
    parts = html_page(f"twipr sweep: {sc.name}")
    n_total = len(rows) if total is None else total
    if len(rows) < n_total:
        parts.append(f'<p class="warn">incomplete: {len(rows)} of {n_total} runs; these '
                     "figures are not the sweep's result</p>")
    parts.append(f"<p>{len(rows)} runs of <code>{sc.path}</code>: {', '.join(designs)}. "
                 f"\"pitch\" is the {LEAN_NAME} (the body's lean from upright) throughout."
                 "</p>")
    # success rates
    head = ["design", "runs", "met", "success", "Wilson 95 % CI", "fallen",
            f"worst |{LEAN_NAME}| [deg]"]
    table = []
    for d, rs in by.items():
        k = sum(bool(r["met"]) for r in rs)
        lo, hi = wilson(k, len(rs))
        table.append([d, str(len(rs)), str(k), f"{100 * k / len(rs):.1f} %",
                      f"{100 * lo:.1f} … {100 * hi:.1f} %",
                      str(sum(bool(r["metrics"]["fallen"]) for r in rs)),
                      _f(max(_peak(r) for r in rs), ".2f")])
    parts += ["<h2>Success rate</h2>", html_table(table, head)]
    # histograms
    ex = sc.expect
    png = histogram_figure(
        [("reach time [s]", {d: [r["metrics"]["reach_time_s"] for r in rs
                                 if r["metrics"]["reach_time_s"] is not None]
                             for d, rs in by.items()}, ex.reach_time_max),
         (f"peak |{LEAN_NAME}| [deg]", {d: [_peak(r) for r in rs] for d, rs in by.items()},
          ex.pitch_max_deg),
         ("final error [cm]", {d: [100 * r["metrics"]["final_position_error_m"] for r in rs]
                               for d, rs in by.items()},
          None if ex.final_error_max is None else 100 * ex.final_error_max)],
        out / "sweep_histograms.png", title=f"{sc.name}: {len(rows)} runs")
    parts += ["<h2>Distributions</h2>", html_image(png)]
    # worst runs
    worst = []
    for r in worst_rows(rows):
        m = r["metrics"]
        cmd = reproduce_command(sc, r)
        worst.append([str(r["i"]), r["pi"], str(r["seed"]),
                      "met" if r["met"] else "; ".join(r["failures"]),
                      _f(_peak(r), ".2f"), _f(m["reach_time_s"], ".3f"),
                      _f(100 * m["final_position_error_m"], ".2f"),
                      cmd or "(several goals: not one twipr-simulate command)"])
    parts += ["<h2>Worst runs</h2>", html_table(worst, [
        "run", "design", "seed", "verdict", f"peak |{LEAN_NAME}| [deg]", "reach [s]",
        "final error [cm]", "reproduce with"])]
    # which parameters matter
    corr = rank_correlations(rows)
    if corr:
        parts += ["<h2>Which drawn parameters matter</h2>",
                  "<p>Spearman rank correlation over all runs (pooled over the designs, "
                  "which share the draws): with failure (1 = missed the expectation) and "
                  f"with the peak |{LEAN_NAME}|.</p>",
                  html_table([[k, _f(c["failure"], "+.2f"), _f(c["peak_pitch"], "+.2f")]
                              for k, c in sorted(corr.items(), key=lambda kv: -abs(
                                  kv[1]["peak_pitch"] or 0.0))],
                             ["parameter", "rho with failure",
                              f"rho with peak |{LEAN_NAME}|"])]
    parts.append("</body></html>")
    path = out / REPORT_FILE
    path.write_text("\n".join(parts), encoding="utf-8")
    return path
