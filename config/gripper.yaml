# The two servo grippers on one CAN bus (protocol: docs/can_protocol.md).
# Loaded once by tube_exec.gripper.load_gripper_config; every bad value names its key.

bus:
  interface: socketcand      # [socketcand|socketcan] socketcand: the simulator (TCP); socketcan: real hardware
  channel: can0              # bus name served by socketcand, or the Linux CAN interface
  host: 127.0.0.1            # socketcand only: server address
  port: 29536                # socketcand only: server TCP port (socketcand's default)
  connect_timeout_s: 2.0     # [s] socketcand only: give up reaching the server after this

nodes:                       # CAN node id per arm (1..127); identifiers are function base + node id
  left: 1
  right: 2

timing:
  status_period_s: 0.02      # [s] gripper sends status this often (and at once after each command)
  heartbeat_period_s: 0.05   # [s] gripper sends a heartbeat this often
  heartbeat_timeout_s: 0.5   # [s] executive: no heartbeat for this long -> fault gripper_heartbeat
                             #     (10 periods: a loaded 2-core machine delays frames by 100+ ms)
  ack_timeout_s: 0.4         # [s] executive: a command not echoed in status within this -> gripper_timeout
                             #     (below heartbeat_timeout_s; 0.25 s was exceeded twice in one job on a
                             #     saturated 2-core machine, 2026-12-22: recovered, but a fault)
                             #     (once 3 status frames read after it did not echo it; fewer: the link
                             #     stalls, wait on)
  command_timeout_s: 4.0     # [s] executive: a command not done within this -> gripper_timeout
  motion_timeout_s: 3.0      # [s] gripper: a motion not settled within this -> fault MOTION_TIMEOUT

grip:
  width_tolerance_m: 0.001   # [m] open: reached when within this of the target
  object_width_tolerance_m: 0.004  # [m] grip: an object must stop the fingers within this of the expected width
  stall_margin_m: 0.001      # [m] object held: after a close/grip the fingers stand still at least this far outside their target ...
  min_object_width_m: 0.002  # [m] ... and wider than this (not closed on nothing)
  squeeze_m: 0.004           # [m] grip: the fingers aim this far inside the expected width
  settle_speed_mps: 0.002    # [m/s] fingers slower than this ...
  settle_time_s: 0.02        # [s] ... for this long have settled (motion done)

sim:
  handshake_holdoff_s: 0.1   # [s] socketcand server: no frames to a client this soon after its rawmode < ok >
  max_clients: 8             # socketcand server: further connections are refused
