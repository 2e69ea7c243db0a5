"""Real-time executive: EGM streaming, CAN gripper, fault monitor, the arrange flow."""
