# The simulated cell (yumi_sim). Read once by yumi_sim.world.load_sim_config().
physics:
  time_step_s: 0.004          # [s] one control tick (the EGM cadence, 250 Hz)
  substeps: 2                 # physics sub-steps per tick (500 Hz inside each 4 ms tick: tubes stay calm)
  gravity_m_s2: 9.81          # [m/s^2]
  solver_iterations: 20       # constraint solver iterations per sub-step
  # [m] bullet keeps contacts up to this far apart and widens every body's broadphase box by it.
  # At bullet's default (0.02) the boxes of tubes in neighbouring holes overlap, so a rack's tubes
  # form one simulation island, and an arm whose boxes touch any of them keeps them all awake:
  # 1.1-1.7 ms per tick with 24 tubes instead of 0.3 ms (bench/physics_step.py). 0.005 avoids
  # that, but then the fingers tilt a neighbouring tube more: in one 23-tube scene 1.2-3.5 deg in
  # 4 of 4 runs (none above 1 deg in 4 runs at 0.02), and its last look failed in 3 of 7 runs
  # (0 of 6 at 0.02: vision cannot see past the tilted tube). So 0.02 is kept (README, "Physics tick").
  contact_breaking_threshold_m: 0.02

arm:
  position_gain: 0.3          # pybullet POSITION_CONTROL gains (dimensionless, per sub-step)
  velocity_gain: 1.0
  # The joints' maximum motor torque is the URDF's effort limit (estimates, see urdf/).

fingers:
  max_speed_m_s: 0.025        # [m/s] per finger (the servo gripper closes at about 25 mm/s)
  default_force_n: 20.0       # [N] used until the first command
  initial_opening_m: 0.04     # [m] both fingers together
  friction: 1.2               # lateral friction coefficient of the finger pads

# Grasp model: pybullet friction grasps of 8-12 g tubes are not reliable, so a held tube is a
# fixed constraint to the gripper, created only when BOTH fingers press on the same tube with at
# least min_finger_force_n each. While held, the fingers stand at the width where they met the
# tube and report the commanded force (a force-limited servo blocked by the tube); they do not
# touch it physically. The tube is released when the fingers are commanded open beyond that
# width (or by release_grasp, the slip fault); the fingers touch it again once they are clear.
grasp:
  min_finger_force_n: 0.3     # [N] per finger, measured contact force (the solver under-reports a squeeze)
  constraint_max_force_n: 60.0  # [N] how hard the constraint holds the tube
  release_margin_m: 0.001     # [m] opening beyond the tube's diameter that lets it go

contact:
  tube_friction: 0.6
  tube_rolling_friction: 0.0   # rolling/spinning friction adds 3 constraints per contact: off
  rack_friction: 0.6
  table_friction: 0.6
  restitution: 0.0

# Ground truth: a tube is in hole (r, c) when the point 10 mm above its bottom lies inside the
# hole's cell, between the hole floor and the rack top, and its axis tilts less than this.
ground_truth:
  max_tilt_in_hole_rad: 0.35  # [rad]
  probe_above_bottom_m: 0.010 # [m]
  lean_report_deg: 3.0        # [deg] tube watch: a tube in a hole tilted more than this leans on something (the walls allow 1-2 deg)

node:
  joint_states_rate_hz: 250.0 # [Hz] /joint_states (must be >= 200)
  rtf_log_period_s: 10.0      # [s] how often the node logs the real-time factor
  max_catch_up_s: 0.1         # [s] a real-time loop further behind than this resynchronises
  realtime_priority: 30       # SCHED_FIFO priority of the physics thread [1..99], as a controller's
                              # servo loop has; 0: normal scheduling (without root it runs normally)

# Components ticked inside the cell before each physics step, in this order (see
# yumi_sim/components.py): the EGM controller emulation, the CAN gripper bridge, the PhoXi, the
# fault injector... Each entry:
#   - name: egm_left
#     factory: yumi_sim.egm_controller:make_component   # factory(ctx) -> object with tick(sim_time_s), close()
#     ros: yumi_sim.egm_controller:attach_ros           # optional, attach(ctx, component) once ROS is up
#     params: {arm: left}                               # optional, ctx.params
# A factory sees the components listed before it in ctx.components (by name).
components:
  - name: egm_left
    factory: yumi_sim.cell_components:egm_component
    params: {arm: left}
  - name: egm_right
    factory: yumi_sim.cell_components:egm_component
    params: {arm: right}
  - name: can
    factory: yumi_sim.cell_components:can_component
  - name: phoxi
    factory: yumi_sim.cell_components:phoxi_component
    ros: yumi_sim.cell_components:phoxi_ros
  - name: faults
    factory: yumi_sim.cell_components:faults_component
    ros: yumi_sim.cell_components:faults_ros
  - name: tube_watch          # tubes that come out of a hole or a gripper unheld: logged with their cause
    factory: yumi_sim.cell_components:tube_watch_component
    ros: yumi_sim.cell_components:tube_watch_ros
    params: {every_ticks: 25} # the holes every 25 ticks (10 Hz); what touches the tubes every tick
