"""contarm_bringup: default configuration, run recording, and the graph runner."""
