# Combined task and motion planner (tube_planner_daemon). Units in the key names and comments.
grasps:
  n_yaw: 12                   # yaw angles about the tube axis, evenly over a full turn
  height_offsets_m: [0.0, 0.004, -0.006]   # [m] finger-centre offsets from the tube's nominal grasp height (+ up)
  tilts_deg: [0.0, 12.0, -12.0]     # [deg] approach tilt about the finger closing axis
  clearance_m: 0.004          # [m] finger opening beyond the tube diameter, per side
  grip_force_n: 8.0           # [N] grip force
motion:
  linear_length_m: 0.10       # [m] pick-up / place-down straight segment along the hole axis (Text S8), at least
  lift_clearance_m: 0.02      # [m] ... and long enough that the held tube's bottom ends this far above the tallest
                              #     tube type's top (tubes stand on the same hole floor): transit starts clear of every cap
  linear_step_m: 0.005        # [m] Cartesian spacing of the linear segments' waypoints
  max_tilt_deg: 15.0          # [deg] held tube axis from vertical during transit, at most
  check_step_rad: 0.02        # [rad] largest joint step of the fine re-check of every path
  ompl_planner: RRTConnect    # [RRTConnect|RRT]
  ompl_time_s: 0.5            # [s] OMPL time budget per configuration pair
  ompl_range_rad: 0.3         # [rad] RRT step length in joint space
  max_config_pairs: 3         # configuration pairs tried per move before it counts as failed
  simplify_time_s: 0.2        # [s] OMPL path simplification budget
  penetration_tolerance_m: 0.0002   # [m] contact depth below which touching is not a collision
ik:
  tolerance_m: 2.0e-5         # [m] position tolerance (the requirement is 1e-4)
  tolerance_rad: 2.0e-4       # [rad] orientation tolerance (the requirement is 1.745e-3)
  max_iterations: 60          # Levenberg-Marquardt iterations per start
  restarts: 3                 # random restarts after the seeded start
  damping: 1.0e-4             # LM damping added to J J^T
effort:
  max_task_plans: 40          # TP attempts before the planner gives up
  task_timeout_s: 10.0        # [s] per task planning call
  total_timeout_s: 120.0      # [s] whole combined planning call
  seed: 7                     # seed of every random draw (IK restarts, OMPL)
  clearing_moves: true        # after a failed pick, move a tube that blocked the gripper [true|false]
  footprint_filter: true      # plan and check logical moves with the gripper's footprint table (tubes that block the gripper) [true|false]
  footprint_task_timeout_s: 4.0   # [s] budget of the footprint task planner (footprint_task.py); the simple-filter task planner after that
  keep_arm: true              # both arms: try the arm that made the last move first (a switch sends the other home, ~2 s) [true|false]
