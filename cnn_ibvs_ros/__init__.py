"""cnn_ibvs_ros: two-stream CNN image-based visual servoing for a simulated Yaskawa MH5.

The core modules (simulation, kinematics, network, control law, data, training) never
import rclpy; the ``*_node`` modules are thin ROS 2 wrappers around them.
"""

import os as _os

# Headless rendering by default (a robot PC or CI has no display); MuJoCo reads this at import.
_os.environ.setdefault('MUJOCO_GL', 'egl')
