# Rack geometry. Rack frame: origin at the centre of the rack's footprint on its bottom face,
# x along a row (towards higher column index), y towards row 0, z up.
# Hole (row r, col c) centre: x = (c - (cols-1)/2) * pitch_x_m, y = ((rows-1)/2 - r) * pitch_y_m.
# All lengths in metres.
rack_5x10:
  rows: 5
  cols: 10
  pitch_x_m: 0.019        # [m] centre distance between neighbouring columns
  pitch_y_m: 0.018        # [m] centre distance between neighbouring rows
  wall_m: 0.0014          # [m] thickness of the walls between holes (holes are square cells)
  border_m: 0.003         # [m] outer wall beyond the outermost hole cells
  height_m: 0.055         # [m] top surface of the rack above its bottom
  base_m: 0.008           # [m] solid floor under the holes (tubes stand on it)
  mass_kg: 0.35           # [kg] estimate
  color_rgba: [0.85, 0.85, 0.80, 1.0]
rack_5x6:
  rows: 5
  cols: 6
  pitch_x_m: 0.019
  pitch_y_m: 0.018
  wall_m: 0.0014
  border_m: 0.003
  height_m: 0.055
  base_m: 0.008
  mass_kg: 0.25
  color_rgba: [0.80, 0.85, 0.90, 1.0]
