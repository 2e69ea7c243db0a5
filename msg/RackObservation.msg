# One rack as seen by vision (typed form of the recognise response).
string name                  # rack name, [a-z0-9_]+
string rack_type             # key of config/racks.yaml
geometry_msgs/Pose pose_world  # T_world_rack [m]
float64 fit_score            # ICP fitness in [0, 1]
float64 fit_rmse_m           # ICP inlier RMSE [m]
string[] rows                # one string per rack row, one character per hole: . 1-9 ?
float32[] confidence         # row-major, one per hole, in [0, 1]
