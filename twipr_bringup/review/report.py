"""The review of one run (`Review`): Sec. 5 figures, current loop, estimation; text, HTML."""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from twipr_bringup.review.current_loop import (
    DEFAULT_CURRENT_LIMIT,
    DEFAULT_STEP_MIN,
    DEFAULT_SUPPLY_VOLTAGE,
    current_loop_metrics,
)
from twipr_bringup.review.data import (
    Goal,
    ProgressFn,
    ReviewError,
    RunData,
    final_goal,
    load_run,
)
from twipr_msgs_py import topics as tp
from twipr_msgs_py.params.file import ParamsFileError, read_params_file


def sec5_metrics(run: RunData) -> dict[str, Any]:
    """The paper's Sec. 5 figures (keys of `twipr-simulate --json`) of one run.

    Computed as twipr-goal and the demo compute them live: twipr_bringup.metrics.run_metrics
    on the ground-truth samples stamped at or after the goal's arrival (the stamp of the
    LQR's /plan answering the goal; the goal's log time if no plan was recorded). Without
    a goal the whole run is judged against its initial pose (balancing in place).
    """
    from twipr_bringup.metrics import run_metrics

    traj = run.ground_truth if run.ground_truth is not None else run.estimate
    assert traj is not None
    t = run.seconds(traj.t_ns)
    g = final_goal(run)
    if g is not None:
        goal = (g.X, g.Y, g.yaw)
        t_goal = float(run.seconds(g.arrival_ns))
    else:
        goal = (float(traj.X[0]), float(traj.Y[0]), float(traj.yaw[0]))
        t_goal = float(t[0])
    sel = t >= t_goal - 1e-9
    if not np.any(sel):
        raise ReviewError(f"{run.info.path}: no {tp.GROUND_TRUTH.name} samples after the goal "
                          f"arrived at {t_goal:.4f} s")
    try:
        out = run_metrics(t[sel], traj.X[sel], traj.Y[sel], traj.yaw[sel], traj.pitch[sel],
                          goal, t_goal)
        # a fall anywhere in the bag counts (a fall and a reset before the last goal too)
        whole = run_metrics(t, traj.X, traj.Y, traj.yaw, traj.pitch, goal, t_goal)
    except ValueError as exc:  # MetricsError: e.g. a non-finite goal in the bag
        raise ReviewError(f"{run.info.path}: cannot compute metrics ({exc})") from None
    out["fallen"] = bool(out["fallen"] or whole["fallen"])
    return {k: _jsonable(v) for k, v in wrapped_yaw(out).items()}


def wrapped_yaw(m: dict[str, Any]) -> dict[str, Any]:
    """`m` with its yaw range shifted by whole turns so that its middle lies within
    ±180° (after turns the unwrapped yaw of a bag reads 380° for 20°)."""
    lo, hi = m.get("yaw_min_deg"), m.get("yaw_max_deg")
    if isinstance(lo, float) and isinstance(hi, float) and math.isfinite(lo + hi):
        turns = 360.0 * round(0.5 * (lo + hi) / 360.0)
        m = {**m, "yaw_min_deg": lo - turns, "yaw_max_deg": hi - turns}
    return m


