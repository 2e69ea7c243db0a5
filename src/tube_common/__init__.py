"""Shared, ROS-free pieces of the tube arrangement system: errors, configuration, plan values."""
