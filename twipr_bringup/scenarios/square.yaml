# A 0.5 m square: four goals, each sent when the previous move is done (turn, drive,
# turn per goal), ending back at the start facing -Y.
name: square
description: A 0.5 m square path, four goals
pi: robust
seeds: [0]
duration: 20.0
goals:
  - {t: 0.0,  x: 0.5, y: 0.0, yaw_deg: 0}
  - {t: 4.0,  x: 0.5, y: 0.5, yaw_deg: 90}
  - {t: 9.0,  x: 0.0, y: 0.5, yaw_deg: 180}
  - {t: 14.0, x: 0.0, y: 0.0, yaw_deg: 270}
expect:
  reached: true
  fallen: false
  final_error_max: 0.02
  pitch_max_deg: 3.0
