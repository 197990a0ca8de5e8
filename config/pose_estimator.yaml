# Parameters of the pose_estimator node (ros2 run cnn_ibvs_ros pose_estimator --ros-args
# --params-file config/pose_estimator.yaml).  model_path, device, torch_threads, opencv_threads
# and thread_priority are read once at start-up; goal_image_path can be changed at run time
# (ros2 param set).  The estimates' frame_id is the model's reference frame: 'part'
# (part-relative models) or 'base_link'.
/**/pose_estimator:  # any namespace
  ros__parameters:
    model_path: ''          # checkpoint (.pt); '' = the shipped model cnn_ibvs_ros/learning/models/default.pt
    crop_model_path: ''     # the crop stage (a second CNN on a full-resolution crop around the part,
                            # refining the CNN's pose and deciding validity; methods cnn and
                            # cnn_aligned): '' = the shipped models/crop.pt, 'none' = off
    device: auto            # auto | cpu | cuda | cuda:N  (auto = cuda when available)
    torch_threads: 1        # CPU threads for torch on the worker (0 = torch's default: all cores).
                            # 1 is as fast for this small network and leaves the other cores to the
                            # camera driver / simulator; more threads add latency spikes on a busy CPU.
    opencv_threads: 1       # OpenCV's thread pool, the whole node (1 = every call on its caller's
                            # thread; 0 = OpenCV's default: one per core).  The pool's threads take the
                            # SCHED_FIFO priority of the thread that starts them, so with more than one
                            # the searches at normal priority ran partly at real-time priority
    thread_priority: 50     # SCHED_FIFO priority of the node's threads under ros2 run (0 = normal
                            # scheduling); without permission (docs/safety.md) a warning, normal scheduling
    goal_image_path: ''     # PNG/JPEG used as the goal image; '' = no goal until one is given
    min_confidence: 0.5     # estimates whose part-in-view confidence is below this are invalid
    min_pose_outline: 0.65  # method cnn_aligned: invalid where less of the part's outline, projected at
                            # the estimated pose, lies within 1 px of an image edge (or the part turned
                            # end for end fits better); a registration not bound to the network must
                            # fit 0.15 more; 0 = no check (docs/learning.md)
    min_fit_margin: 0.1     # method cnn_aligned: invalid where another registration of the frame, 3 px
                            # or more away, fits less than this fraction of the goal's points short of the
                            # one that passed the outline check (two places fit: a dim part in sensor
                            # noise); 0 = no check (docs/learning.md)
    interior_weight: 0.25   # method cnn_aligned: weight of the goal's points inside the part's top face
                            # (grooves, steps: their shadows move with the light) in the refinement of
                            # the pose that goes out (at most 1 px; the checks keep the plain fit);
                            # 1 = no refinement (docs/learning.md)
    max_height_error: 0.005 # method cnn_aligned: z is the arm's height change since the goal image
                            # (joint_states + robot_description), and the images must agree with it
                            # within this (m; 0.2 of the distance aside from the goal's view more for
                            # a registration that fits the outline as one not bound to the network);
                            # the part rests on the platform it was taught on;
                            # 0 = not used (z from the images alone)
    max_part_shift: 0.003   # method cnn_aligned: a tracked frame whose estimate puts the part's outline
                            # further than this (m) from where the lock's acquisition put it in the
                            # arm's base (joint_states + robot_description) has slid: it is acquired
                            # afresh (the part lies still while the arm servos); 0 = no check
    min_goal_contrast: 10.0 # method cnn_aligned: warn (log, ~/capture_goal's reply, diagnostics) when the
                            # part's outline stands out from its surroundings in the goal image by less
                            # than this (grey levels); 0 = no warning (docs/integration.md)
    camera_link: camera_optical_frame  # the camera's link in robot_description
    method: cnn_aligned     # cnn (the network alone; the node's default, any model) | cnn_aligned
                            # (the network refined by edge registration; part-relative models,
                            # as the shipped one) | orb (classical baseline: ORB + RANSAC vs the goal image)
    orb_part_check: true    # method orb: refuse ORB estimates when the CNN sees no (whole) part
    orb_goal_depth: 0.31    # method orb: goal camera's distance to the platform plane (m)
    part_frame: part        # TF frame of the estimated part (<camera frame> -> part on /tf); '' = none
