# The Photoneo PhoXi 3D Scanner M above the workspace (simulated by yumi_sim.phoxi; the same
# calibration is used by tube_vision to map clouds into the world).
# Sensor frame = optical frame: z along the optical axis away from the sensor, x to the right of
# the image, y down the image. Points are published in this frame (frame_id below).
frame_id: phoxi_optical
resolution:
  width_px: 1032          # [px] 1032x772 (0.8 MP) mode; 2064x1544 also possible (scale intrinsics)
  height_px: 772          # [px]
intrinsics:               # pinhole, OpenCV convention (pixel centres at integer coordinates)
  fx_px: 1134.35          # [px] half of the full-resolution 2268.7
  fy_px: 1134.35          # [px]
  cx_px: 516.35           # [px]
  cy_px: 399.6            # [px]
range_m:
  min: 0.458              # [m] PhoXi M scanning range
  max: 1.118              # [m]
# Calibration T_world_sensor: pose of the optical frame in the world. Looking down (roll = pi)
# from 0.88 m above the table top, tilted 6 deg about the image x axis, over the rack area.
T_world_sensor:
  xyz_m: [0.40, 0.0, 0.88]
  rpy_rad: [3.036716, 0.0, -1.570796]
noise:
  depth_sigma_m: 0.0002              # [m] Gaussian depth noise along the viewing ray (diffuse surfaces)
  transparent_alpha_below: 0.99      # surfaces whose colour alpha is below this are transparent
  transparent_keep_fraction: 0.06    # fraction of transparent-surface points that survive
  transparent_sigma_m: 0.0015        # [m] depth noise of the surviving transparent points
  reflection_fraction: 0.03          # fraction of transparent pixels that return a spurious point
  reflection_max_offset_m: 0.03      # [m] spurious points lie up to this far behind the surface
  outliers_per_scan: 40              # uniformly scattered spurious points in the view volume
# Rendering back end: tiny (pybullet TINY renderer, DIRECT) is the only one implemented.
renderer: tiny
