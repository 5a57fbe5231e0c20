# 1 m down a 3 deg slope (the floor falls along +X). Without integral action
# (lqr.integral_weight: 0, the paper's LQR) the robot ends about 4.1 cm short; integral action
# takes it within 2 cm. The robot starts upright against gravity (not perpendicular to
# the floor), and pitch_max_deg bounds the lean from gravity (measured: 4.06 deg down,
# 5.02 deg up).
name: slope_down
description: 1 m down a 3 deg slope, must end within 2 cm
pi: robust
seeds: [0]
duration: 8.0
set:
  robot.floor_slope: -0.05235987755982988  # -3 deg [rad]
goals:
  - {t: 0.0, x: 1.0, y: 0.0, yaw: 0.0}
expect:
  reached: true
  fallen: false
  final_error_max: 0.02
  pitch_max_deg: 6.0     # |pitch from gravity| [deg]
