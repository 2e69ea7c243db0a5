# A 30-hole (5 x 6) rack as used by sorters in large clinical labs, half full of mixed tubes;
# goal: blue-capped tubes in the left three columns, the others in the right three.
# Frames and units as in default.yaml.
racks:
  - name: main
    rack_type: rack_5x6
    pose:
      xyz: [0.40, 0.0, 0.0]
      rpy: [0.0, 0.0, -1.5707963]
    state: |
      2 . 1 . 3 .
      . 1 . . . 2
      1 . . 3 . .
      . . 2 . 1 .
      3 . . . . 1
    goal: |
      1 1 1 * * *
      1 1 1 * * *
      1 1 1 * * *
      1 1 1 * * *
      1 1 1 * * *
tube_types:
  "1": blue_cap_16x100
  "2": red_cap_13x75
  "3": purple_cap_15x90
