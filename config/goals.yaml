# Named goal patterns for `rosservice call /tube_exec/arrange "{goal_pattern: NAME}"`.
# A value is either the rows of one rack (applied to the only rack in front of the robot),
# or a mapping rack name -> rows (several racks, e.g. separation into a new rack).
# Characters as in spec/problem-format.md: `.` no tube, `1`-`9` only that type, `*` any tube.
default: |                 # the goal of config/scenes/default.yaml
  1 1 . . 2 2 . . 3 3
  1 1 . . 2 2 . . 3 3
  1 1 . . 2 2 . . 3 3
  1 1 . . 2 2 . . 3 3
  1 1 . . 2 2 . . 3 3
small: |                   # the goal of config/scenes/small.yaml
  1 1 . . . . . . 2 2
  1 1 . . . . . . 2 2
  1 1 . . . . . . 2 2
  1 1 . . . . . . 2 2
  1 1 . . . . . . 2 2
columns_5x10: |
  1 1 1 . . . 2 2 . 3
  1 1 1 . . . 2 2 . 3
  1 1 1 . . . 2 2 . 3
  1 1 1 . . . 2 2 . 3
  1 1 1 . . . 2 2 . 3
sections_5x10: |
  1 1 1 1 . . 2 2 2 2
  1 1 1 1 . . 2 2 2 2
  1 1 1 1 . . 2 2 2 2
  3 3 3 3 . . . . . .
  3 3 3 3 . . . . . .
rows_5x10: |
  1 1 1 1 1 1 1 1 1 1
  . . . . . . . . . .
  2 2 2 2 2 2 2 2 2 2
  . . . . . . . . . .
  3 3 3 3 3 3 3 3 3 3
default_with_buffer:       # two racks: `default` in `source`, `target` behind it an empty buffer (config/scenes/buffer.yaml)
  source: |
    1 1 . . 2 2 . . 3 3
    1 1 . . 2 2 . . 3 3
    1 1 . . 2 2 . . 3 3
    1 1 . . 2 2 . . 3 3
    1 1 . . 2 2 . . 3 3
  target: |                # `.` everywhere: no tube may end here; temporary placements only
    . . . . . . . . . .
    . . . . . . . . . .
    . . . . . . . . . .
    . . . . . . . . . .
    . . . . . . . . . .
separate_into_target:      # two racks: type 1 stays in `source`, type 2 goes to `target`
  source: |
    1 1 1 1 1 1 1 1 1 1
    1 1 1 1 1 1 1 1 1 1
    1 1 1 1 1 1 1 1 1 1
    1 1 1 1 1 1 1 1 1 1
    1 1 1 1 1 1 1 1 1 1
  target: |
    2 2 2 2 2 2 2 2 2 2
    2 2 2 2 2 2 2 2 2 2
    2 2 2 2 2 2 2 2 2 2
    2 2 2 2 2 2 2 2 2 2
    2 2 2 2 2 2 2 2 2 2
