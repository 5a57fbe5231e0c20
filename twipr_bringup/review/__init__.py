"""Review of recorded runs.

- `data`: `RunData`, the arrays of a bag (`load_run`).
- `current_loop`: setpoint steps, overshoot and T2 %, saturation.
- `report`: `Review` of one run (`review_bag`), text and HTML reports.
- `figures`: the paper-style PNG figures.
- `cli`: `twipr-review`.
"""

from twipr_bringup.review.current_loop import StepResponse, step_response
from twipr_bringup.review.data import ReviewError, RunData, load_run
from twipr_bringup.review.report import Review, review_bag

__all__ = ["Review", "ReviewError", "RunData", "StepResponse", "load_run", "review_bag",
           "step_response"]
