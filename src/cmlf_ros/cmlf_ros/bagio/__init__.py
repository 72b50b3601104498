"""rosbag2 / MCAP input and output through the ``rosbags`` library (ROS-free)."""
