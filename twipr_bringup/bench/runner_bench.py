"""twipr-bench's ROS-free runner figures: one run, a Monte Carlo batch, the solve_ivp
baseline (from twipr_bringup.offline.speed).

Design notes: docs/internals.md (twipr_bringup.bench).
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from typing import Any

from twipr_bringup.bench.modes import Mode

__all__ = [
    "batch_rtf_fresh",
    "runner_figures",
]


def batch_rtf_fresh(n_runs: int, duration: float) -> float:
    """`speed.batch_rtf(n_runs, duration)` in a fresh child process: a batch as a
    command line starts it (this process has run rclpy for the graph's figures, so its
    own batch would need a forkserver: twipr_bringup.offline.batch)."""
    code = ("import sys; from twipr_bringup.offline.speed import batch_rtf; "
            f"print(repr(batch_rtf(n_runs={int(n_runs)}, duration={float(duration)!r})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=False, timeout=3600)
    if out.returncode != 0:
        last = out.stderr.strip().splitlines()[-1:] or [""]
        raise RuntimeError(f"batch_rtf exited {out.returncode}: {last[0]}")
    return float(out.stdout.strip().splitlines()[-1])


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
    attempt("rtf_runner_batch", batch_rtf_fresh,
            {"n_runs": mode.batch_runs, "duration": mode.batch_sim})
    det["rtf_runner_batch"]["source"] = "twipr_bringup.offline.speed.batch_rtf"
    det["rtf_runner_batch"]["process"] = "a fresh child process, as a command-line batch"
    attempt("rtf_baseline_solve_ivp", speed.solve_ivp_baseline_rtf,
            {"duration": mode.baseline_sim})
    return figs, det
