"""contarm_planner: paths around obstacles, tracking, load and contact compensation."""