def goal_judgements(run: RunData) -> list[dict[str, Any]]:
    """Each goal of the bag judged on its own: its status (accepted, rejected with the
    LQR's reason, not answered) and, when accepted, `run_metrics` over the samples from
    its arrival to the next accepted goal's arrival (or the end): reached, reach time,
    final error, fallen. A goal sent again unchanged is listed once."""
    from twipr_bringup.metrics import run_metrics

    traj = run.ground_truth if run.ground_truth is not None else run.estimate
    assert traj is not None
    t = run.seconds(traj.t_ns)
    goals: list[Goal] = []
    for g in run.goals:  # re-sent copies: the first counts (as final_goal)
        if goals and (g.X, g.Y, g.yaw, g.rejected) == (goals[-1].X, goals[-1].Y,
                                                       goals[-1].yaw, goals[-1].rejected):
            continue
        goals.append(g)
    accepted = [g for g in goals if g.accepted_ns is not None]
    accepted_ns = [g.accepted_ns for g in goals if g.accepted_ns is not None]  # [ns]
    out = []
    for i, g in enumerate(goals):
        row: dict[str, Any] = {"n": i + 1, "X": g.X, "Y": g.Y, "yaw_deg": math.degrees(g.yaw),
                               "t_s": float(run.seconds(g.t_ns)), "status": g.status,
                               "rejected": g.rejected}
        if g.accepted_ns is not None:
            t_goal = float(run.seconds(g.accepted_ns))
            k = accepted.index(g)
            t_end = (float(run.seconds(accepted_ns[k + 1])) if k + 1 < len(accepted)
                     else math.inf)
            sel = (t >= t_goal - 1e-9) & (t < t_end - 1e-9)
            row["accepted_s"] = t_goal
            if np.any(sel):
                m = wrapped_yaw(run_metrics(t[sel], traj.X[sel], traj.Y[sel], traj.yaw[sel],
                                            traj.pitch[sel], (g.X, g.Y, g.yaw), t_goal))
                row.update({k2: _jsonable(m[k2]) for k2 in (
                    "reach_time_s", "final_position_error_m", "final_yaw_error_deg",
                    "fallen")})
                row["reached"] = m["reach_time_s"] is not None
        out.append(row)
    return out


def goal_lines(rows: Sequence[dict[str, Any]]) -> list[str]:
    """One line per goal judgement (what `twipr-review` prints under "goals")."""
    out = []
    for r in rows:
        head = (f"goal {r['n']} ({r['X']:.3f} m, {r['Y']:.3f} m, {r['yaw_deg']:.1f} deg) at "
                f"{r['t_s']:.3f} s: {r['status']}")
        if "reached" in r:
            if r["fallen"]:
                head += ", fell on the way"
            elif r["reached"]:
                head += f", reached after {r['reach_time_s']:.3f} s"
            else:
                head += ", not reached"
            head += (f" (final error {100 * r['final_position_error_m']:.2f} cm, "
                     f"{r['final_yaw_error_deg']:.2f} deg)")
        out.append(head)
    return out


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.bool_ | bool):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating | float):
        return None if not math.isfinite(float(v)) else float(v)
    return v


def estimation_metrics(run: RunData) -> dict[str, Any] | None:
    """RMS/max error of the estimate (/odom) against the ground truth at common stamps."""
    gt, est = run.ground_truth, run.estimate
    if gt is None or est is None:
        return None
    common, ig, ie = np.intersect1d(gt.t_ns, est.t_ns, return_indices=True)
    if common.size == 0:
        return None
    dpitch = np.degrees(est.pitch[ie] - gt.pitch[ig])
    dyaw = np.degrees(est.yaw[ie] - gt.yaw[ig])
    dpos = np.hypot(est.X[ie] - gt.X[ig], est.Y[ie] - gt.Y[ig])
    return {
        "samples": int(common.size),
        "pitch_rms_error_deg": float(np.sqrt(np.mean(dpitch**2))),
        "pitch_max_error_deg": float(np.max(np.abs(dpitch))),
        "yaw_rms_error_deg": float(np.sqrt(np.mean(dyaw**2))),
        "position_rms_error_m": float(np.sqrt(np.mean(dpos**2))),
        "position_max_error_m": float(np.max(dpos)),
    }


# --------------------------------------------------------------------------------------
# Review of one bag, reports
# --------------------------------------------------------------------------------------


@dataclass


