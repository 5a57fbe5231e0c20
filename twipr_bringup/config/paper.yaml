# The paper's controller as printed (Control of Two-Wheeled Inverted Pendulum Robot Using
# Robust PI and LQR Controllers): the same simulated robot as twipr.yaml, the paper's design
# on it. Use it like any params file:
#   ./run demo --params twipr_bringup/config/paper.yaml
#   ./run twipr-simulate --params twipr_bringup/config/paper.yaml
#   ./run twipr-design --params twipr_bringup/config/paper.yaml     (eq. 32 is what runs)
# It names only what differs from the project's default (twipr.yaml = the schema's
# defaults, docs/parameters.md); every other value is the default.
#
# Where the paper is silent, this file makes a choice and says so:
# - the current loop's delay: the paper's test column shows one; the simulated driver keeps
#   the default robot.current_loop_delay_samples (0.5), which the paper's gains do not know;
# - the trajectory: the paper gives no reference generator, so the project's one runs (the
#   same smoothed bang-bang within the pitch limit and the motors' voltage envelope);
# - the discretisation of the robust PI: the paper prints continuous gains (kp = 3.457,
#   Ti = T, eq. 19-21); a microcontroller runs them as written, by backward Euler
#   (robust_method: backward_euler); docs/current_loop.md shows what that costs;
# - the Kalman filter's measurement variance: the paper gives none; 1e-2 rad^2 fits the raw
#   accelerometer angle's error during a move (about 2 deg) without the correction.
/**:
  ros__parameters:
    current_pi:
      robust_method: backward_euler   # the printed continuous gains, not a redesign for the delay
    lqr:
      # eq. (32): the paper's LQR, no integral action (Q of eq. 30 with Q_psi = 20, as the
      # default: eq. 30 prints 2, a misprint; only 20 gives eq. 32's yaw gain +-3.16)
      q: [4.0, 3.0, 20.0, 3.5, 0.001, 0.9]
      integral_weight: 0.0
    estimation:
      # eq. 7-12: the angle/gyro-bias Kalman filter on the accelerometer tilt as measured
      accel_comp_hz: 0.0      # no encoder-acceleration correction of the accelerometer tilt
      r_angle: 1.0e-2         # the raw tilt's error during a move (about 2 deg)
      yaw_gyro: false         # yaw from the encoder difference, as the paper
      speed_accel_hz: 0.0     # x_dot from the encoders only
