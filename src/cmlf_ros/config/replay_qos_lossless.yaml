# QoS the replay offers instead of the recorded one (rosbag2 --qos-profile-overrides-path
# format; keys may be globs). Sensor streams are recorded best effort, as a live rig
# publishes them. Offered reliable keep-all, to subscribers that set
# `reliable_inputs: true` (reliable keep-all too), every message arrives at max-rate
# replay: a subscriber that falls behind buffers (at most the bag's size) instead of
# losing samples, which a keep-last writer or reader would overwrite.
/tactile/*: {reliability: reliable, history: keep_all}
/camera/color/image_raw: {reliability: reliable, history: keep_all}
/camera/color/image_raw/compressed: {reliability: reliable, history: keep_all}
/camera/depth/*: {reliability: reliable, history: keep_all}
/camera/points: {reliability: reliable, history: keep_all}
/gripper/pose: {reliability: reliable, history: keep_all}
