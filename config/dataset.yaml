# Pose sampling of `cnn_ibvs collect` (and of the fresh held-out sets of `cnn_ibvs evaluate`).
# Every key can be overridden by the command-line flag of the same name (see `cnn_ibvs collect -h`).
# The camera looks straight down; each sample is derived from (seed, sample index) only, so the
# result does not depend on the worker count.
samples: 5000          # number of images
seed: 0                # base seed of the pose (and randomisation) draws
frame: part            # labels: part = camera pose relative to the part; base = in base_link (paper)
standoff_m: [0.23, 0.42]   # camera z minus the part's top z (m)
x_offset_m: 0.05       # |camera x - part centre x| <= this (m, base axes)
y_offset_m: 0.05       # |camera y - part centre y| <= this (m, base axes)
rz_deg: 180.0          # |camera Rz - part yaw| <= this (degrees); 180 = any relative yaw
part_offset_m: 0.03    # frame part: |part centre - sim.block_xy_yaw| <= this per axis (m)
part_yaw_deg: 180.0    # frame part: |part yaw| <= this (degrees); 180 = any yaw
negatives: 0.15        # frame part: fraction of negatives (part out / partly or fully out of view)
randomize: true        # domain randomisation: lights, colours, surfaces, distractors, sensor effects
variant: train         # train, train_wide (more surfaces), train_hard (wide + hard scenes) or eval (own surface)
max_distractors: 5     # with randomize: 0..this distractor objects on the platform
sensor_effects: true   # with randomize: exposure, gamma, blur and noise per image
noise_std: 3.0         # sensor noise std scale (grey levels 0..255) with randomize
sim:                   # cnn_ibvs_ros.simulation.sim.SimConfig fields used for rendering
  width: 480
  height: 360
  fovy_deg: 45.0
  block_xy_yaw: [0.40, 0.0, 0.0]
