"""The servo law with its safety state machine, and demo trials (no ROS)."""