class Review:
    """Everything `twipr-review` reports about one bag."""

    run: RunData
    metrics: dict[str, Any]  # keys of `twipr-simulate --json`
    current_loop: dict[str, Any]
    estimation: dict[str, Any] | None
    figures: list[Path] = field(default_factory=list)
    goals: list[dict[str, Any]] = field(default_factory=list)  # goal_judgements

    def as_json(self) -> dict[str, Any]:
        """The `--json` value of this bag: simulate keys plus extras under own keys."""
        info = self.run.info
        out: dict[str, Any] = dict(self.metrics)
        out["current_loop"] = self.current_loop
        out["estimation"] = self.estimation
        out["goals"] = self.goals
        out["bag"] = {
            "name": info.name, "files": info.files, "design": info.design, "seed": info.seed,
            "run": info.run,
            "counts": info.counts, "total_messages": info.total_messages,
            "duration_s": None if info.start_ns is None or info.end_ns is None
            else (info.end_ns - info.start_ns) * 1e-9,
            "goals": [{"t_s": float(self.run.seconds(g.t_ns)),
                       "accepted_s": None if g.accepted_ns is None
                       else float(self.run.seconds(g.accepted_ns)),
                       "X": g.X, "Y": g.Y, "yaw_deg": math.degrees(g.yaw),
                       "status": g.status}
                      for g in self.run.goals],
            "warnings": info.warnings,
        }
        return out


def limits_from_params(path: str | Path | None) -> tuple[float, float]:
    """(supply voltage [V], LQR current limit [A]) from a ROS params file (None = default)."""
    try:
        p = read_params_file(path)
    except ParamsFileError as exc:
        raise ReviewError(str(exc)) from None
    robot = p.get("robot") or {}
    lqr = p.get("lqr") or {}
    try:
        v = float(robot.get("supply_voltage", DEFAULT_SUPPLY_VOLTAGE))
        i = float(lqr.get("current_limit", DEFAULT_CURRENT_LIMIT))
    except (TypeError, ValueError) as exc:
        raise ReviewError(f"params file: bad supply_voltage/current_limit ({exc})") from None
    if not (v > 0 and i > 0 and math.isfinite(v) and math.isfinite(i)):
        raise ReviewError("params file: supply_voltage and current_limit must be > 0")
    return v, i


def review_bag(path: str | Path, supply_voltage: float = DEFAULT_SUPPLY_VOLTAGE,
               current_limit: float = DEFAULT_CURRENT_LIMIT,
               step_min: float = DEFAULT_STEP_MIN,
               progress: ProgressFn | None = None) -> Review:
    """Read one bag and compute its Sec. 5, current-loop and estimation figures."""
    run = load_run(path, progress)
    cl = current_loop_metrics(run, supply_voltage, current_limit, step_min)
    if not run.currents or not run.setpoints:
        run.info.warnings.append(
            f"no {tp.MOTOR_CURRENTS.name} or {tp.CURRENT_SETPOINTS.name} messages: "
            "current tracking and step figures are missing")
    return Review(run, sec5_metrics(run), cl, estimation_metrics(run),
                  goals=goal_judgements(run))


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int | float):
        return f"{v:.{digits}f}" if isinstance(v, float) else str(v)
    return str(v)


def metrics_rows(r: Review) -> list[tuple[str, str]]:
    """(label, value) rows of the Sec. 5 table."""
    m = r.metrics
    rows = [
        ("time to reach the goal [s]", _fmt(m.get("reach_time_s"), 3)),
        ("final position error [m]", _fmt(m.get("final_position_error_m"), 4)),
        ("final yaw error [deg]", _fmt(m.get("final_yaw_error_deg"), 3)),
        ("pitch range [deg]", f"[{_fmt(m.get('pitch_min_deg'), 2)}, "
                              f"{_fmt(m.get('pitch_max_deg'), 2)}]"),
        ("yaw range [deg]", f"[{_fmt(m.get('yaw_min_deg'), 3)}, "
                            f"{_fmt(m.get('yaw_max_deg'), 3)}]"),
        ("fallen", _fmt(m.get("fallen"))),
    ]
    e = r.estimation
    if e:
        rows.append(("estimate pitch error RMS [deg]", _fmt(e["pitch_rms_error_deg"], 3)))
        rows.append(("estimate position error RMS [m]", _fmt(e["position_rms_error_m"], 4)))
    return rows


