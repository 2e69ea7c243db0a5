# A small scene for quick end-to-end runs and the fault-injection tests: 4 tubes of 2 types,
# spread out so that every move has room; `goal` puts type 1 on the left, type 2 on the right.
racks:
  - name: main
    rack_type: rack_5x10
    pose:
      xyz: [0.40, 0.0, 0.0]
      rpy: [0.0, 0.0, -1.5707963]
    state: |
      . . . . . . . . . .
      . . . 2 . . 1 . . .
      . . . . . . . . . .
      . . . 1 . . 2 . . .
      . . . . . . . . . .
    goal: |
      1 1 . . . . . . 2 2
      1 1 . . . . . . 2 2
      1 1 . . . . . . 2 2
      1 1 . . . . . . 2 2
      1 1 . . . . . . 2 2
tube_types:
  "1": blue_cap_16x100
  "2": red_cap_13x75
