# Parameters of the mh5_sim node (ros2 run cnn_ibvs_ros mh5_sim --ros-args --params-file config/mh5_sim.yaml).
/**/mh5_sim:  # any namespace
  ros__parameters:
    camera_rate: 30.0          # Hz of wall time: one camera frame and one physics chunk per tick
    command_timeout: 0.05      # s (sim time) after a cmd_twist's arrival the arm halts (<= 3 camera periods)
    base_frame: base_link      # frame of cmd_twist, ground_truth/camera_pose and ~/teleport
    random_rz_deg: 30.0        # |Rz| bound of ~/teleport_random
    # read at start-up only:
    width: 480                 # px
    height: 360                # px
    fovy_deg: 45.0             # vertical field of view (deg); horizontal 57.8 deg at 480x360
    block_xy_yaw: [0.40, 0.0, 0.0]                   # block centre x, y (m), yaw (rad)
    home_joints_deg: [0.0, 5.0, -24.0, 0.0, -61.0, 0.0]
    workspace_min: [0.32, -0.09, 0.28]               # camera optical centre box (m, base_link)
    workspace_max: [0.48, 0.09, 0.50]
    max_linear_speed: 0.25     # m/s per axis, commands are clamped
    max_angular_speed: 1.5     # rad/s
    seed: 0                    # seed of ~/teleport_random
    msaa_samples: 4            # camera anti-aliasing, samples per pixel (0 = off, 2, 4, 8)
    publish_robot_description: true   # the URDF on robot_description, latched (docs/tf_and_description.md)
    publish_tf: true           # the arm on /tf, /tf_static; false when robot_state_publisher runs instead
    part_truth_frame: part_truth      # TF frame of the part's true pose; '' = not published
