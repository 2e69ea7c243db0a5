# Ten mixed tubes standing apart, the default scene's goal (a scene for `tube-plan --combined`).
racks:
  - name: main
    rack_type: rack_5x10
    pose: {xyz: [0.40, 0.0, 0.0], rpy: [0.0, 0.0, -1.5707963]}
    state: |
      1 . 2 . . 3 . . 1 .
      . . . . . . . . . .
      2 . . 3 . . 1 . . 3
      . . . . . . . . . .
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
