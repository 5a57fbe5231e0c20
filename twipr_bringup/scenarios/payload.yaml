# A 0.25 kg payload 12 cm above the axle, in `robot` (the simulated truth) only: the
# LQR, the reference and the PIs design from the `model` section (the paper's robot), so
# they do not know it. (Without a separate model section they would, and would design
# for it.) The payload sits on the body axis, so upright stays the balance point and the
# expectation holds either way (docs/scenarios.md).
name: payload
description: 1 m with an unknown 0.25 kg payload at 12 cm
pi: robust
seeds: [0]
duration: 6.0
set:
  robot.payload_mass: 0.25
  robot.payload_height: 0.12
goals:
  - {t: 0.0, x: 1.0, y: 0.0, yaw: 0.0}
expect:
  reached: true
  fallen: false
  final_error_max: 0.02
  pitch_max_deg: 3.5
