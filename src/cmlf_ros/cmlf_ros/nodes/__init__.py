"""Thin rclpy adapters: parse messages, call ``cmlf_ros.core``, publish."""
