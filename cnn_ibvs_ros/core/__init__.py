"""Poses, estimates and their frames, shared by every layer (no ROS)."""
