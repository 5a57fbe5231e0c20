"""The robot as a picture: a side view of its true pose at key instants (PNG, Agg).

Along the path coordinate (the paper's x, ∫ẋ dt from the ground truth) the robot is
drawn to scale, with the URDF's shapes (twipr_sim.urdf): wheel on the floor, body box
pitched about the axle. The instants are the start, the largest forward and backward
lean, the arrival at each goal (within the paper's tolerance) and the end, each
labelled with its time and pitch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from twipr_bringup.metrics import PAPER_BAR
from twipr_bringup.viz.robot import params_of_run
from twipr_sim.params import RobotParams
from twipr_sim.urdf import body_shape

if TYPE_CHECKING:
    from twipr_bringup.review.data import RunData

__all__ = ["arrivals", "key_instants", "path_coordinate", "pose_strip_figure"]

MIN_GAP = 0.15  # [s] instants closer than this are drawn once


def path_coordinate(X: np.ndarray, Y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """The distance driven along the heading, x = ∫ (cos ψ dX + sin ψ dY) [m]."""
    dx = np.cos(yaw[1:]) * np.diff(X) + np.sin(yaw[1:]) * np.diff(Y)
    return np.concatenate(([0.0], np.cumsum(dx)))


def key_instants(t: np.ndarray, x: np.ndarray, pitch: np.ndarray,
                 arrivals: Sequence[float] = (), min_dx: float = 0.0) -> list[int]:
    """Indices of the start, the largest lean either way, the arrivals [s] and the end,
    in time order; one within MIN_GAP [s] or `min_dx` [m] of one kept is left out (the
    drawings would overlap)."""
    picks = [0, int(np.argmax(pitch)), int(np.argmin(pitch)), t.size - 1]
    picks += [int(np.searchsorted(t, a)) for a in arrivals if t[0] <= a <= t[-1]]
    out: list[int] = []
    for i in sorted(set(min(p, t.size - 1) for p in picks)):
        if all(t[i] - t[j] >= MIN_GAP and abs(x[i] - x[j]) >= min_dx for j in out):
            out.append(i)
    return out


def arrivals(run: RunData) -> list[float]:
    """When the true position first came within the paper's tolerance of each goal,
    after the goal was given [s, review time]."""
    gt = run.ground_truth
    assert gt is not None  # pose_strip_figure draws only a run with ground truth
    out = []
    for g in run.goals:
        near = (np.hypot(gt.X - g.X, gt.Y - g.Y) <= PAPER_BAR.position_tol_m) \
            & (gt.t_ns >= g.arrival_ns)
        if near.any():
            out.append(float(run.seconds(gt.t_ns[int(np.argmax(near))])))
    return out


def _draw(ax: Any, robot: RobotParams, x: float, pitch: float, color: Any) -> None:
    body = body_shape(robot)
    r = robot.r
    c, s = math.cos(pitch), math.sin(pitch)
    half = 0.5 * body.depth
    lo, hi = body.center_z - 0.5 * body.height, body.center_z + 0.5 * body.height
    # body corners in the body frame (forward u, up w), pitched about the axle
    corners = [(u, w) for u, w in ((-half, lo), (half, lo), (half, hi), (-half, hi))]
    ax.add_patch(Polygon([(x + u * c + w * s, r - u * s + w * c) for u, w in corners],
                         closed=True, facecolor=color, edgecolor="black", alpha=0.55, lw=0.8))
    ax.add_patch(Circle((x, r), r, facecolor="0.2", edgecolor="black", lw=0.8))


def pose_strip_figure(run: RunData, path: Path) -> Path | None:
    """The side-view strip of the true pose; None without ground truth."""
    gt = run.ground_truth
    if gt is None or gt.t_ns.size < 2:
        return None
    robot = params_of_run(run.info.run).robot
    t = run.seconds(gt.t_ns)
    x = path_coordinate(gt.X, gt.Y, gt.yaw)
    width = body_shape(robot).depth + 2.0 * robot.r  # of one drawing [m]
    picks = key_instants(t, x, gt.pitch, arrivals(run), min_dx=width)
    fig = Figure(figsize=(7.0, 2.8), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    cmap = _cmap(len(picks))
    height = 2.0 * body_shape(robot).height
    for k, i in enumerate(picks):
        _draw(ax, robot, float(x[i]), float(gt.pitch[i]), cmap[k])
        ax.annotate(f"{t[i]:.2f} s\n{math.degrees(gt.pitch[i]):+.1f}°", (float(x[i]), height),
                    ha="center", va="bottom", fontsize=7)
    span = float(np.max(x) - np.min(x))
    pad = max(0.1 * span, 2.0 * robot.r + body_shape(robot).depth)
    ax.axhline(0.0, color="0.4", lw=1)
    ax.set_xlim(float(np.min(x)) - pad, float(np.max(x)) + pad)
    ax.set_ylim(-0.02, 1.45 * height)
    ax.set_aspect("equal")
    ax.set(xlabel="distance along the path x [m]", ylabel="height [m]")
    ax.set_title(f"The robot at key instants (true pose, to scale) — {run.info.label}",
                 fontsize=9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, format="png")
    return path


def _cmap(n: int) -> list[Any]:
    from matplotlib import colormaps

    viridis = colormaps["viridis"]
    return [viridis(0.15 + 0.7 * k / max(n - 1, 1)) for k in range(n)]
