"""Bring-up of the whole cell as processes (the ROS 1 launch, in Python)."""