def current_rows(r: Review) -> list[tuple[str, str, str]]:
    """(label, left, right) rows of the current-loop table."""
    cl = r.current_loop

    def get(side: str, key: str, scale: float = 1.0, digits: int = 3) -> str:
        v = cl.get(side, {}).get(key)
        return _fmt(v * scale if isinstance(v, float) else v, digits)

    def step(side: str, key: str, digits: int = 2) -> str:
        s = cl.get(side, {}).get("largest_step")
        if s and key == "overshoot_pct" and s.get("saturated"):
            return "saturated"  # the voltage was at the supply: no overshoot of the design
        return _fmt(s.get(key) if s else None, digits)

    def step_desc(side: str) -> str:
        s = cl.get(side, {}).get("largest_step")
        if not s:
            return "–"
        return f"{s['from_a']:.3f} → {s['to_a']:.3f} A at {s['t_s']:.4f} s"

    rows = [
        ("tracking error RMS [mA]", get("left", "tracking_rms_a", 1e3, 2),
         get("right", "tracking_rms_a", 1e3, 2)),
        ("tracking error max [mA]", get("left", "tracking_max_a", 1e3, 2),
         get("right", "tracking_max_a", 1e3, 2)),
        (f"setpoint steps ≥ {cl['step_min_a'] * 1e3:.0f} mA", get("left", "steps"),
         get("right", "steps")),
        ("largest step", step_desc("left"), step_desc("right")),
        ("largest step overshoot [%]", step("left", "overshoot_pct"),
         step("right", "overshoot_pct")),
        ("largest step T2% [ms]", step("left", "t2_ms", 3), step("right", "t2_ms", 3)),
        ("max overshoot of all steps [%]", get("left", "max_overshoot_pct", 1, 2),
         get("right", "max_overshoot_pct", 1, 2)),
        ("median T2% of all steps [ms]", get("left", "median_t2_ms", 1, 3),
         get("right", "median_t2_ms", 1, 3)),
        (f"time at ±{cl['supply_voltage_v']:g} V supply [%]",
         get("left", "voltage_saturation", 100, 2), get("right", "voltage_saturation", 100, 2)),
        (f"time at ±{cl['current_limit_a']:g} A setpoint limit [%]",
         get("left", "setpoint_saturation", 100, 2),
         get("right", "setpoint_saturation", 100, 2)),
    ]
    return rows


def text_report(r: Review) -> str:
    """Human-readable summary of one bag (what `twipr-review` prints)."""
    from twipr_bringup.bag.run_info import describe

    info = r.run.info
    lines = [f"bag {info.path}" + (f"  (PI design: {info.design})" if info.design else "")]
    lines += [f"  run: {text}" for text in describe(info.run)]
    for w in info.warnings:
        lines.append(f"  warning: {w}")
    if len(r.goals) > 1 or any(g["status"] != "accepted" for g in r.goals):
        lines += [f"  {text}" for text in goal_lines(r.goals)]
        lines.append("  the last goal (fallen: anywhere in the bag):")
    width = max(len(k) for k, _ in metrics_rows(r))
    for k, v in metrics_rows(r):
        lines.append(f"  {k:<{width}}  {v}")
    rows = current_rows(r)
    w2 = max(len(k) for k, _, _ in rows)
    lines.append(f"  {'current loop':<{w2}}  {'left':>12}  {'right':>12}")
    for k, a, b in rows:
        if k == "largest step":
            lines.append(f"  {'largest step, left':<{w2}}  {a}")
            lines.append(f"  {'largest step, right':<{w2}}  {b}")
        else:
            lines.append(f"  {k:<{w2}}  {a:>12}  {b:>12}")
    return "\n".join(lines)


def html_table(rows: Sequence[Sequence[str]], head: Sequence[str] | None = None) -> str:
    """An HTML table of text cells (escaped)."""
    h = ""
    if head:
        h = "<tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in head) + "</tr>"
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>"
                   for row in rows)
    return f"<table>{h}{body}</table>"


def html_image(path: Path) -> str:
    """A PNG embedded as a data URI, captioned with its name."""
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f'<figure><img alt="{html.escape(path.stem)}" '
            f'src="data:image/png;base64,{data}"><figcaption>{html.escape(path.stem)}'
            f"</figcaption></figure>")


REPORT_CSS = ("body{font-family:sans-serif;margin:2em;max-width:1100px}"
              "table{border-collapse:collapse;margin:.5em 0 1.5em}"
              "td,th{border:1px solid #bbb;padding:.25em .6em;text-align:left}"
              "th{background:#eee}figure{display:inline-block;margin:.5em}"
              "img{max-width:520px}.warn{color:#a40}code{font-size:90%}")
