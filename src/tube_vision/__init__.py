"""Vision: rack detection (DBSCAN, PCA, ICP) and tube classification (torch). ROS-free core.

Modules (import what you need; torch and open3d load only with the modules that use them):

- ``tube_vision.recognise``: ``recognise(points_sensor, T_world_sensor, cfg, model) -> Recognition``,
  ``Recognition.to_state_yaml()``, ``goal_from_recognition(rec, rack_name)``.
- ``tube_vision.config``: ``load_vision_config()`` (``config/vision.yaml``).
- ``tube_vision.sensor``: ``load_sensor_config()`` (``config/sensor.yaml``: intrinsics, calibration, noise).
- ``tube_vision.classifier``: ``load_classifier(path, cfg)``.
- ``tube_vision.rack_detect``: ``detect_racks(points_world, cfg)``.
- ``tube_vision.features``: ``hole_grids(...)``, the classifier's per-hole input.
- ``tube_vision.registration`` / ``tube_vision.training``: datasets, ``train``, ``evaluate``.
- ``tube_vision.conversions``: ``cloud_to_msg``, ``msg_to_cloud``, observations, rviz markers.
- ``tube_vision.cli`` (``tube-vision``) and ``tube_vision.node`` (``tube-vision-node``): entry points.
"""
