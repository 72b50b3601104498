# The tactile restructurer on a rig with Contactile PapillArray sensors and the vendor's ROS 2
# driver (package papillarray_ros2_v2), which publishes one papillarray_ros2_v2/SensorState per
# sample and sensor on /hub_<id>/sensor_<n>, best effort, at its sampling_rate (100, 250, 500
# or 1000 Hz). Load it after frontend.yaml:
#   ros2 run cmlf_ros tactile_restructurer_node --ros-args \
#     --params-file $(ros2 pkg prefix cmlf_ros)/share/cmlf_ros/config/frontend.yaml \
#     --params-file $(ros2 pkg prefix cmlf_ros)/share/cmlf_ros/config/papillarray.yaml
# docs/real-rig.md explains the conversion (mm -> m, N*mm -> N*m, stamps from tus) and the
# /diagnostics counters.
tactile_restructurer_node:
  ros__parameters:
    tactile_layout: papillarray
    # which sensor is the left finger's (s0) and which the right finger's (s1); a SensorState
    # topic mapped to neither is warned about once and ignored
    papillarray_left_topic: /hub_0/sensor_0
    papillarray_right_topic: /hub_0/sensor_1
    reliable_inputs: false   # the driver publishes best effort (SensorDataQoS)
