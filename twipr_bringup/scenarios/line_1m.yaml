# The paper's Sec. 5 move: 1 m straight ahead, robust PI, judged by the paper's bar
# (twipr_bringup.metrics.PAPER_BAR: 2 cm by 3.6 s, |pitch| <= 3 deg, |yaw| <= 0.3 deg).
name: line_1m
description: The paper's 1 m line (Sec. 5), robust PI, held to the paper's bar
pi: robust
seeds: [0]
duration: 5.0
goals:
  - {t: 0.0, x: 1.0, y: 0.0, yaw: 0.0}
expect:
  reached: true
  final_error_max: 0.02
  reach_time_max: 3.6
  pitch_max_deg: 3.0
  yaw_max_deg: 0.3
