"""Combined task and motion planner: task search, grasp reasoning, motion planning, the daemon node."""
