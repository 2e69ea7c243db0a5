# EGM over UDP between the executive (the EGM "sensor") and the controller emulator (yumi_sim).
# Read once by tube_exec.exec_config.load_egm_config(). Times [s], angles [rad], torques [N m].
sensor_host: 127.0.0.1          # where the executive listens; the controller sends EgmRobot there
sensor_ports:                   # one UDP port per mechanical unit (ABB: rob_l 6511, rob_r 6512)
  left: 6511
  right: 6512
sample_time_s: 0.004            # EGM cycle: 4 ms, 250 Hz (the lowest ABB allows)

controller:                     # the robot-controller emulation in yumi_sim.egm_controller
  comm_timeout_s: 1.0           # no reference for this long ends the session (ABB \CommTimeout)
  final_messages: 3             # EgmRobot messages sent after a session ends, then silence
  convergence_rad: 0.001        # mciConvergenceMet when every joint is this close to the reference
  max_reference_speed_factor: 1.5  # a reference step faster than this x URDF velocity limit is out of bounds
  supervision:                  # motor supervision (collision detection)
    torque_fraction: 0.95       # trip when |measured torque| > this x URDF effort limit (the sim saturates at 1.0) ...
    torque_cycles: 5            # ... for this many consecutive cycles (20 ms: a short peak while accelerating is no collision)
    blocked_error_rad: 0.05     # a joint is blocked when it is this far from its reference ...
    blocked_speed_rad_s: 0.02   # ... while moving slower than this ...
    blocked_cycles: 10          # ... for this many consecutive cycles
    back_off_rad: 0.005         # after a collision stop, back off this far against the motion
