"""Offline pipeline: dataset builder, dataset class, trainer, evaluator (ROS-free)."""
