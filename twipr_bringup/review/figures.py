"""Figures of recorded runs in the style of the paper's Fig. 10-20 (PNG, Agg, no pyplot).

Each function takes the arrays of `twipr_bringup.review.data.RunData` and writes PNG files;
they use matplotlib's object API (`Figure` + Agg canvas), so no GUI backend or global
pyplot state is involved and they are safe to call from any process.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from twipr_bringup.metrics import PAPER_BAR
from twipr_bringup.review.strip import pose_strip_figure

if TYPE_CHECKING:
    from twipr_bringup.review.data import RunData

PITCH_BAND_DEG = PAPER_BAR.pitch_abs_deg  # [deg] the paper's pitch interval (Sec. 5.1)
YAW_BAND_DEG = PAPER_BAR.yaw_abs_deg  # [deg] the paper's yaw interval (Sec. 5.1)
DPI = 110
SIZE = (7.0, 3.6)  # [in]
COLORS = ("tab:blue", "black", "tab:red", "tab:green", "tab:purple", "tab:orange")


def new_figure(rows: int = 1, size: tuple[float, float] = SIZE) -> tuple[Figure, Any]:
    """A figure of `rows` stacked axes sharing x (size [in] for one row), on an Agg
    canvas with the review's grid: (figure, array of axes)."""
    fig = Figure(figsize=(size[0], size[1] * (1 if rows == 1 else 0.75 * rows)), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig, axes


def save_figure(fig: Figure, path: Path) -> Path:
    """Lay out `fig` and write it to `path` as PNG (making its folder); returns path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, format="png")
    return path


def _band(ax: Any, value: float, label: str) -> None:
    for v in (value, -value):
        ax.axhline(v, color="grey", ls=":", lw=1, label=label if v > 0 else None)


def tilt_figure(run: RunData, path: Path) -> Path:
    """Fig. 10/13: pitch angle [deg] vs time, ground truth and estimate."""
    fig, (ax,) = new_figure()
    for traj, name, style in ((run.ground_truth, "true", "-"), (run.estimate, "estimate", "--")):
        if traj is not None:
            ax.plot(run.seconds(traj.t_ns), np.degrees(traj.pitch), style, lw=1, label=name)
    _band(ax, PITCH_BAND_DEG, f"±{PITCH_BAND_DEG:g}°")
    ax.set(xlabel="time [s]", ylabel="pitch θ [deg]", title=f"Tilt angle — {run.info.label}")
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def heading_figure(run: RunData, path: Path) -> Path:
    """Fig. 11/14: yaw (heading) angle [deg] vs time."""
    fig, (ax,) = new_figure()
    for traj, name, style in ((run.ground_truth, "true", "-"), (run.estimate, "estimate", "--")):
        if traj is not None:
            ax.plot(run.seconds(traj.t_ns), np.degrees(traj.yaw), style, lw=1, label=name)
    ymax = max((float(np.max(np.abs(np.degrees(t.yaw)))) for t in
                (run.ground_truth, run.estimate) if t is not None), default=0.0)
    if ymax < 3 * YAW_BAND_DEG:
        _band(ax, YAW_BAND_DEG, f"±{YAW_BAND_DEG:g}°")
    ax.set(xlabel="time [s]", ylabel="yaw ψ [deg]", title=f"Heading angle — {run.info.label}")
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def position_figure(run: RunData, path: Path) -> Path:
    """Fig. 12/15: position X, Y [m] vs time with the goal."""
    fig, axes = new_figure(2)
    for traj, name, style in ((run.ground_truth, "true", "-"), (run.estimate, "estimate", "--")):
        if traj is not None:
            t = run.seconds(traj.t_ns)
            axes[0].plot(t, traj.X, style, lw=1, label=name)
            axes[1].plot(t, traj.Y, style, lw=1, label=name)
    for g in run.goals:
        axes[0].axhline(g.X, color="grey", ls=":", lw=1)
        axes[1].axhline(g.Y, color="grey", ls=":", lw=1)
        for ax in axes:
            ax.axvline(float(run.seconds(g.arrival_ns)), color="grey", ls="--", lw=0.8)
    axes[0].set(ylabel="X [m]", title=f"Position — {run.info.label}")
    axes[1].set(xlabel="time [s]", ylabel="Y [m]")
    axes[0].legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def path_figure(run: RunData, path: Path) -> Path:
    """Top view of the driven path (Y over X) with the goals."""
    fig, (ax,) = new_figure(size=(5.0, 4.0))
    for traj, name, style in ((run.ground_truth, "true", "-"), (run.estimate, "estimate", "--")):
        if traj is not None:
            ax.plot(traj.X, traj.Y, style, lw=1, label=name)
    for g in run.goals:
        ax.plot([g.X], [g.Y], "x", color="tab:red", ms=8)
        ax.arrow(g.X, g.Y, 0.05 * math.cos(g.yaw), 0.05 * math.sin(g.yaw), color="tab:red",
                 head_width=0.015)
    ax.set(xlabel="X [m]", ylabel="Y [m]", title=f"Path — {run.info.label}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def current_axes(ax: Any, run: RunData, side: str) -> dict[str, Any]:
    """Draw one wheel's measured current and, on top of it, the LQR setpoint [A]: the
    4 kHz measurement is dense, so a setpoint under it would be hidden. Returns the
    lines by name ("measured", "setpoint")."""
    meas, ref = run.currents.get(side), run.setpoints.get(side)
    lines: dict[str, Any] = {}
    if meas is not None:
        (lines["measured"],) = ax.plot(run.seconds(meas.t_ns), meas.y, lw=0.5,
                                       color="tab:blue", alpha=0.6, zorder=2,
                                       label="measured (INA219)")
    if ref is not None:
        (lines["setpoint"],) = ax.step(run.seconds(ref.t_ns), ref.y, where="post", lw=1.2,
                                       color="tab:red", zorder=3, label="setpoint (LQR)")
    return lines


def current_figure(run: RunData, side: str, path: Path) -> Path:
    """Fig. 16/17: measured motor current vs the LQR setpoint [A] of one wheel."""
    fig, (ax,) = new_figure()
    current_axes(ax, run, side)
    ax.set(xlabel="time [s]", ylabel="current [A]",
           title=f"{side.capitalize()} motor current — {run.info.label}")
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def step_title(side: str, st: dict[str, Any]) -> str:
    """The title of one wheel's largest step: its size, overshoot and T2%, or that the
    voltage was at the supply (a saturated loop has no overshoot of its own to show)."""
    t2 = "–" if st["t2_ms"] is None else f"{st['t2_ms']:.2f} ms"
    head = f"{side}: {st['from_a']:.3f}→{st['to_a']:.3f} A, "
    if st.get("saturated"):
        return head + f"voltage saturated (overshoot not applicable), T2% {t2}"
    return head + f"overshoot {st['overshoot_pct']:.1f} %, T2% {t2}"


def voltage_figure(run: RunData, path: Path, supply: float | None = None) -> Path:
    """Fig. 9 style: PI voltage commands [V] of both motors."""
    fig, (ax,) = new_figure()
    for side, color in (("left", "tab:blue"), ("right", "tab:orange")):
        sig = run.voltages.get(side)
        if sig is not None:
            ax.plot(run.seconds(sig.t_ns), sig.y, lw=0.6, color=color, label=side)
    if supply:
        _band(ax, supply, f"±{supply:g} V supply")
    ax.set(xlabel="time [s]", ylabel="voltage [V]", title=f"Motor voltages — {run.info.label}")
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def step_figure(run: RunData, current_loop: dict[str, Any], path: Path) -> Path | None:
    """Fig. 7/8 style: the largest current step of each wheel, zoomed (time in ms)."""
    largest = [(side, (current_loop.get(side) or {}).get("largest_step")) for side in
               ("left", "right")]
    steps: list[tuple[str, dict[str, Any]]] = [(s, st) for s, st in largest if st]
    if not steps:
        return None
    fig, axes = new_figure(len(steps))
    for ax, (side, st) in zip(axes, steps, strict=True):
        meas, ref = run.currents[side], run.setpoints[side]
        t0 = st["t_s"]
        tm = run.seconds(meas.t_ns) - t0
        sel = (tm >= -1e-3) & (tm <= 4e-3)
        ax.plot(tm[sel] * 1e3, meas.y[sel], "o-", ms=3, lw=1, label="measured")
        tr = run.seconds(ref.t_ns) - t0
        selr = (tr >= -3.5e-3) & (tr <= 4e-3)
        tx, ty = tr[selr] * 1e3, ref.y[selr]
        if tx.size:  # hold the last setpoint to the right edge
            tx, ty = np.append(tx, 4.0), np.append(ty, ty[-1])
        ax.step(tx, ty, where="post", color="tab:red", lw=1, label="setpoint (stamp)")
        ax.set(ylabel="current [A]", title=step_title(side, st))
        ax.legend(loc="best", fontsize=8)
    axes[-1].set(xlabel="time since the PI took the new setpoint [ms]")
    return save_figure(fig, path)


def run_figures(run: RunData, out_dir: Path, current_loop: dict[str, Any] | None = None
                ) -> list[Path]:
    """All figures of one run as PNG files in out_dir; returns their paths."""
    out = [tilt_figure(run, out_dir / "tilt.png"),
           heading_figure(run, out_dir / "heading.png"),
           position_figure(run, out_dir / "position.png"),
           path_figure(run, out_dir / "path.png")]
    strip = pose_strip_figure(run, out_dir / "robot_strip.png")  # the robot as a picture
    out += [strip] if strip is not None else []
    for side in ("left", "right"):
        if side in run.currents or side in run.setpoints:
            out.append(current_figure(run, side, out_dir / f"current_{side}.png"))
    if run.voltages:
        supply = (current_loop or {}).get("supply_voltage_v")
        out.append(voltage_figure(run, out_dir / "voltages.png", supply))
    if current_loop:
        p = step_figure(run, current_loop, out_dir / "current_steps.png")
        if p is not None:
            out.append(p)
    return out


def overlay_figures(runs: Sequence[RunData], out_dir: Path) -> list[Path]:
    """Fig. 18-20: position, pitch and yaw of several runs in the same axes."""
    specs = (("compare_position.png", "position X [m]", "Position with different runs",
              lambda tr: tr.X),
             ("compare_pitch.png", "pitch θ [deg]", "Pitch angle with different runs",
              lambda tr: np.degrees(tr.pitch)),
             ("compare_yaw.png", "yaw ψ [deg]", "Yaw angle with different runs",
              lambda tr: np.degrees(tr.yaw)))
    paths = []
    for fname, ylabel, title, get in specs:
        fig, (ax,) = new_figure()
        for n, run in enumerate(runs):
            traj = run.ground_truth if run.ground_truth is not None else run.estimate
            if traj is None:
                continue
            ax.plot(run.seconds(traj.t_ns), get(traj), lw=1.2, color=COLORS[n % len(COLORS)],
                    label=run.info.label)
        if "pitch" in fname:
            _band(ax, PITCH_BAND_DEG, f"±{PITCH_BAND_DEG:g}°")
        ax.set(xlabel="time [s]", ylabel=ylabel, title=title)
        ax.legend(loc="best", fontsize=8)
        paths.append(save_figure(fig, out_dir / fname))
    return paths


def box_figure(panels: Sequence[tuple[str, Mapping[str, Sequence[float]]]], path: Path,
               title: str = "") -> Path:
    """Box plots side by side: per panel (y label, {group: values}), one box per group
    (e.g. per PI design) with every value drawn as a dot over it (Monte Carlo reports)."""
    fig = Figure(figsize=(3.2 * max(len(panels), 1), 3.6), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, max(len(panels), 1), squeeze=False)[0]
    for ax, (ylabel, groups) in zip(axes, panels, strict=False):
        names = list(groups)
        data = [np.asarray(groups[n], dtype=float) for n in names]
        shown = [(n, d) for n, d in zip(names, data, strict=True) if d.size]
        if shown:
            ax.boxplot([d for _, d in shown], tick_labels=[n for n, _ in shown])
            for j, (_, d) in enumerate(shown, start=1):
                jitter = np.linspace(-0.12, 0.12, d.size) if d.size > 1 else np.zeros(1)
                ax.plot(j + jitter, d, ".", ms=3, alpha=0.5, color=COLORS[(j - 1) % len(COLORS)])
        ax.set(ylabel=ylabel)
        ax.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


def histogram_figure(panels: Sequence[tuple[str, dict[str, Sequence[float]], float | None]],
                     path: Path, title: str = "", bins: int = 20) -> Path:
    """Histograms side by side: per panel (x label, {group: values}, a bound to mark or
    None), one outline histogram per group (e.g. per PI design), on shared bins."""
    fig = Figure(figsize=(3.6 * max(len(panels), 1), 3.2), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, max(len(panels), 1), squeeze=False)[0]
    for ax, (xlabel, groups, bound) in zip(axes, panels, strict=False):
        data = {n: np.asarray(v, dtype=float) for n, v in groups.items()}
        data = {n: d[np.isfinite(d)] for n, d in data.items()}
        every = np.concatenate([d for d in data.values() if d.size] or [np.zeros(0)])
        if every.size:
            lo, hi = float(every.min()), float(every.max())
            edges = np.linspace(lo, hi if hi > lo else lo + 1e-9, bins + 1)
            for j, (name, d) in enumerate(data.items()):
                if d.size:
                    ax.hist(d, bins=edges, histtype="step", lw=1.4, label=name,
                            color=COLORS[j % len(COLORS)])
        if bound is not None:
            ax.axvline(bound, color="tab:red", ls="--", lw=1, label="bound")
        ax.set(xlabel=xlabel, ylabel="runs")
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)
