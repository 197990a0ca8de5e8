"""The MuJoCo MH5, its kinematics, URDF and TF transforms (no ROS)."""
