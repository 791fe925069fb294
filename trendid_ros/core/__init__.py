"""The ROS-free core: simulator, model, Trend estimation and policy (torch/numpy only)."""
