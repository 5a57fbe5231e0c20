# Monte Carlo over the robot as hardware: `twipr-scenario hardware_mc --runs 50`.
# The paper's 1 m move with each design on twipr_bringup/config/hardware.yaml, its effects
# (the backlash too) drawn from the spreads below (each run's robot differs from the
# controllers' nominal model); the accelerometer offsets differ with each run's noise
# seed. Without --runs: once per design at hardware.yaml's values. Sources of the
# spreads: docs/plant.md.
name: hardware_mc
description: 1 m on hardware.yaml, rotor, gear, battery, driver and IMU filter drawn from their spreads
params: ../config/hardware.yaml
pi: [robust, mo, ga]
seeds: [0]
duration: 5.0
set:  # the nominal motor (paper eq. 16), named so that the spread can scale it
  robot.torque_constant: 0.41202
  robot.armature_resistance: 7.184424168402902
goals:
  - {t: 0.0, x: 1.0, y: 0.0, yaw: 0.0}
spread_seed: 0
spread:
  robot.rotor_inertia: {uniform: [1.0e-7, 1.0e-6]}          # [kg m^2] 24-25 mm can motors
  robot.gear_efficiency: {uniform: [0.6, 0.9]}              # 3-4 spur stages
  robot.coulomb_friction: {uniform: [0.0, 0.03]}            # [N m] at the wheel
  robot.gear_backlash: {uniform: [0.017, 0.052]}            # [rad] 1-3 deg of play
  robot.battery_state_of_charge: {uniform: [0.1, 1.0]}      # any charge above 10 %
  robot.battery_internal_resistance: {uniform: [0.1, 0.4]}  # [ohm] fresh to aged pack
  robot.driver_on_resistance: {uniform: [0.3, 1.0]}         # [ohm] MOSFET bridges
  robot.driver_dead_time: {uniform: [1.0e-7, 1.0e-6]}       # [s]
  robot.torque_constant: {uniform: [0.9, 1.1], relative: true}      # motor tolerance
  robot.armature_resistance: {uniform: [0.9, 1.1], relative: true}  # and temperature
  sensors.gyro_filter_delay: {uniform: [0.98e-3, 2.8e-3]}   # [s] DLPF_CFG 0 ... 2
  sensors.accel_filter_delay: {uniform: [0.0, 3.0e-3]}      # [s] DLPF_CFG 0 ... 2
expect:
  reached: true
  fallen: false
  final_error_max: 0.02
  reach_time_max: 3.6
  pitch_max_deg: 3.0
  yaw_max_deg: 0.3
