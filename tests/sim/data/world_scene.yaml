# The scene the world tests were written against (15 tubes of three types; the shipped default
# scene was changed since). Kept here so that those tests do not depend on config/scenes/default.yaml.
# A scene is a problem file (shared/spec/problem-format.md) whose racks also carry rack_type and
# pose (world frame: x forward from the robot, y to its left, z up; metres, radians; the pose of
# the rack frame of config/racks.yaml = centre of the rack's bottom face). goal is optional.
# With yaw -pi/2 the rack's rows run across the robot: row 0 is the row farthest from the robot,
# column 0 the hole on the robot's left.
racks:
  - name: main
    rack_type: rack_5x10
    pose:
      xyz: [0.40, 0.0, 0.0]
      rpy: [0.0, 0.0, -1.5707963]
    state: |
      1 . 2 . . 3 . . 1 .
      . 3 . . 1 . . 2 . .
      2 . . 3 . . 1 . . 3
      . . 1 . . 2 . . 3 .
      . . . 2 . . . . . .
    goal: |
      1 1 . . 2 2 . . 3 3
      1 1 . . 2 2 . . 3 3
      1 1 . . 2 2 . . 3 3
      1 1 . . 2 2 . . 3 3
      1 1 . . 2 2 . . 3 3
tube_types:
  "1": blue_cap_16x100
  "2": red_cap_13x75
  "3": purple_cap_15x90
