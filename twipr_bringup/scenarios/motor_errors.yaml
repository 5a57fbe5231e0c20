# The simulated motors off the paper's values by 10-15 %, left and right differently
# (robot.*_motor_*_scale: the simulated truth). The controllers keep designing from the
# nominal motor (the `model` section), so this is a mismatch test. Expectation: 2 cm.
name: motor_errors
description: 1 m with R +12 %/+15 % and K_m -12 %/-10 % (left/right), unknown to the controllers
pi: robust
seeds: [0]
duration: 6.0
set:
  robot.left_motor_resistance_scale: 1.12
  robot.right_motor_resistance_scale: 1.15
  robot.left_torque_constant_scale: 0.88
  robot.right_torque_constant_scale: 0.90
goals:
  - {t: 0.0, x: 1.0, y: 0.0, yaw: 0.0}
expect:
  reached: true
  fallen: false
  final_error_max: 0.02
  pitch_max_deg: 3.5
