# Tube types. A tube is a cylinder (body) with a cap on top. Lengths in metres, masses in kg.
# grasp_below_top_m: where the fingers close, measured down from the top of the cap.
blue_cap_16x100:
  diameter_m: 0.016
  height_m: 0.100         # [m] total, cap included
  cap_height_m: 0.018
  cap_diameter_m: 0.0165
  mass_kg: 0.012
  grasp_below_top_m: 0.012
  body_rgba: [0.90, 0.92, 0.95, 0.35]   # transparent body
  cap_rgba: [0.10, 0.25, 0.85, 1.0]
red_cap_13x75:
  diameter_m: 0.013
  height_m: 0.075
  cap_height_m: 0.015
  cap_diameter_m: 0.0135
  mass_kg: 0.008
  grasp_below_top_m: 0.011
  body_rgba: [0.90, 0.92, 0.95, 0.35]
  cap_rgba: [0.85, 0.10, 0.10, 1.0]
purple_cap_15x90:
  diameter_m: 0.015
  height_m: 0.090
  cap_height_m: 0.016
  cap_diameter_m: 0.0155
  mass_kg: 0.010
  grasp_below_top_m: 0.012
  body_rgba: [0.90, 0.92, 0.95, 0.35]
  cap_rgba: [0.55, 0.15, 0.70, 1.0]
