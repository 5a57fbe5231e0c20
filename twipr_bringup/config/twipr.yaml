# TWIPR parameters: one file for the ROS graph (--ros-args --params-file) and the
# ROS-free runner (twipr-simulate --params). SI units. Values under /** apply to every node.
/**:
  ros__parameters:
    seed: 0                     # master seed of every noise source (run is reproducible)

    # --- twipr_sim: robot (paper Sec. 4.2, eq. 16) ----------------------------------
    robot:
      body_mass: 0.5            # M  pendulum body [kg]
      wheel_mass: 0.04          # m  one wheel [kg]
      com_height: 0.08          # l  axle to body centre of mass [m]
      track_width: 0.16         # d  distance between the wheels [m]
      wheel_radius: 0.033       # r  [m]
      gravity: 9.81             # g  [m/s^2]
      viscous_friction: 0.005   # C  per wheel axle, on the wheel-to-body speed [N m s/rad]
      torque_constant: 0.41202  # K_m at the wheel (= back-EMF constant) [N m/A]
      armature_resistance: 7.184424168402902     # R = 1/0.13919 (eq. 16) [ohm]
      armature_inductance: 0.000883684172713557  # L = 1.23e-4 * R (eq. 16) [H]
      supply_voltage: 11.1      # three 3.7 V cells; motor voltages are clipped to +-this [V]
      payload_mass: 0.0         # optional point mass on the body axis [kg]
      payload_height: 0.0       # its height above the axle [m]
      floor_slope: 0.0          # floor rises by this angle along odom +X [rad]
      # current loops' sensing + computation delay [samples of Ts = 0.25 ms]: the voltage
      # computed from the INA219 sample of t_k takes over at t_k + delay*Ts. 0.5 (125 us)
      # fits the paper's Table 2 test column; 0 = the ideal loop; >= 1 lets the graph
      # pipeline (docs/current_loop.md)
      current_loop_delay_samples: 0.5
      # true: each wheel's delay derived from the driver's timing instead (INA219
      # conversion and reads, compute, PWM update: robot.ina219_conversion_time, ...;
      # hardware.yaml, docs/current_loop.md); false here, the fitted delay above
      current_loop_delay_derived: false
      # the robot as hardware (rotor inertia, gear losses, battery, PWM driver; and the
      # IMU's filter delay under sensors): every effect off here, the paper's ideal robot.
      # twipr_bringup/config/hardware.yaml turns them on (docs/plant.md)

    # --- the controllers' model of the robot (twipr_sim.model, docs/robustness.md) -------
    # `robot` above is the simulated truth. The LQR, the reference, the current-PI designs
    # and the estimator are built from the `model` section, which has robot's physical
    # fields with the same defaults (the paper's robot). Name a value here to change
    # what the controllers assume; a value in `robot` only is unknown to them, e.g.
    #   robot: {payload_mass: 0.25, payload_height: 0.12}   # an unknown payload
    #   model: {payload_mass: 0.25, payload_height: 0.12}   # ... made known to the designs
    # model.current_loop_delay_samples: -1 (default) = design for the driver's delay above.

    # --- twipr_sim: sensors (paper Sec. 2.2) ------------------------------------------
    sensors:
      imu_rate: 400.0           # MPU6050 output rate; white-noise bandwidth = rate/2 [Hz]
      imu_height: 0.10          # IMU on the body axis, above the axle [m]
      gyro_noise_density: 8.726646259971648e-05  # 0.005 deg/s/sqrt(Hz) [rad/s/sqrt(Hz)]
      gyro_bias_std: 0.01       # initial gyro bias, std per axis [rad/s]
      gyro_bias_walk: 1.0e-4    # gyro bias random walk [rad/s/sqrt(s)]
      gyro_sensitivity: 131.0   # +-250 deg/s range [LSB/(deg/s)]
      accel_noise_density: 0.00392266  # 400 ug/sqrt(Hz) [m/s^2/sqrt(Hz)]
      accel_bias_std: 0.02      # accelerometer bias, std per axis [m/s^2]
      accel_sensitivity: 16384.0  # +-2 g range [LSB/g]
      encoder_counts_per_rev: 1768  # 13 pulses x4 quadrature x34 gear
      current_lsb: 1.0e-4       # INA219: 10 uV shunt LSB on 0.1 ohm [A]
      current_noise_std: 1.0e-3 # INA219 noise per sample [A]
      current_range: 3.2        # INA219 full scale, 320 mV on 0.1 ohm [A]
      noise_enabled: true       # false: no noise, no biases (quantisation stays)

    # --- twipr_sim: integrator ----------------------------------------------------------
    sim:
      integrator: lawson_rk4    # lawson_rk4 (exact electrical pole) or rk4
      substeps: 2               # integrator steps per plant step (2: current error < 0.1 mA)
      initial_pitch: 0.0        # lean from upright against gravity at t = 0 [rad]
      initial_yaw: 0.0          # psi(0) [rad]

    # --- twipr_estimation: Kalman tilt filter and odometry ----------------------------
    estimation:
      q_angle: 1.0e-9           # Kalman Q_k[0,0]: pitch process noise per 2.5 ms step [rad^2]
      q_bias: 1.0e-9            # Kalman Q_k[1,1]: gyro-bias random walk per step [(rad/s)^2]
      r_angle: 1.0e-3           # Kalman R_k: variance of the lag-matched, acceleration-corrected tilt [rad^2]
      theta0: 0.0               # prior pitch [rad] (unless init_from_accel)
      bias0: 0.0                # prior gyro bias [rad/s]
      p0_angle: 1.0e-4          # prior variance of the pitch [rad^2]
      p0_bias: 1.0e-4           # prior variance of the bias [(rad/s)^2]
      speed_tau: 0.0            # low-pass time constant on encoder speeds [s] (0 = raw difference)
      accel_comp_hz: 3.0        # encoder-acceleration bandwidth correcting the accel tilt [Hz] (0 = off)
      init_from_accel: true     # start the filter at the first accelerometer angle
      yaw_gyro: true            # ψ̇, ψ from the gyro z axis (ω_z/cos θ̂) fused with the encoder heading (false = encoder differences)
      yaw_q_angle: 1.0e-10      # yaw Kalman: heading process noise per step [rad^2]
      yaw_q_bias: 1.0e-13       # yaw Kalman: gyro z-bias random walk per step [(rad/s)^2]
      yaw_r_angle: 1.0e-6       # yaw Kalman: variance of the encoder heading [rad^2]
      yaw_p0_bias: 1.0e-4       # yaw Kalman: prior z-bias variance [(rad/s)^2]
      speed_accel_hz: 2.0       # crossover of the accelerometer/encoder complementary ẋ filter [Hz] (0 = encoder speed only)

    # --- twipr_control: current PI loops (paper Sec. 3) -------------------------------
    current_pi:
      design: robust            # robust (discrete pole-cancelling PI) | mo | ga (paper's 0.064 + 9936/s)
      settling_time: 0.001      # robust PI target 2 % settling time T_a% (eq. 21) [s]
      band: 0.02                # settling band of that target (0.02 = 2 %)
      robust_method: delay      # delay (designed for robot.current_loop_delay_samples) | cancel (zero-delay design) | backward_euler (paper's continuous gains)

    # --- twipr_control: LQR and reference generator (paper Sec. 4) --------------------
    lqr:
      # diag Q on [x, θ, ψ, ẋ, θ̇, ψ̇]: eq. (30) with Q_ψ = 20 (eq. 30 prints 2, a misprint:
      # only 20 reproduces the yaw gain ±3.16 of eq. 32; see docs/lqr_reference.md)
      q: [4.0, 3.0, 20.0, 3.5, 0.001, 0.9]
      r: [1.0, 1.0]               # diag R on [i_L, i_R] (eq. 31) [1/A^2]
      current_limit: 1.5          # current setpoint clip per motor [A]
      # integral action (beyond the paper, docs/robustness.md): weight on xi = int(x - x_ref) dt
      # in the augmented LQR (0 = the paper's LQR); 4 = Q_x, giving k_xi = -1.414 A/(m s)
      integral_weight: 4.0        # [1/(m^2 s^2)]
      integral_limit: 0.3         # anti-windup: largest |k_xi xi| per motor [A]
    reference:
      max_pitch: 0.0453786        # |pitch reference| bound [rad] (2.6°: 3° minus margin for noise)
      ramp_time: 0.2              # smoothstep time of each acceleration ramp [s]
      max_speed: 1.0              # cruise speed cap [m/s] (the voltage envelope binds first)
      voltage_margin: 0.38        # share of the supply every plan leaves to the feedback
      min_speed: 0.05             # slowest cruise speed the envelope may impose [m/s]
      max_yaw_rate: 2.0           # [rad/s]
      max_yaw_accel: 4.0          # [rad/s^2]
      max_feedforward_current: 0.75  # per motor, leaves room for the LQR feedback [A]
      min_distance: 0.005         # closer goals are a pure rotation [m]
      min_turn: 0.0034907         # smaller turns are skipped [rad] (0.2°)
      cross_track_gain: 1.0       # yaw correction per lateral error at full speed [rad/m]

# --- node graph: per-node parameters (clock_mode, wait_for_goal, expected_nodes, side, ...)
# have their defaults in the node classes and are listed in docs/nodes.md. Do not add a
# section named after a node here for them: rcl lets a node-name section win over
# `-p name:=value` on the command line, so bringup could no longer override them.
