"""Readers of raw inputs: frames, media backends, LeRobot datasets, ROS bags, TFRecord/RLDS."""
