# Rack and tube recognition (tube_vision). Lengths in metres, angles in radians.
# World frame: on the table top under the robot's foot, x forward, y left, z up (config/robot.yaml).
workspace_world_m:            # points outside this box are ignored
  x: [0.12, 0.75]
  y: [-0.45, 0.45]
  z: [-0.03, 0.30]
table_z_world_m: estimate     # [m] height of the table top, or `estimate` (mode of the cloud's heights)
above_table_min_m: 0.004      # [m] points lower than this above the table are the table
non_finite_points: reject     # [reject|drop] what to do with NaN / inf points in the cloud
segmentation:
  voxel_m: 0.002              # [m] voxel size of the downsampled cloud used for DBSCAN
  dbscan_eps_m: 0.006         # [m] DBSCAN neighbourhood radius
  dbscan_min_points: 6        # DBSCAN core-point threshold (downsampled points)
  min_rack_fraction: 0.5      # a cluster is a rack candidate if both extents exceed this share of the smallest rack
rack:
  rack_types: [rack_5x10, rack_5x6]   # keys of config/racks.yaml that may appear
  band_m: 0.0015              # [m] half-thickness of the slab around the rack top used for the fit
  size_tolerance_m: 0.012     # [m] measured extents may differ this much from a rack type's size
  template_spacing_m: 0.0005  # [m] sample spacing of the rack-top template
  icp_max_distance_m: [0.006, 0.003, 0.0015]   # [m] coarse-to-fine ICP correspondence distances
  icp_iterations: 30          # per stage
  min_fitness: 0.70           # [0, 1] share of rack-top points within the last ICP distance, below: poor fit
  max_rmse_m: 0.0008          # [m] ICP inlier RMSE above this: poor fit
  symmetry_margin: 0.02       # fitness difference below which two yaw candidates are a geometric tie
  reference_yaw_rad: -1.5707963  # [rad] ties (the rack's 180 deg symmetry) resolve to the rack x axis closest to this
  max_racks: 2                # more rack-sized clusters than this: "several racks"
  names:                      # number of racks seen -> {rack name: anchor [x, y] in world [m]}; the racks take
    1: {main: [0.40, 0.0]}    # the names that put them nearest their anchors in all (config/scenes/*.yaml use these)
    2: {source: [0.345, 0.0], target: [0.455, 0.0]}
  name_margin_m: 0.03         # [m] with several racks, the naming (sum of rack-to-anchor distances) must beat
                              # every other naming by this much, else recognition refuses: "ambiguous rack names"
classifier:
  model: models/tube_classifier.pt   # relative to the repository root (or absolute)
  confidence_threshold: 0.90  # [0, 1] below this a hole is unknown ('?'), never guessed
  min_points_per_hole: 3      # fewer points in a hole's column: unseen (occluded), unknown ('?')
  empty_max_points_above_top: 5   # an 'empty' answer with this many points over the rack top is unknown ('?')
  xy_cells: 8                 # voxel grid across one hole cell (both x and y)
  z_cells: 26                 # voxel grid along the hole axis
  z_max_m: 0.13               # [m] top of the column above the rack bottom
  inset_m: 0.0003             # [m] shrink the hole cell by this much on each side (keeps walls out)
tube_types:                   # type character of the problem format -> tube type of config/tubes.yaml
  "1": blue_cap_16x100
  "2": red_cap_13x75
  "3": purple_cap_15x90
loose:                        # issue 7: tubes outside the holes (lying on the table or across a rack top) and other objects
  rack_margin_m: 0.003        # [m] points within this of a fitted rack's box (up to its top + this) are the rack
  standing_cap_tolerance_m: 0.006   # [m] a hole column whose top is this near a tube type's cap top holds a standing tube
  dbscan_eps_m: 0.008         # [m] neighbourhood radius when clustering what is left (voxel-downsampled, 3D)
  dbscan_min_points: 2        # DBSCAN core-point threshold (downsampled points; low: a sparse transparent body stays one piece)
  merge_gap_m: 0.02           # [m] clusters this near each other that only together have a tube's shape are one tube
  min_points: 40              # clusters with fewer cloud points are noise (stray points, reflections), not objects
  length_tolerance_m: 0.012   # [m] a lying tube is this near the shortest..longest tube height long
  width_tolerance_m: 0.004    # [m] and this near the thinnest diameter..widest cap wide
  height_tolerance_m: 0.005   # [m] and its top at most the widest cap diameter + this above what it lies on
  type_length_tolerance_m: 0.007    # [m] a length this near exactly one type's height names the type, else unknown
