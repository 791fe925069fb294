"""trendid_ros: grasp-weight prediction with a latent Trend ID for food-grasping cells.

Layers (imports point one way, docs/ARCHITECTURE.md): ``core`` (ROS-free: torch/numpy),
``bagio`` (rosbags/mcap), ``nodes`` (rclpy), ``evaluation`` (experiments above the core, no
ROS), ``bench`` and ``demo``, and ``cli`` (the ``trendid`` command).
"""

__version__ = '0.1.0'
