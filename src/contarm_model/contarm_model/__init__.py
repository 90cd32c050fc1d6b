"""contarm_model: NARX identification of forward and inverse dynamics of continuum arms.

Core modules (no rclpy): data (datasets, split, normalisation), bagdata (datasets
from rosbag2 bags), narx (regressors, network, one-step and free-run
prediction), training (Levenberg-Marquardt, Adam, closed-loop fine-tuning),
identify (workflow, grid search), metrics, modelio (safetensors + JSON),
inverse (IK with refinement), plots. Executables: train, evaluate, narx_node,
excitation_node.
"""
