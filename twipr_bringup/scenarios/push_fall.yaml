# A push far beyond what 1.5 A per motor can catch (20 N for 0.3 s) while the robot
# stands at its 1 m goal: it must be reported fallen (|pitch| past 45 deg).
name: push_fall
description: 1 m, then a 20 N x 0.3 s push at rest; the robot falls
pi: robust
seeds: [0]
duration: 6.0
goals:
  - {t: 0.0, x: 1.0, y: 0.0, yaw: 0.0}
pushes:
  - {t: 4.0, force: 20.0, duration: 0.3}
expect:
  fallen: true
