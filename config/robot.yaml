# The YuMi in the cell. Read once by yumi_sim.robot_config.load_robot_config().
#
# Frames: `world` lies on the table top, under the centre of the robot's foot; x points forward
# (away from the robot, towards the workspace), y to the robot's left, z up. Lengths in metres,
# angles in radians. Joint vectors hold 7 values in kinematic-chain order (ABB axes 1, 2, 7, 3, 4,
# 5, 6; see tube_common.robot.ARM_JOINT_NAMES).
urdf: urdf/yumi.urdf                 # relative to the repository root

# Where the robot stands. Must equal the URDF's fixed world -> yumi_base_link joint
# (the original description lifts the base 0.1 m off a floor; here the robot stands on the table top).
base_pose_world:
  xyz: [0.0, 0.0, 0.0]               # [m]
  rpy: [0.0, 0.0, 0.0]               # [rad]

# The table the robot and the racks stand on: a box whose top face is at top_z_world_m.
table:
  center_xy_world_m: [0.20, 0.0]     # [m] centre of the top face
  size_xy_m: [1.00, 1.20]            # [m] length along x, width along y
  thickness_m: 0.04                  # [m]
  top_z_world_m: 0.0                 # [m]
  color_rgba: [0.55, 0.45, 0.35, 1.0]

# Home: tucked in front of the foot, arms down by the sides, grippers pointing forward-down,
# clear of the workspace and free of self-collision. ABB's YuMi home position
# (axes 1..6 = 0, -130, 30, 0, 40, 0 deg; axis 7 = -135 deg right / +135 deg left).
home_rad:
  left:  [0.0, -2.268928, 2.356194, 0.523599, 0.0, 0.698132, 0.0]
  right: [0.0, -2.268928, -2.356194, 0.523599, 0.0, 0.698132, 0.0]

# Dynamic limits the planners and the executive must respect. Position and velocity limits are
# ABB's and live in the URDF. ABB publishes no acceleration or jerk limits: these are CHOSEN
# values, not published data: the planned motions at these limits need at most ~70 % of the URDF
# effort estimates in the simulator (measured on the small scene plan, 2026-12-13).
acceleration_limits_rad_s2: [6.0, 6.0, 6.0, 6.0, 12.0, 12.0, 12.0]
jerk_limits_rad_s3: [120.0, 120.0, 120.0, 120.0, 240.0, 240.0, 240.0]

# Tighter joint limits the original description uses for planning (shared/reference/yumi.md).
planning_limits_rad:
  lower: [-2.84, -2.40, -2.84, -2.00, -4.90, -1.43, -3.89]
  upper: [2.84, 0.65, 2.84, 1.29, 4.90, 2.30, 3.89]

# Link pairs (per arm, {s} = l or r) whose primitive geometry always touches, so self-collision
# checks must skip them (found by sampling 1500 random configurations: in contact in all of them,
# or, for the two fingers, touching exactly when closed on nothing). Parent-child pairs are skipped too.
disabled_collision_pairs:
  - ["yumi_link_5_{s}", "yumi_link_7_{s}"]
  - ["yumi_link_6_{s}", "gripper_{s}_base"]
  - ["gripper_{s}_finger_r", "gripper_{s}_finger_l"]

# Where racks may stand: a box in front of the robot whose every point the nearer arm reaches
# with the gripper pointing straight down, from grasp height (z 0.08 m) to above the tubes
# (z 0.26 m); checked by IK in tests/sim/test_robot_config.py (collisions are the planner's
# business). A rack whose footprint leaves it is "out of reach".
workspace_world_m:
  x: [0.25, 0.55]                    # [m]
  y: [-0.30, 0.30]                   # [m]

gripper:
  max_opening_m: 0.05                # [m] both fingers (2 x 0.025)
  max_force_n: 20.0                  # [N] ABB servo gripper
  tcp_from_flange_m: 0.1142          # [m] ABB tool data (also in the URDF)
