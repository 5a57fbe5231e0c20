# TWIPR parameters: one file for the ROS graph (--ros-args --params-file) and the
# ROS-free runner (twipr-simulate --params). SI units. Values under /** apply to every node.
/**:
  ros__parameters:
    seed: 0                     # master seed of every noise source (run is reproducible)

    # --- twipr_sim: robot (paper Sec. 4.2, eq. 16) ----------------------------------
    robot: {}

    # --- twipr_sim: sensors (paper Sec. 2.2) ------------------------------------------
    sensors: {}

    # --- twipr_sim: integrator ----------------------------------------------------------
    sim: {}

    # --- twipr_estimation: Kalman tilt filter and odometry ----------------------------
    estimation: {}

    # --- twipr_control: current PI loops (paper Sec. 3) -------------------------------
    current_pi: {}

    # --- twipr_control: LQR and reference generator (paper Sec. 4) --------------------
    lqr: {}
    reference: {}
