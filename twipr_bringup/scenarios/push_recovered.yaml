# A small push on the body (1.5 N forward for 0.1 s) while the robot stands at its 1 m
# goal: it must recover and end within 2 cm (ClosedLoop.run(pushes=...), /disturbance).
name: push_recovered
description: 1 m, then a 1.5 N x 0.1 s push at rest; recovers within 2 cm
pi: robust
seeds: [0]
duration: 8.0
goals:
  - {t: 0.0, x: 1.0, y: 0.0, yaw: 0.0}
pushes:
  - {t: 4.5, force: 1.5, duration: 0.1}
expect:
  reached: true
  fallen: false
  final_error_max: 0.02
