# Monte Carlo over the robot: `twipr-scenario monte_carlo_1m --runs 50`.
# Without --runs it runs once per design at the nominal values (seed 0).
# Draws: uniform: [low, high], normal: [mean, std]; relative: true multiplies the
# nominal value. Run i of each design uses noise seed 0 + i and draw i (the same draws for
# every design). The pitch bound is the pitch from gravity (the lean from upright): the
# paper's 3 deg is for the nominal robot on a flat floor; with up to 0.25 kg of unknown
# payload, weaker motors and a floor of +-1 deg the lean that accelerates the robot grows,
# so the sweep's bound is 4.5 deg (200 runs: worst 3.87 deg, final error at most 1.9 cm).
name: monte_carlo_1m
description: 1 m under spreads of mass, payload, friction, motor constants, noise, slope
pi: [robust, mo, ga]
seeds: [0]
duration: 5.0
set:
  robot.payload_height: 0.12
goals:
  - {t: 0.0, x: 1.0, y: 0.0, yaw: 0.0}
spread_seed: 0
spread:
  robot.body_mass: {normal: [1.0, 0.05], relative: true}
  robot.payload_mass: {uniform: [0.0, 0.25]}
  robot.viscous_friction: {uniform: [0.5, 1.5], relative: true}
  robot.torque_constant: {uniform: [0.9, 1.1], relative: true}
  robot.armature_resistance: {uniform: [0.9, 1.1], relative: true}
  sensors.gyro_noise_density: {uniform: [0.5, 2.0], relative: true}
  sensors.current_noise_std: {uniform: [0.5, 2.0], relative: true}
  robot.floor_slope: {uniform: [-0.017453, 0.017453]}   # +-1 deg [rad]
expect:
  reached: true
  fallen: false
  final_error_max: 0.02
  pitch_max_deg: 4.5
