# Pose sampling of `cnn_ibvs collect` (and of the fresh held-out sets of `cnn_ibvs evaluate`).
# Every key can be overridden by the command-line flag of the same name (see `cnn_ibvs collect -h`).
# The camera looks straight down; each sample's pose is drawn uniformly from these ranges,
# derived from (seed, sample index) only, so the result does not depend on the worker count.
samples: 5000          # number of images
seed: 0                # base seed of the pose (and randomisation) draws
standoff_m: [0.23, 0.42]   # camera z minus the block's top z (m)
x_offset_m: 0.05       # |camera x - block centre x| <= this (m)
y_offset_m: 0.05       # |camera y - block centre y| <= this (m)
rz_deg: 35.0           # |camera Rz - block yaw| <= this (degrees)
randomize: false       # domain randomisation: sim.randomize_appearance + sensor noise per image
noise_std: 3.0         # sensor noise std (grey levels 0..255) added when randomize is on
sim:                   # cnn_ibvs_ros.sim.SimConfig fields used for rendering
  width: 480
  height: 360
  fovy_deg: 45.0
  block_xy_yaw: [0.40, 0.0, 0.0]
