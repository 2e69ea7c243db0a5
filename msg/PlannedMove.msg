# One planned move; steps (joint waypoints, gripper actions) travel as JSON in move_json,
# in the form of tube_common.plan.move_plan_to_dict.
string tube_type
string from_rack
int32 from_row
int32 from_col
string to_rack
int32 to_row
int32 to_col
string arm                   # left or right
string move_json
