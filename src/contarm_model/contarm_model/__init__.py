"""contarm_model: NARX identification of forward and inverse dynamics of continuum arms.

Core modules (no rclpy): data (datasets, split, normalisation), bagdata (datasets
from rosbag2 bags), narx (regressors, network, one-step and free-run
prediction), training (Levenberg-Marquardt on the one-step and on the
simulation error, Adam), identify (workflow, grid search), metrics, modelio
(safetensors + JSON), inverse (IK with refinement), oscillator (the Duffing
benchmark's data), plots. Executables: train, evaluate, oscillator, narx_node,
excitation_node.
"""
