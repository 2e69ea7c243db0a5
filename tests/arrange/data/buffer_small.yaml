# End-to-end test scene (tests/arrange/test_end_to_end.py): 11 tubes in `source`, goal `default`,
# and an empty buffer rack `target` behind it (goal `.` everywhere: temporary placements only).
# The combined planner's plan puts one tube into the buffer and takes it out again. Rack names and
# places as in config/scenes/buffer.yaml (the names vision gives two racks, config/vision.yaml).
racks:
  - name: source
    rack_type: rack_5x10
    pose:
      xyz: [0.345, 0.0, 0.0]
      rpy: [0.0, 0.0, -1.5707963]
    state: |
      . . 3 . . 3 . . . .
      . 3 . . . . . . 1 3
      1 2 . . . . . . . .
      3 1 . 1 . . . . . 1
      . . . . . . . . . .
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
