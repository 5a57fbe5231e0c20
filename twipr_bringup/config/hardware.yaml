# The robot as hardware: the paper's real robot as it most likely is (docs/plant.md,
# "The robot as hardware"). Use it like any params file:
#   ./run twipr-simulate --params twipr_bringup/config/hardware.yaml
#   ./run twipr-compare designs_1m --beside twipr_bringup/config/hardware.yaml
# It names only what differs from twipr.yaml (the paper's ideal robot, every effect off):
# the controllers keep the paper's nominal model (the `model` section is not touched),
# so every effect here is unknown to them. Switch one off alone with --set, e.g.
#   --set robot.gear_backlash=0   --set robot.battery_cells=0   --set sensors.gyro_filter_delay=0
#   --set robot.floor_friction=0   (the wheels roll without slip)
#   --set robot.current_loop_delay_derived=false   (the fitted 0.5-sample delay instead)
# Each default's source is in docs/plant.md (a datasheet, the paper, or a stated estimate).
/**:
  ros__parameters:
    robot:
      rotor_inertia: 3.0e-7        # [kg m^2] motor side; n^2 J = 3.5e-4 per wheel (estimate)
      gear_ratio: 34.0             # 1768 counts = 13 x 4 x 34 (paper Sec. 2.2)
      gear_efficiency: 0.75        # three spur stages at about 0.9 each (estimate)
      coulomb_friction: 0.01       # [N m] at the wheel, 24 mA of K_m (estimate)
      friction_smoothing_speed: 0.1  # [rad/s]
      gear_backlash: 0.035         # [rad] 2 deg of play at the wheel: small spur gearmotors
                                   # have 1-3 deg at the output shaft (estimate)
      floor_friction: 0.8          # rubber tyre on a hard indoor floor: mu about 0.6-0.9
                                   # (order-of-magnitude estimate; static = kinetic)
      battery_cells: 3             # "three batteries" of 3.7 V (paper Sec. 2.2)
      battery_state_of_charge: 0.5 # half charged: 3 x 3.73 V open-circuit
      battery_internal_resistance: 0.2  # [ohm] 3 x 50 mOhm 18650 cells + holder, wiring
      pwm_levels: 1000             # 0.1 % duty steps (firmware-typical; STM32F411 timer)
      pwm_frequency: 20000.0       # [Hz] above hearing (estimate)
      driver_dead_time: 3.0e-7     # [s] integrated MOSFET bridge (TB6612FNG class)
      driver_on_resistance: 0.5    # [ohm] upper + lower switch (TB6612FNG typ.)
      # the current loop's delay derived per wheel from the driver's timing (replaces the
      # fitted current_loop_delay_samples): left 0.58, right 0.892 samples of 0.25 ms
      current_loop_delay_derived: true
      ina219_conversion_time: 84.0e-6  # [s] 9 bit, the only resolution whose conversion
                                       # and two reads fit the 250 us period (datasheet)
      ina219_read_time: 73.0e-6    # [s] one register read at 400 kHz I2C (estimate)
      controller_compute_time: 5.0e-6  # [s] one PI and duty write, STM32F411 (estimate)
    sensors:
      gyro_filter_delay: 1.9e-3    # MPU6050 DLPF_CFG = 1 (188 Hz), register map Reg. 26
      accel_filter_delay: 2.0e-3   # MPU6050 DLPF_CFG = 1 (184 Hz)
      accel_bias_std: 0.163        # [m/s^2] datasheet zero-g tolerance +-50 mg as 3 sigma,
                                   # no calibration step (gyro: the default, calibrated)
