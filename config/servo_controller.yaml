# Parameters of the servo_controller node (cnn_ibvs_ros.nodes.servo_controller_node).
# Vectors are ordered [x, y, z, rz]; lengths in m, angles in rad, write floats (10.0, not 10).
# Every value is bounded (see docs/safety.md); a value out of bounds is refused with the reason.
/**/servo_controller:  # any namespace
  ros__parameters:
    # P gains lambda in 1/s: v = -gain * e.  Chosen by measurement with `cnn_ibvs demo` (README):
    # per-frame gain gain/30 = 0.33 at 30 Hz estimates.  Bounded by 0.5 * estimate_rate.
    gains: [10.0, 10.0, 10.0, 10.0]
    # Per-axis speed limits, m/s for x, y, z and rad/s for rz; each axis is clamped on its own.
    # At most the simulator's clamps (0.25 m/s, 1.5 rad/s).
    max_speed: [0.17, 0.17, 0.17, 1.5]
    # Limit on the norm of (vx, vy, vz), m/s (<= 0.433): above it the three are scaled down
    # together, the direction kept.  0.17 m/s in any direction bounds the travel after a node
    # dies to 9-14 mm (50 ms of command_timeout + the command in flight; docs/safety.md).
    max_linear_speed: 0.17
    # Convergence: every |e| under these (0.5 mm, 0.5 mm, 0.5 mm, 0.2 deg) for converge_cycles
    # consecutive estimates, or (converge_on_mean) their mean, where the estimates' variances
    # resolve the tolerances in a mean of converge_cycles and the errors scatter as those
    # variances allow (not while the arm still moves); left again only when some |e| (of the
    # mean) exceeds hysteresis * tolerance.
    tolerances: [0.0005, 0.0005, 0.0005, 0.0034906585039886592]
    converge_cycles: 5
    converge_on_mean: true
    hysteresis: 2.0
    # An estimate older than this (s of node time; of wall time once /clock stops) is lost: after
    # motion a latched fault (one zero twist) until ~/enable.  Between 2 / estimate_rate and 1 s.
    input_timeout: 0.3
    estimate_rate: 30.0        # Hz the estimates come at: bounds gains and input_timeout
    # Trust gate: the largest change between trusted estimates beyond the commanded motion
    # (5 mm, 5 mm, 5 mm, 3 deg), and the poses the estimator was trained on (part frame).
    jump_tolerance: [0.005, 0.005, 0.005, 0.05235987755982988]
    trusted_min: [-0.06, -0.06, 0.20, -3.141592653589793]
    trusted_max: [0.06, 0.06, 0.45, 3.141592653589793]
    reference_frame: part      # frame of estimates and goal ('' = any, as long as they agree)
    # camera_optical_frame (any reference frame), or base_link with base_link estimates.
    command_frame: camera_optical_frame
    delay_compensation: true   # predict the pose forward from the image stamp
    # After a refused jump, this many agreeing estimates of the still arm become the new reference
    # (0 = never: use 0 with an estimator that cannot mark garbage invalid, e.g. base-frame models);
    # never where the jump is beyond 4 sigmas of both estimates' variances (docs/safety.md).
    reanchor_after: 3
    # The robot's command watchdog: a command moves the arm until the next or for this long
    # (mh5_sim's command_timeout; MoveIt Servo's incoming_command_timeout: set it to the robot's).
    # The delay predictor and the trust gate count the commanded motion up to there (0: the robot
    # holds a command until the next).
    command_timeout: 0.05
    watchdog_rate: 20.0        # Hz of wall time (>= 2 / input_timeout)
    hardware_id: mh5           # hardware_id of the diagnostics status
    # false: the arm moves only after `ros2 service call /servo_controller/enable std_srvs/srv/SetBool "{data: true}"`.
    start_enabled: false
    # SCHED_FIFO priority of the node's threads under ros2 run (0 = normal scheduling); without
    # permission (rtprio limit or CAP_SYS_NICE, docs/safety.md) a warning and normal scheduling.
    thread_priority: 50
