"""twipr-bench's ROS-free runner figures: one run, a Monte Carlo batch, the solve_ivp
baseline (from twipr_bringup.offline.speed).

Design notes: docs/internals.md (twipr_bringup.bench).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from twipr_bringup.bench.modes import Mode

__all__ = [
    "runner_figures",
]


def runner_figures(mode: Mode, errors: dict[str, str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ROS-free runner's RTFs (one run, a batch, the solve_ivp baseline); a figure
    that fails is None, with its error in `errors`."""
    from twipr_bringup.offline import speed

    figs: dict[str, Any] = {}
    det: dict[str, Any] = {}

    def attempt(key: str, fn: Callable[..., float], kw: dict[str, Any]) -> None:
        det[key] = {**kw, "source": f"twipr_bringup.offline.speed.{fn.__name__}"}
        try:
            figs[key] = float(fn(**kw))
        except Exception as exc:  # one failed figure must not lose the others
            figs[key] = None
            errors[key] = f"twipr_bringup.offline.speed.{fn.__name__}: {exc!r}"

    attempt("rtf_runner_single", speed.runner_rtf,
            {"duration": mode.runner_sim, "seed": 0, "repeat": mode.runner_repeats})
    attempt("rtf_runner_batch", speed.batch_rtf,
            {"n_runs": mode.batch_runs, "duration": mode.batch_sim})
    attempt("rtf_baseline_solve_ivp", speed.solve_ivp_baseline_rtf,
            {"duration": mode.baseline_sim})
    return figs, det
