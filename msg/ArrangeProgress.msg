# Progress of an arrange job, published on /tube_exec/progress.
time stamp
string job_id
string phase         # idle, recognise, plan, execute, verify, recover, done, failed
int32 move_index     # 0-based index of the current move, -1 when none
int32 n_moves        # moves in the current plan
int32 n_replans
string message
