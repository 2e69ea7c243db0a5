# A named fault met by the executive or reported by the simulator.
time stamp
string name          # motor_supervision, egm_session_lost, egm_timeout, egm_stale, tracking_error,
                     # object_lost, gripper_heartbeat, gripper_fault, start_state_mismatch, ...
string arm           # left, right, or empty when not arm-specific
int32 move_index     # index of the move during which it happened, -1 outside a move
string cause         # one line, human readable
