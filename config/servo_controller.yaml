# Parameters of the servo_controller node (cnn_ibvs_ros.servo_controller_node).
# Vectors are ordered [x, y, z, rz]; lengths in m, angles in rad, write floats (10.0, not 10).
/**/servo_controller:  # any namespace
  ros__parameters:
    # P gains lambda in 1/s: v = -gain * e.  Chosen by measurement with `cnn_ibvs demo` (README):
    # per-frame gain gain/30 = 0.33 at 30 Hz estimates.  On a slower loop (estimates at f Hz or a
    # frame of extra latency) keep gain <= 0.25 * f for no overshoot.
    gains: [10.0, 10.0, 10.0, 10.0]
    # Per-axis speed limits, m/s for x, y, z and rad/s for rz; each axis is clamped on its own.
    # The simulator's own clamps; lower them for a real arm near parts (and in MoveIt Servo).
    max_speed: [0.25, 0.25, 0.25, 1.5]
    # Convergence: every |e| under these (0.5 mm, 0.5 mm, 0.5 mm, 0.2 deg) for converge_cycles
    # consecutive estimates; left again only when some |e| exceeds hysteresis * tolerance.
    tolerances: [0.0005, 0.0005, 0.0005, 0.0034906585039886592]
    converge_cycles: 5
    hysteresis: 2.0
    # A current estimate older than this (s) is stale: one zero twist, state stale_input.
    input_timeout: 0.3
    watchdog_rate: 20.0
    frame_id: base_link
    # false: the arm moves only after `ros2 service call /servo_controller/enable std_srvs/srv/SetBool "{data: true}"`.
    start_enabled: false
