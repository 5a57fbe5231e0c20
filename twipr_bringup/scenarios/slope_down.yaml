# 1 m down a 3 deg slope (the floor falls along +X). Without integral action
# (lqr.integral_weight: 0, the paper's LQR) the robot ends about 4.1 cm short; integral action
# takes it within 2 cm. The pitch metric is the plant's theta, from the floor normal.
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
