"""Datasets, the CNN, training, evaluation, checkpoints and the classical baseline (no ROS)."""
