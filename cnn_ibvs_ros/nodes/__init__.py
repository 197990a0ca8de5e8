"""The ROS 2 nodes: thin wrappers around the cores, and message conversions."""
