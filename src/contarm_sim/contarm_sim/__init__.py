"""contarm_sim: quasi-static Cosserat-rod simulator of tendon-driven continuum arms.

Core modules (no rclpy): config (arm YAML), rod (compiled kernels), solver
(shooting with warm start and load stepping), actuation (servo model, lag,
least-tension moment distribution, excitation), reference (a plain scipy
implementation for comparison). Executables: solve, datagen, cosserat_node.
"""
