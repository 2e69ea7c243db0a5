# The arrange flow of the executive (tube_exec node).
arrange:
  max_replans: 6            # re-plans after faults before the job gives up safely
  max_rescans: 2            # extra scans when vision reports unknown holes
  verify_every_move: false  # true: look again after every move (slower; the end check always runs)
  plan_ahead: true          # plan the moves after the first while the first executes (false: the whole plan first)
  tube_log: runs/tube_log.jsonl   # append-only JSON lines; relative to the working directory
  captured_goals: runs/captured_goals.yaml   # goals read from racks by /tube_exec/capture_goal
services:
  recognise: /tube_vision/recognise
  plan: /tube_planner/plan
  report_failure: /tube_planner/report_failure
  wait_s: 30.0              # [s] how long to wait for a service to appear at start-up
  call_timeout_s: 120.0     # [s] longest planning call
