"""Test harness: every test process keeps DDS on loopback with a domain id of its own."""

from __future__ import annotations

from trendid_ros import rosenv

# Set before any test imports rclpy or starts a process; children inherit it.
rosenv.isolate()
