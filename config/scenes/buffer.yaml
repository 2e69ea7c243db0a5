# A crowded rack with an empty buffer rack behind it: 24 mixed tubes of three types in `source`
# (nearer the robot), goal `default` (two columns per type); `target` (behind it) is empty and
# its goal is `.` in every hole, so no tube may end there: it is room for temporary placements
# only. The combined planner arranges `source` in 22 moves, 2 tubes going through the buffer;
# the same rack alone takes it 29-30 moves (README, "Operating it"). The rack names are the ones vision
# gives two racks at these places (config/vision.yaml, rack.names.2). Frames and units as in
# default.yaml. `make demo`-style run:
#   .venv/bin/python -m launch_py.demo --scene config/scenes/buffer.yaml
racks:
  - name: source
    rack_type: rack_5x10
    pose:
      xyz: [0.345, 0.0, 0.0]
      rpy: [0.0, 0.0, -1.5707963]
    state: |
      3 1 . . 2 3 . 2 2 1
      . . . . . 2 . . 3 1
      . 2 3 3 1 . . . 2 .
      . 1 . . 1 . 1 . . .
      . . 3 . . 2 2 3 1 3
    goal: |
      1 1 . . 2 2 . . 3 3
      1 1 . . 2 2 . . 3 3
      1 1 . . 2 2 . . 3 3
      1 1 . . 2 2 . . 3 3
      1 1 . . 2 2 . . 3 3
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
      . . . . . . . . . .
      . . . . . . . . . .
      . . . . . . . . . .
      . . . . . . . . . .
      . . . . . . . . . .
tube_types:
  "1": blue_cap_16x100
  "2": red_cap_13x75
  "3": purple_cap_15x90
