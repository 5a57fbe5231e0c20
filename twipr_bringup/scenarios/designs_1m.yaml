# The 1 m line with each current-PI design of Table 2 (robust, MO, GA) and two noise seeds.
# twipr-compare runs the same comparison with figures and the Table 2 columns.
name: designs_1m
description: The 1 m line with the robust, MO and GA current PIs (Sec. 5.2)
pi: [robust, mo, ga]
seeds: [0, 1]
duration: 5.0
goals:
  - {t: 0.0, x: 1.0, y: 0.0, yaw: 0.0}
expect:
  reached: true
  final_error_max: 0.02
  reach_time_max: 3.6
  pitch_max_deg: 3.0
  yaw_max_deg: 0.3
