# Default parameters of recorder_node, as a ROS 2 parameters file:
#   ros2 run contarm_bringup recorder_node --ros-args --params-file \
#     $(ros2 pkg prefix contarm_bringup)/share/contarm_bringup/config/recorder.yaml -p output:=runs/my_run
recorder:
  ros__parameters:
    storage: mcap
    topics: []              # [] = every topic discovered, including later ones
    exclude: ["^/rosout$", "^/parameter_events$"]
    include_hidden: false
    discovery_period: 0.2   # s
    queue_depth: 1000