"""The reports' one style (the review's; the sweep report uses it too)."""


def html_page(title: str) -> list[str]:
    """The head of a self-contained report page and its h1 (close with </body></html>)."""
    return ["<!DOCTYPE html><html><head><meta charset=\"utf-8\">",
            f"<title>{html.escape(title)}</title>", f"<style>{REPORT_CSS}</style></head><body>",
            f"<h1>{html.escape(title)}</h1>"]


def html_report(reviews: Sequence[Review], overlay: Sequence[Path] = ()) -> str:
    """One self-contained HTML page: bag info, tables and embedded PNG figures."""
    parts = html_page("twipr review")
    if len(reviews) > 1:
        head = ["bag", "reach [s]", "pitch range [deg]", "yaw range [deg]",
                "final error [m]", "fallen"]
        rows = []
        for r in reviews:
            m = r.metrics
            rows.append([r.run.info.label, _fmt(m.get("reach_time_s")),
                         f"[{_fmt(m.get('pitch_min_deg'), 2)}, {_fmt(m.get('pitch_max_deg'), 2)}]",
                         f"[{_fmt(m.get('yaw_min_deg'))}, {_fmt(m.get('yaw_max_deg'))}]",
                         _fmt(m.get("final_position_error_m"), 4), _fmt(m.get("fallen"))])
        parts += ["<h2>Comparison</h2>", html_table(rows, head)]
        parts += [html_image(p) for p in overlay]
    for r in reviews:
        info = r.run.info
        parts.append(f"<h2>{html.escape(info.label)}</h2>")
        parts += [f'<p class="warn">warning: {html.escape(w)}</p>' for w in info.warnings]
        dur = (None if info.start_ns is None or info.end_ns is None
               else (info.end_ns - info.start_ns) * 1e-9)
        from twipr_bringup.bag.run_info import describe

        bag_rows = [["path", info.path], ["files", ", ".join(info.files)],
                    ["PI design", info.design or "not recorded"],
                    ["seed", _fmt(info.seed) if info.seed is not None else "not recorded"],
                    ["duration (log time) [s]", _fmt(dur, 3)],
                    ["messages in bag", _fmt(info.total_messages)]]
        bag_rows += [["run", text] for text in describe(info.run)]
        bag_rows += [[f"{k} = {v}", "custom metadata"] for k, v in sorted(info.custom.items())]
        # the results first, then the figures, then what the bag holds
        if r.goals:
            parts += ["<h3>Goals</h3>", html_table([[line] for line in goal_lines(r.goals)])]
        parts += ["<h3>Sec. 5 figures</h3>", html_table(metrics_rows(r), ["quantity", "value"])]
        parts += ["<h3>Current loops</h3>",
                  html_table(current_rows(r), ["quantity", "left", "right"])]
        parts += [html_image(p) for p in r.figures]
        parts += ["<h3>Bag</h3>", html_table(bag_rows)]
        topic_rows = [[t, info.topic_types.get(t, ""), str(n)]
                      for t, n in sorted(info.counts.items())]
        parts.append(html_table(topic_rows, ["topic", "type", "messages read"]))
    parts.append("</body></html>")
    return "\n".join(parts)


# --------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------


def write_outputs(reviews: Sequence[Review], out: Path) -> Path:
    """Write per-bag PNGs, overlay PNGs (several bags) and report.html into `out`."""
    from twipr_bringup.review import figures

    out.mkdir(parents=True, exist_ok=True)
    many = len(reviews) > 1
    used: set[str] = set()
    for r in reviews:
        sub = out
        if many:
            name = r.run.info.name
            while name in used:
                name += "_"
            used.add(name)
            sub = out / name
        r.figures = figures.run_figures(r.run, sub, r.current_loop)
    overlay = figures.overlay_figures([r.run for r in reviews], out) if many else []
    path = out / "report.html"
    path.write_text(html_report(reviews, overlay), encoding="utf-8")
    return path

