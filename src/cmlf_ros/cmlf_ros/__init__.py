"""cmlf_ros: Cross-Modal Latent Filter perception suite.

Layout: ``core`` (ROS-free algorithms), ``sim`` (ROS-free simulator), ``bagio``
(rosbag2/MCAP I/O with the rosbags library, ROS-free), ``nodes`` (thin rclpy
adapters) and ``tools`` (command-line programs).
"""
