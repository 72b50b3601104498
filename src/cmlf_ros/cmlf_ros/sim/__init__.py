"""Synthetic visuo-tactile interaction simulator (ROS-free)."""
