# Parameters of the 'hardware' graph (ros2 launch contarm_bringup hardware.launch.py port:=... ), keyed
# by node name in any namespace. The launch arguments (config, port, baud, models, calibration) override these.
/**/roboarm:
  ros__parameters:
    rate: 33.3                # Hz, control and publishing
    max_step: 30.0            # ticks per cycle period
    max_command_age: 0.1      # s (stamps: both machines need synchronised clocks)
    watchdog_hold: 0.5        # s
    watchdog_home: 5.0        # s
/**/stereo:
  ros__parameters:
    gate_px: 2.0
    max_skew: 0.010           # s
/**/narx:
  ros__parameters:
    workspace_tolerance: 0.02
/**/planner:
  ros__parameters:
    pace: clock               # the real arm does not wait
    ik_sequence: true
    load_watch_patience: 0.15  # [s] ee_position from the cameras comes about 2 rows after its command
