# The real-time executive (tube_exec): timing, streaming, fault monitor, move execution.
# Read once by tube_exec.exec_config.load_executive_config(). Times [s], angles [rad].
timing:
  velocity_scale: 1.0           # fraction of the URDF velocity limits TOPP-RA may use
  acceleration_scale: 0.98      # fraction of robot.yaml's acceleration limits (TOPP-RA grid error)
  linear_velocity_scale: 0.5    # slower straight pick-up / place-down segments (JointPathStep.linear)
loop:
  structure: process            # [process|thread]: the loop in its own process, chosen by the numbers in docs/executive.md
  switch_interval_s: 0.0005     # sys.setswitchinterval while the loop thread runs (default 0.005)
  command_queue: 16             # bounded hand-over queue from the caller threads to the loop
  latency_samples: 65536        # ring buffer of reply latencies kept for statistics
  realtime_priority: 40         # SCHED_FIFO priority of the loop thread [1..99]; 0: normal scheduling
                                # (needs root or CAP_SYS_NICE; without it the loop runs normally)
faults:
  egm_timeout_s: 0.1            # no EgmRobot for this long -> egm_timeout (ABB drivers wait 50 ms;
                                # 100 ms tolerates a simulator that is not real-time on a loaded machine)
  stale_reads: 5                # this many consecutive EgmRobot with a non-increasing seqno -> egm_stale
  tracking_tolerance_rad: 0.05  # feedback farther than this from every recent reference -> tracking_error
  tracking_lag_cycles: 8        # how many recent references count as "recent"
  start_tolerance_rad: 0.01     # start state farther than this from the plan's first point -> start_state_mismatch
  gripper_poll_s: 0.02          # how often the executor reads the gripper status while moving
execution:
  settle_tolerance_rad: 0.005   # a step is done when the feedback is this close to its last waypoint ...
  settle_timeout_s: 1.0         # ... within this time after the reference arrived
  step_timeout_factor: 2.0      # a step taking longer than this x its duration (+1 s) is aborted
  release_above_seat_m: 0.02    # [m] a place-down that fails with the TCP at most this far above its
                                # seat opens there (the tube is 27 mm into a 47 mm hole and slides down);
                                # higher, the arm carries the tube back to its source hole
