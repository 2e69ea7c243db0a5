# Separation: tubes of two types mixed in rack `source` (nearer the robot); every type-2 tube
# must move into the empty rack `target` (behind it); type-1 tubes stay in `source`. Both racks
# lie within the sensor's view (side by side across the robot, the outer holes were not seen well).
# Frames and units as in default.yaml.
racks:
  - name: source
    rack_type: rack_5x10
    pose:
      xyz: [0.345, 0.0, 0.0]
      rpy: [0.0, 0.0, -1.5707963]
    state: |
      1 2 . 1 . . 2 . 1 .
      . . 2 . . 1 . . . 2
      2 . . . 1 . . 2 . .
      . 1 . 2 . . . . 1 .
      . . . . . 2 . 1 . .
    goal: |
      1 1 1 1 1 1 1 1 1 1
      1 1 1 1 1 1 1 1 1 1
      1 1 1 1 1 1 1 1 1 1
      1 1 1 1 1 1 1 1 1 1
      1 1 1 1 1 1 1 1 1 1
  - name: target
    rack_type: rack_5x10
    pose:
      xyz: [0.455, 0.0, 0.0]
      rpy: [0.0, 0.0, -1.5707963]
    state: |
      . . . . . . . . . .
      . . . . . . . . . .
      . . . . . . . . . .
      . . . . . . . . . .
      . . . . . . . . . .
    goal: |
      2 2 2 2 2 2 2 2 2 2
      2 2 2 2 2 2 2 2 2 2
      2 2 2 2 2 2 2 2 2 2
      2 2 2 2 2 2 2 2 2 2
      2 2 2 2 2 2 2 2 2 2
tube_types:
  "1": blue_cap_16x100
  "2": red_cap_13x75
