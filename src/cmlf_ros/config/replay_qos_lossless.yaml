# QoS the replay offers instead of the recorded one (rosbag2 --qos-profile-overrides-path
# format; keys may be globs). Sensor streams are recorded best effort, as a live rig
# publishes them; offering them reliable with deep keep-last queues lets subscribers
# that set `reliable_inputs: true` get every message at max-rate replay (flow control
# instead of drops). Depths hold several seconds of data at the recorded rates.
/tactile/*: {reliability: reliable, depth: 10000}
/camera/color/*: {reliability: reliable, depth: 300}
/camera/depth/*: {reliability: reliable, depth: 300}
/camera/points: {reliability: reliable, depth: 20}
/gripper/pose: {reliability: reliable, depth: 2000}
