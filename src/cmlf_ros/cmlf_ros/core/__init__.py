"""ROS-free algorithms (numpy / torch / opencv / scipy). Never import rclpy here."""
